"""Detection in the windows around predicted markers, all windows of a frame at once.

While tracking, each camera's image is searched only in a window about each marker's
predicted position (capture.detect.window_bounds: a square of half-size ceil(radius)
about the point's nearest pixel). Almost every such window holds one round blob, the
marker, and nothing else. Those are measured together, vectorised over the windows
of all cameras: the same threshold as the per-window method (capture.detect.window_rows,
over the mean level of the window's brightest side), the same intensity-weighted
centre and the same acceptance tests (area, contrast, box centre within the radius),
with the sums along rows and columns done by matrix products (a few numpy calls for
the whole frame instead of a dozen OpenCV calls per window, whose per-call cost is most
of what a window of a few thousand pixels takes). A window holding anything else
(two blobs, a blob cut by the window's edge, a blob not plainly round, which the
per-window method may split or reject by its outline) is MIXED: `window_detections`
searches it with the per-window method.

The numpy measurement here is the reference; by default the same measurement runs
compiled (capture.windows_kernel, one call per image: numpy's per-call cost was most of
this pass), with `compiled=False` this module's numpy path.

Shapes: C cameras, K windows per camera; points (C, K, 2) distorted px, NaN where no
window; radius (C, K) px.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from .detect import DetectConfig, Detections, unique_rows, window_rows
from . import windows_kernel as kernel
from .jit import use_compiled

#: Status of a window: nothing accepted in it, one blob measured, or anything else.
NONE, BLOB, MIXED = 0, 1, 2

#: A window's blob is measured here when it is plainly one round blob: its pixels above
#: the threshold fill at least this much of their bounding box (a disc 0.79; two touching
#: discs side by side also 0.79, but elongated 2.2; diagonal ones 0.5) ...
CLEAN_FILL = 0.6
#: ... and the ratio of the principal axes of its intensity is at most this (two touching
#: discs: 2.2; a marker blurred by its motion over the exposure: below 1.5).
CLEAN_ELONGATION = 2.0


@dataclass
class WindowBlobs:
    """What `window_blobs` found: rows (C, K, 5) x, y, area, peak, contrast of each window's
    one blob (NaN where none; the contrast is the peak over the threshold when that alone
    passes `min_contrast`, else over the darkest pixel about the blob); status (C, K) NONE,
    BLOB or MIXED."""

    rows: np.ndarray
    status: np.ndarray

    @property
    def centres(self) -> np.ndarray:
        """(C, K, 2) px, NaN where the window holds no measured blob."""
        return self.rows[..., :2]

    @property
    def mixed(self) -> bool:
        return bool((self.status == MIXED).any())


def window_blobs(images: Sequence[np.ndarray], points: np.ndarray, radius: np.ndarray,
                 config: DetectConfig, compiled: bool | None = None) -> WindowBlobs:
    """The one blob of every window about `points` (C, K, 2) px with `radius` (C, K) px in
    `images` (C grey (H, W) uint8); see the module docstring. `compiled`: the kernel
    (default when numba is there) or the numpy path (False)."""
    if use_compiled(compiled):
        return _window_blobs_compiled(images, points, radius, config)
    n_cams, n_win = points.shape[:2]
    rows = np.full((n_cams * n_win, 5), np.nan)
    status = np.zeros(n_cams * n_win, dtype=np.int8)            # NONE
    flat_p = points.reshape(-1, 2)
    flat_r = np.asarray(radius, dtype=float).ravel()
    valid = ~np.isnan(flat_p.sum(axis=1) + flat_r)
    half = np.ceil(np.where(valid, flat_r, -1.0)).astype(int)
    size = 2 * half + 1
    cams = np.repeat(np.arange(n_cams), n_win)
    limits = np.array([image.shape[::-1] for image in images])[cams] - size[:, None]   # (C K, 2): W - S, H - S
    # window_bounds, for all windows at once
    fits = valid & (limits >= 0).all(axis=1)
    status[valid & ~fits] = MIXED      # an image smaller than the window: the per-window method
    origin = np.minimum(np.maximum(np.rint(np.where(fits[:, None], flat_p, 0.0)).astype(int) - half[:, None], 0),
                        limits)                                                 # (C K, 2): x0, y0
    sizes = half[fits]
    # windows of one size are cut out and measured together (all of them, the common case)
    uniform = sizes.size == half.size and (sizes == sizes[0]).all()
    for h in ([int(sizes[0])] if uniform else np.unique(sizes).tolist()):
        sel = np.arange(half.size) if uniform else np.flatnonzero(fits & (half == h))
        side = 2 * h + 1
        crops = np.empty((len(sel), side, side), np.uint8)
        for k, (c, x0, y0) in enumerate(zip(cams[sel].tolist(), origin[sel, 0].tolist(), origin[sel, 1].tolist())):
            crops[k] = images[c][y0:y0 + side, x0:x0 + side]
        status[sel], rows[sel] = _measure(crops, config, flat_p[sel] - origin[sel], flat_r[sel], origin[sel])
    return WindowBlobs(rows.reshape(n_cams, n_win, 5), status.reshape(n_cams, n_win))


def _window_blobs_compiled(images: Sequence[np.ndarray], points: np.ndarray, radius: np.ndarray,
                           config: DetectConfig) -> WindowBlobs:
    """`window_blobs` by capture.windows_kernel, one call per image."""
    n_cams, n_win = points.shape[:2]
    rows = np.empty((n_cams, n_win, 5))
    status = np.empty((n_cams, n_win), np.int8)
    points = np.ascontiguousarray(points, dtype=float)
    radius = np.ascontiguousarray(np.broadcast_to(radius, (n_cams, n_win)), dtype=float)
    params = _kernel_params(config)
    for c, image in enumerate(images):
        if image.flags.writeable:
            # one compiled variant for decoded frames (read-only) and any other image
            image = image.view()
            image.flags.writeable = False
        kernel.measure_windows(image, points[c], radius[c], params, status[c], rows[c])
    return WindowBlobs(rows, status)


@lru_cache(maxsize=8)
def _kernel_params(config: DetectConfig) -> np.ndarray:
    """The settings measure_windows takes, in its order."""
    params = np.array([config.min_threshold, config.relative_threshold, config.min_contrast, config.min_area_px,
                       config.max_area_px, config.roi_margin_px, CLEAN_FILL, CLEAN_ELONGATION], dtype=float)
    params.flags.writeable = False
    return params


def _measure(crops: np.ndarray, config: DetectConfig, points: np.ndarray, radius: np.ndarray,
             origin: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Status (G,) and rows (G, 5) of windows crops (G, S, S) uint8 about points (G, 2)
    (crop px) with radii (G,), cut out at origin (G, 2) (image px).

    The weights (grey level above the window's threshold) are summed along rows and
    columns by matrix products; the moments of a window holding one blob are that blob's.
    Contrast: the per-window method takes the peak over the darkest pixel within the
    blob's box and margin; off the window's edge that ring holds pixels at or below the
    threshold, so a peak at least `min_contrast` above the threshold passes for certain
    (its contrast is reported as that lower bound), and only a fainter blob's darkest
    pixel is looked for.
    """
    n, size = crops.shape[:2]
    flat = crops.reshape(n * size, size)
    edges = flat[:, ::size - 1].reshape(n, size, 2).astype(np.float32)                # left, right columns
    sides = np.concatenate([crops[:, ::size - 1].sum(axis=2, dtype=np.int32),           # top, bottom rows
                            np.matmul(np.ones(size, np.float32), edges)], axis=1)        # (G, 4)
    bg = sides.max(axis=1) / size
    level = np.floor(config.threshold(bg)).astype(np.uint8)
    # the weights: grey level above the threshold (saturating subtraction), and the pixels lit
    above = cv2.subtract(flat, np.repeat(level, size * size).reshape(n * size, size))
    lit_rows = cv2.reduce(cv2.threshold(above, 0, 1, cv2.THRESH_BINARY)[1], 1, cv2.REDUCE_SUM,
                          dtype=cv2.CV_32S).reshape(n, size)                             # (G, S) pixels lit per row
    weights = above.reshape(crops.shape).astype(np.float32)
    ones = np.ones(size, np.float32)
    coord = np.arange(size, dtype=np.float32) - size // 2
    sums = np.stack([weights @ ones, np.matmul(weights.transpose(0, 2, 1), ones), weights @ coord],
                    axis=1).astype(float)                                     # (G, 3, S): rows, columns, rows' w x
    seen = sums[:, :2] > 0                                                    # (G, 2, S): lit rows, columns
    runs = seen[:, :, 0] + (seen[:, :, 1:] & ~seen[:, :, :-1]).sum(axis=2)
    status = np.where(runs[:, 0] > 0, MIXED, NONE).astype(np.int8)
    rows = np.full((n, 5), np.nan)
    # one run of lit rows and of lit columns, off the window's edge: one blob, whole
    idx = np.flatnonzero((runs == 1).all(axis=1) & ~(seen[:, :, 0] | seen[:, :, -1]).any(axis=1))
    if idx.size == 0:
        return status, rows
    seen, sums = seen[idx], sums[idx]
    first, last = seen.argmax(axis=2), size - seen[:, :, ::-1].argmax(axis=2)          # (P, 2): y, x
    box = last - first                                                                # (P, 2): h, w
    u = coord.astype(float)
    m00 = sums[:, 0].sum(axis=1)
    mean = sums[:, :2] @ u / m00[:, None]                                             # (P, 2): y, x
    second = sums[:, :2] @ (u * u) / m00[:, None] - mean * mean                       # mu02, mu20
    mu11 = sums[:, 2] @ u / m00 - mean[:, 0] * mean[:, 1]
    spread = np.sqrt(4 * mu11 * mu11 + (second[:, 0] - second[:, 1]) ** 2)
    with np.errstate(divide="ignore", invalid="ignore"):
        elongation = np.sqrt((second.sum(axis=1) + spread) / (second.sum(axis=1) - spread))
    area = lit_rows[idx].sum(axis=1)
    peak = crops[idx].reshape(len(idx), -1).max(axis=1).astype(float)
    box_area = box[:, 0] * box[:, 1]
    centre = first + box / 2                                                          # (P, 2): y, x
    near = ((centre[:, ::-1] - points[idx]) ** 2).sum(axis=1) <= radius[idx] ** 2
    contrast = peak - level[idx]
    margin = config.roi_margin_px
    for k in np.flatnonzero(contrast < config.min_contrast).tolist():
        # a faint blob: its contrast from the darkest pixel within its box and margin, as
        # the per-window method takes it
        (y0, x0), (y1, x1) = np.maximum(first[k] - margin, 0), np.minimum(last[k] + margin, size)
        contrast[k] = peak[k] - float(crops[idx[k], y0:y1, x0:x1].min())
    clean = (area >= CLEAN_FILL * box_area) & (elongation <= CLEAN_ELONGATION)
    accepted = (clean & (box_area >= config.min_area_px) & (area >= config.min_area_px)
                & (area <= config.max_area_px) & (contrast >= config.min_contrast) & near)
    status[idx[clean]] = NONE
    status[idx[accepted]] = BLOB
    found = idx[accepted]
    rows[found, :2] = mean[accepted, ::-1] + size // 2 + origin[found]
    rows[found, 2], rows[found, 3], rows[found, 4] = area[accepted], peak[accepted], contrast[accepted]
    return status, rows


def window_detections(images: Sequence[np.ndarray], points: np.ndarray, radius: np.ndarray,
                      blobs: WindowBlobs, config: DetectConfig) -> list[Detections]:
    """Every blob found in each camera's windows: the measured ones, and those of the MIXED
    windows by the per-window method (capture.detect.window_rows); a blob whole in two
    windows once. One Detections per camera (what `MarkerDetector.windows` finds)."""
    out = []
    for c, image in enumerate(images):
        rows = [tuple(r) for r in blobs.rows[c][blobs.status[c] == BLOB].tolist()]
        for k in np.flatnonzero(blobs.status[c] == MIXED).tolist():
            rows += window_rows(image, config, float(points[c, k, 0]), float(points[c, k, 1]), float(radius[c, k]))
        out.append(Detections.from_rows(unique_rows(rows)))
    return out
