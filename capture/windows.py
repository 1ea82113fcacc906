"""Detection in the windows around predicted markers, all windows of a frame at once.

While tracking, each camera's image is searched only in a window about each marker's
predicted position (capture.detect.window_bounds: a square of half-size ceil(radius)
about the point's nearest pixel). Those windows are measured by one compiled call per
image (capture.windows_kernel: numpy's and OpenCV's per-call cost was most of what a
window of a few thousand pixels takes), which does what the per-window method
(capture.detect.window_rows, the reference it is tested against) does: the same
candidate pieces, seeds, thresholds, intensity-weighted centres and acceptance tests.
A window the kernel does not measure (larger than the image, or holding more than
capture.windows_kernel.MAX_ROWS blobs) is MIXED: `window_detections` searches it with the
per-window method. Where the kernels do not run (JAWLAB_JIT=0, no numba) every window
goes to the per-window method.

Shapes: C cameras, K windows per camera; points (C, K, 2) distorted px, NaN where no
window; radius (C, K) px.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from . import windows_kernel as kernel
from .detect import (FIELDS, MAX_BLOBS_PER_PIECE, RING_WIDTH, DetectConfig, Detections, MarkerDetector, unique_rows,
                     window_rows)
from .windows_kernel import MAX_ROWS, MIXED

#: A window's status: nothing accepted in it, one blob, two or more, or left to the per-window method.
NONE, BLOB, BLOBS = 0, 1, 2


@dataclass
class WindowBlobs:
    """What `window_blobs` found: all_rows (C, K, MAX_ROWS, len(capture.detect.FIELDS)) of each
    window's blobs (NaN past its count); count (C, K) the number of blobs, or MIXED."""

    all_rows: np.ndarray
    count: np.ndarray

    @property
    def status(self) -> np.ndarray:
        """(C, K) NONE, BLOB, BLOBS or MIXED."""
        return np.where(self.count == MIXED, MIXED, np.minimum(self.count, BLOBS)).astype(np.int8)

    @property
    def single(self) -> bool:
        """Whether every window holds one blob at most (then `rows` holds them all)."""
        return bool(((self.count == 0) | (self.count == 1)).all())

    @property
    def rows(self) -> np.ndarray:
        """(C, K, len(FIELDS)) each window's first blob, NaN where it holds none."""
        return self.all_rows[..., 0, :]

    @property
    def centres(self) -> np.ndarray:
        """(C, K, 2) px of each window's first blob, NaN where it holds none."""
        return self.all_rows[..., 0, :2]


def _read_only(image: np.ndarray) -> np.ndarray:
    """A read-only view: one compiled variant for decoded frames (read-only) and any other image."""
    if image.flags.writeable:
        image = image.view()
        image.flags.writeable = False
    return image


def window_blobs(images: Sequence[np.ndarray], points: np.ndarray, radius: np.ndarray, marker_px: np.ndarray,
                 config: DetectConfig) -> WindowBlobs:
    """The blobs of every window about `points` (C, K, 2) px with `radius` (C, K) px, the
    markers' image radii there `marker_px` (C, K) px, in `images` (C grey (H, W) uint8), by
    the compiled kernel, one call per image; see the module docstring."""
    n_cams, n_win = points.shape[:2]
    rows = np.empty((n_cams, n_win, MAX_ROWS, len(FIELDS)))
    count = np.empty((n_cams, n_win), np.int8)
    points = np.ascontiguousarray(points, dtype=float)
    radius = np.ascontiguousarray(np.broadcast_to(radius, (n_cams, n_win)), dtype=float)
    marker_px = np.ascontiguousarray(np.broadcast_to(marker_px, (n_cams, n_win)), dtype=float)
    params = _kernel_params(config)
    for c, image in enumerate(images):
        kernel.measure_windows(_read_only(image), points[c], radius[c], marker_px[c], params, count[c], rows[c])
    return WindowBlobs(rows, count)


@lru_cache(maxsize=8)
def _kernel_params(config: DetectConfig) -> np.ndarray:
    """The settings measure_windows takes, in its order."""
    params = np.array([config.min_contrast, config.edge_fraction, config.min_area_px, config.max_area_px,
                       config.max_elongation, config.min_threshold, config.ring_factor, config.ring_gap_px,
                       config.split_fraction, RING_WIDTH, MAX_BLOBS_PER_PIECE], dtype=float)
    params.flags.writeable = False
    return params


def window_detections(images: Sequence[np.ndarray], points: np.ndarray, radius: np.ndarray, marker_px: np.ndarray,
                      blobs: WindowBlobs, config: DetectConfig) -> list[Detections]:
    """Every blob found in each camera's windows, window by window: the kernel's, and those
    of the MIXED windows by the per-window method (capture.detect.window_rows); a blob whole
    in two windows once. One Detections per camera (what `MarkerDetector.windows` finds)."""
    out = []
    for c, image in enumerate(images):
        rows: list = []
        for k, n in enumerate(blobs.count[c].tolist()):
            if n == MIXED:
                rows += window_rows(image, config, float(points[c, k, 0]), float(points[c, k, 1]),
                                    float(radius[c, k]), float(marker_px[c, k]))
            elif n:
                rows += [tuple(r) for r in blobs.all_rows[c, k, :n].tolist()]
        out.append(Detections.from_rows(unique_rows(rows)))
    return out


def whole_image(detector: MarkerDetector, image: np.ndarray) -> Detections:
    """What `detector(image)` finds in a whole image (capture.detect.MarkerDetector, the
    reference it is tested against): the same candidate pixels and pieces (OpenCV), each
    piece's blobs measured by the compiled kernel (capture.windows_kernel.measure_pieces)."""
    config = detector.config
    grey, binary, _ = detector.candidates(image)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(binary, connectivity=8)
    rows = np.empty((max(n - 1, 1) * MAX_BLOBS_PER_PIECE, len(FIELDS)))
    found = kernel.measure_pieces(_read_only(np.ascontiguousarray(grey)), labels, stats, _kernel_params(config),
                                  _radii(config), rows)
    if found < 0:       # more blobs than rows for them (MAX_BLOBS_PER_PIECE per piece): cannot happen
        return detector(image)
    return Detections.from_rows(unique_rows([tuple(r) for r in rows[:found].tolist()]))


@lru_cache(maxsize=8)
def _radii(config: DetectConfig) -> np.ndarray:
    radii = np.array(config.marker_radii_px, dtype=float)
    radii.flags.writeable = False
    return radii
