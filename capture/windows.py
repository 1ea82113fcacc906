"""Detection in the windows around predicted markers, all windows of a frame at once.

While tracking, each camera's image is searched only in a window about each marker's
predicted position (capture.detect.window_bounds: a square of half-size ceil(radius)
about the point's nearest pixel). Almost every such window holds one round blob, the
marker, and nothing else. Those are measured by one compiled call per image
(capture.windows_kernel: numpy's and OpenCV's per-call cost was most of what a window of
a few thousand pixels takes): the same threshold as the per-window method
(capture.detect.window_rows, the reference it is tested against), the same
intensity-weighted centre and the same acceptance tests. A window holding anything else
(two blobs, a blob cut by the window's edge, a blob not plainly round, which the
per-window method may split or reject by its outline) is MIXED: `window_detections`
searches it with the per-window method. Where the kernels do not run (JAWLAB_JIT=0,
no numba) every window goes to the per-window method.

Shapes: C cameras, K windows per camera; points (C, K, 2) distorted px, NaN where no
window; radius (C, K) px.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from . import windows_kernel as kernel
from .detect import FIELDS, DetectConfig, Detections, unique_rows, window_rows
from .windows_kernel import BLOB, MIXED, NONE  # noqa: F401 (the window status, re-exported)

@dataclass
class WindowBlobs:
    """What `window_blobs` found: rows (C, K, len(capture.detect.FIELDS)) of each window's
    one blob (NaN where none); status (C, K) NONE, BLOB or MIXED."""

    rows: np.ndarray
    status: np.ndarray

    @property
    def centres(self) -> np.ndarray:
        """(C, K, 2) px, NaN where the window holds no measured blob."""
        return self.rows[..., :2]

    @property
    def mixed(self) -> bool:
        return bool((self.status == MIXED).any())


def window_blobs(images: Sequence[np.ndarray], points: np.ndarray, radius: np.ndarray, marker_px: np.ndarray,
                 config: DetectConfig) -> WindowBlobs:
    """The one blob of every window about `points` (C, K, 2) px with `radius` (C, K) px, the
    markers' image radii there `marker_px` (C, K) px, in `images` (C grey (H, W) uint8), by
    the compiled kernel, one call per image; see the module docstring."""
    n_cams, n_win = points.shape[:2]
    rows = np.empty((n_cams, n_win, len(FIELDS)))
    status = np.empty((n_cams, n_win), np.int8)
    points = np.ascontiguousarray(points, dtype=float)
    radius = np.ascontiguousarray(np.broadcast_to(radius, (n_cams, n_win)), dtype=float)
    marker_px = np.ascontiguousarray(np.broadcast_to(marker_px, (n_cams, n_win)), dtype=float)
    params = _kernel_params(config)
    for c, image in enumerate(images):
        if image.flags.writeable:
            # one compiled variant for decoded frames (read-only) and any other image
            image = image.view()
            image.flags.writeable = False
        kernel.measure_windows(image, points[c], radius[c], marker_px[c], params, status[c], rows[c])
    return WindowBlobs(rows, status)


@lru_cache(maxsize=8)
def _kernel_params(config: DetectConfig) -> np.ndarray:
    """The settings measure_windows takes, in its order."""
    params = np.array([config.min_contrast, config.edge_fraction, config.min_area_px, config.max_area_px,
                       config.max_elongation, config.min_threshold, config.ring_factor, config.ring_gap_px],
                      dtype=float)
    params.flags.writeable = False
    return params


def window_detections(images: Sequence[np.ndarray], points: np.ndarray, radius: np.ndarray, marker_px: np.ndarray,
                      blobs: WindowBlobs, config: DetectConfig) -> list[Detections]:
    """Every blob found in each camera's windows: the measured ones, and those of the MIXED
    windows by the per-window method (capture.detect.window_rows); a blob whole in two
    windows once. One Detections per camera (what `MarkerDetector.windows` finds)."""
    out = []
    for c, image in enumerate(images):
        rows = [tuple(r) for r in blobs.rows[c][blobs.status[c] == BLOB].tolist()]
        for k in np.flatnonzero(blobs.status[c] == MIXED).tolist():
            rows += window_rows(image, config, float(points[c, k, 0]), float(points[c, k, 1]), float(radius[c, k]),
                                float(marker_px[c, k]))
        out.append(Detections.from_rows(unique_rows(rows)))
    return out
