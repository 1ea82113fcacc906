"""Marker detection by local contrast and shape: sub-pixel centres of round blobs that stand
out from the skin right around them, with what each blob looks like (its quality).

A marker is a disc brighter than its immediate surround, whatever the surround's own
level: dark or light skin, a saturated marker or not, full- or limited-range video. So
nothing here is a fraction of the background or a fixed grey level. Per blob
(`measure_blob`), from a seed pixel (the blob's brightest, the first in raster order):

1. the surround: the pixels of a ring about the seed at radius rho (outside the disc the
   marker makes there, see below); its upper quartile is the skin level `bg` (an
   occluder, hair or the room may darken part of the ring: the upper quartile stays on
   the skin while they take less than three quarters of it), its lower quartile `low`;
2. contrast = peak - bg must reach `min_contrast`;
3. the blob: the pixels above T = bg + edge_fraction (peak - bg) connected to the seed
   (8-connected) inside the ring; at half the contrast the threshold crosses a blurred
   disc's rim at its radius, whether the marker saturates (its top is flat) or not;
4. the centre: the centroid of the weights I - T over the blob (a level uniform over it
   does not bias a symmetric blob, and the background carries no weight); the second
   moments give its elongation, the third its asymmetry (skew: 0 for any symmetric blob,
   not for a disc with a piece cut off by an eyebrow, a face edge or a glasses rim).

Where a blob is looked for:
- while tracking, in a window about each predicted marker (`window_rows`): candidates are
  the 8-connected pieces above the window's brightest side's mean plus half `min_contrast`
  that lie off the window's edge (a piece cut by it is the window's that holds it whole);
  rho comes from the marker's expected radius there (known from its predicted distance);
- in a whole image (`MarkerDetector`): candidates above the local background (the median
  of each cell's neighbourhood in an 8x smaller copy) plus half `min_contrast`; rho is
  chosen per blob, the smallest of `marker_radii_px` whose blob fits inside it.
A candidate piece can hold more than one blob (two markers whose rims touch): after each
blob, the brightest pixel of the piece above that blob's T outside every blob measured so
far seeds the next.

Pixel convention (OpenCV's, as in `capture.camera`): the centre of pixel (row i, column j)
is at (x, y) = (j, i).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

#: Fields of a detection row, in order (pixels, grey levels, dimensionless).
FIELDS = ("x", "y", "area", "peak", "contrast", "bg", "low", "elongation", "skew")
#: The ring about the seed is this wide (px).
RING_WIDTH = 1.5
#: A blob looked for from one candidate piece: at most this many.
MAX_BLOBS_PER_PIECE = 4


@dataclass(frozen=True)
class DetectConfig:
    """Detection settings (data/reconstruct.toml, [detect]); see that file for their meaning."""

    min_threshold: int
    min_contrast: float
    edge_fraction: float
    split_fraction: float
    ring_factor: float
    ring_gap_px: float
    marker_radii_px: tuple[float, ...]
    background_cell_px: int
    background_cells: int
    min_area_px: float
    max_area_px: float
    max_elongation: float
    search_margin_px: float
    full_frame_every: int

    def ring_radius(self, marker_px: float) -> float:
        """rho (px) for a marker of image radius `marker_px`."""
        return self.ring_factor * marker_px + self.ring_gap_px

    def candidate_level(self, background):
        """The grey level candidate pixels exceed over a background level (float or array)."""
        return np.maximum(np.floor(np.asarray(background) + self.min_contrast / 2), self.min_threshold)


@dataclass
class Detections:
    """The markers found in one image: rows (n, len(FIELDS)) of `FIELDS`.

    x, y: sub-pixel centre (distorted px); area: pixels of the blob; peak: its brightest
    level; contrast: peak - bg; bg, low: upper and lower quartile of the ring about it;
    elongation: ratio of the principal axes of its weights (1 for a disc); skew: their
    asymmetry (0 for a symmetric blob).
    """

    rows: np.ndarray

    def __len__(self) -> int:
        return len(self.rows)

    @property
    def centres(self) -> np.ndarray:
        return self.rows[:, :2]

    @property
    def areas(self) -> np.ndarray:
        return self.rows[:, 2]

    @property
    def peaks(self) -> np.ndarray:
        return self.rows[:, 3]

    @property
    def contrast(self) -> np.ndarray:
        return self.rows[:, 4]

    @classmethod
    def empty(cls) -> "Detections":
        return cls(np.zeros((0, len(FIELDS))))

    @classmethod
    def from_rows(cls, rows: list) -> "Detections":
        if not rows:
            return cls.empty()
        return cls(np.array(rows, dtype=float).reshape(-1, len(FIELDS)))


def to_grey(image: np.ndarray) -> np.ndarray:
    """An (H, W) uint8 grey image from (H, W), (H, W, 1) or RGB (H, W, 3) uint8."""
    if image.ndim == 3:
        if image.shape[2] == 1:
            return image[..., 0]
        return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    return image


def background_levels(grey: np.ndarray, cell_px: int, cells: int) -> np.ndarray:
    """Local background of an image, one level per cell_px x cell_px cell, (h // cell, w // cell) float32.

    The cells' mean levels (an area-averaged copy), then the median over the
    (2 cells + 1)^2 cells around each: a bright blob covers a few cells only, so it does
    not raise the median, which follows the skin and the room's lighting.
    """
    h, w = grey.shape
    small = cv2.resize(grey, (max(w // cell_px, 1), max(h // cell_px, 1)), interpolation=cv2.INTER_AREA)
    return cv2.medianBlur(small, 2 * cells + 1).astype(np.float32)


@lru_cache(maxsize=256)
def ring_offsets(rho: float) -> np.ndarray:
    """(n, 2) integer offsets (dx, dy) of the pixels at rho <= distance < rho + RING_WIDTH."""
    reach = int(math.ceil(rho + RING_WIDTH))
    d = np.arange(-reach, reach + 1)
    dx, dy = np.meshgrid(d, d)
    r2 = dx * dx + dy * dy
    keep = (r2 >= rho * rho) & (r2 < (rho + RING_WIDTH) ** 2)
    out = np.column_stack([dx[keep], dy[keep]])
    out.flags.writeable = False
    return out


@lru_cache(maxsize=64)
def _square(reach: int) -> tuple[np.ndarray, np.ndarray]:
    """Offsets dx, dy (2 reach + 1, 2 reach + 1) of a square about a pixel."""
    dx, dy = np.meshgrid(np.arange(-reach, reach + 1), np.arange(-reach, reach + 1))
    dx.flags.writeable = False
    dy.flags.writeable = False
    return dx, dy


def ring_quartiles(grey: np.ndarray, sx: int, sy: int, rho: float) -> tuple[float, float] | None:
    """Upper and lower quartile (nearest rank) of the ring of radius rho about pixel (sx, sy);
    None where fewer than 8 of its pixels are in the image."""
    off = ring_offsets(rho)
    x, y = off[:, 0] + sx, off[:, 1] + sy
    h, w = grey.shape
    inside = (x >= 0) & (x < w) & (y >= 0) & (y < h)
    if inside.sum() < 8:
        return None
    v = np.sort(grey[y[inside], x[inside]].astype(np.int64))
    n = len(v)
    return float(v[(3 * (n - 1)) // 4]), float(v[(n - 1) // 4])


def blob_moments(offsets: np.ndarray, weights: np.ndarray) -> tuple[float, float, float, float]:
    """Centroid offset (dx, dy), elongation and skew of weights (n,) at integer offsets (n, 2).

    Elongation: sqrt of the ratio of the principal second moments; skew: the length of
    sum w r^2 (x, y) over the central coordinates, over m00 sigma^3 (sigma^2 the mean square
    radius): 0 for a symmetric blob.
    """
    w = weights.astype(np.int64)
    x, y = offsets[:, 0].astype(np.int64), offsets[:, 1].astype(np.int64)
    m00 = float(w.sum())
    sums = [float((w * x ** a * y ** b).sum()) for a, b in ((1, 0), (0, 1), (2, 0), (1, 1), (0, 2),
                                                           (3, 0), (2, 1), (1, 2), (0, 3))]
    return _moments_from_sums(m00, *sums)


def _moments_from_sums(m00, s10, s01, s20, s11, s02, s30, s21, s12, s03):
    """`blob_moments` from the raw weighted sums about the seed (shared with the kernel's formula)."""
    cx, cy = s10 / m00, s01 / m00
    c20 = s20 / m00 - cx * cx
    c02 = s02 / m00 - cy * cy
    c11 = s11 / m00 - cx * cy
    c30 = s30 / m00 - 3 * cx * s20 / m00 + 2 * cx ** 3
    c03 = s03 / m00 - 3 * cy * s02 / m00 + 2 * cy ** 3
    c21 = s21 / m00 - 2 * cx * s11 / m00 - cy * s20 / m00 + 2 * cx * cx * cy
    c12 = s12 / m00 - 2 * cy * s11 / m00 - cx * s02 / m00 + 2 * cx * cy * cy
    spread = math.sqrt(4 * c11 * c11 + (c20 - c02) ** 2)
    both = c20 + c02
    elongation = math.sqrt((both + spread) / (both - spread)) if both - spread > 0 else math.inf
    sigma3 = both ** 1.5 if both > 0 else math.inf
    skew = math.hypot(c30 + c12, c21 + c03) / sigma3
    return cx, cy, elongation, skew


def _cut(grey: np.ndarray, sx: int, sy: int, rho: float, config: DetectConfig, fraction: float, final: bool):
    """One pass of `measure_blob` about pixel (sx, sy) with a ring of radius rho, threshold
    at `fraction` of the contrast: (row or None, T, offsets of the blob's pixels from
    (sx, sy) or None, centroid (x, y) or None)."""
    h, w = grey.shape
    ring = ring_quartiles(grey, sx, sy, rho)
    if ring is None:
        return None, 0, None, None
    bg, low = ring
    peak = int(grey[sy, sx])
    reach = int(math.ceil(rho))
    x0, y0, x1, y1 = max(sx - reach, 0), max(sy - reach, 0), min(sx + reach + 1, w), min(sy + reach + 1, h)
    crop = grey[y0:y1, x0:x1]
    full_dx, full_dy = _square(reach)
    dx = full_dx[y0 - sy + reach:y1 - sy + reach, x0 - sx + reach:x1 - sx + reach]
    dy = full_dy[y0 - sy + reach:y1 - sy + reach, x0 - sx + reach:x1 - sx + reach]
    inside = dx * dx + dy * dy < rho * rho
    if final:
        peak = int(crop[inside].max())
    contrast = peak - bg
    level = int(math.floor(bg + fraction * contrast))
    if contrast < config.min_contrast or grey[sy, sx] <= level:
        return None, level, None, None
    binary = ((crop > level) & inside).astype(np.uint8)
    _, labels = cv2.connectedComponents(binary, connectivity=8)
    mine = labels == labels[sy - y0, sx - x0]
    offsets = np.column_stack([dx[mine], dy[mine]])
    cx, cy, elongation, skew = blob_moments(offsets, crop[mine].astype(np.int64) - level)
    if not final:
        return None, level, offsets, (cx + sx, cy + sy)
    area = len(offsets)
    if ((offsets[:, 0] ** 2 + offsets[:, 1] ** 2 >= (rho - 1) ** 2).any()     # larger than a marker here
            or not config.min_area_px <= area <= config.max_area_px or not elongation <= config.max_elongation):
        return None, level, offsets, None
    row = (cx + sx, cy + sy, float(area), float(peak), float(contrast), bg, low, elongation, skew)
    return row, level, offsets, (cx + sx, cy + sy)


def measure_blob(grey: np.ndarray, sx: int, sy: int, marker_px: float, config: DetectConfig
                 ) -> tuple[tuple | None, int, np.ndarray | None]:
    """The blob seeded at pixel (sx, sy), a marker of image radius about `marker_px` (see
    the module docstring). The seed may lie anywhere on the blob (its brightest pixel, on a
    saturated or noisy top): a first pass with a ring wider by `marker_px` finds the blob's
    centroid, about whose pixel the second pass measures it. A blob refused at
    `edge_fraction` (two markers whose blurred rims merge there) is measured again at
    `split_fraction`, where they come apart.

    Returns (row of FIELDS or None if it is no marker, the first pass's threshold T, the
    pixels cut out, offsets (n, 2) from the seed, or None where none were).
    """
    row, level, offsets = _two_passes(grey, sx, sy, marker_px, config, config.edge_fraction)
    if row is None and offsets is not None:
        row, _, offsets = _two_passes(grey, sx, sy, marker_px, config, config.split_fraction)
    return row, level, offsets


def _two_passes(grey: np.ndarray, sx: int, sy: int, marker_px: float, config: DetectConfig, fraction: float):
    rho = config.ring_radius(marker_px)
    _, level, offsets, centroid = _cut(grey, sx, sy, rho + marker_px, config, fraction, final=False)
    if centroid is None:
        return None, level, offsets
    cx, cy = int(np.rint(centroid[0])), int(np.rint(centroid[1]))
    h, w = grey.shape
    if not (0 <= cx < w and 0 <= cy < h):
        return None, level, offsets
    row, _, second, _ = _cut(grey, cx, cy, rho, config, fraction, final=True)
    if second is not None:
        offsets = np.vstack([offsets, second + (cx - sx, cy - sy)])
    return row, level, offsets


def piece_blobs(grey: np.ndarray, piece_x: np.ndarray, piece_y: np.ndarray, rho_of) -> list:
    """The blobs of one candidate piece, pixels (piece_x, piece_y) of `grey` (raster order).

    rho_of(sx, sy) -> (row or None, level, offsets): the measurement at a seed. The first
    seed is the piece's brightest pixel (first in raster order; if nothing is cut out there,
    the piece holds no marker); after each, the brightest pixel of the piece above the first
    blob's threshold outside every blob cut out so far.
    """
    values = grey[piece_y, piece_x].astype(np.int64)
    left = np.ones(len(values), dtype=bool)
    rows = []
    floor = None
    for _ in range(MAX_BLOBS_PER_PIECE):
        candidates = np.flatnonzero(left & (values > floor)) if floor is not None else np.flatnonzero(left)
        if candidates.size == 0:
            break
        k = candidates[np.argmax(values[candidates])]
        sx, sy = int(piece_x[k]), int(piece_y[k])
        row, level, offsets = rho_of(sx, sy)
        if floor is None:
            if offsets is None:
                break        # the piece's brightest pixel does not stand out from its surround
            floor = level
        if row is not None:
            rows.append(row)
        left[k] = False
        if offsets is not None:
            taken = set(zip((offsets[:, 0] + sx).tolist(), (offsets[:, 1] + sy).tolist()))
            left &= np.array([(px, py) not in taken for px, py in zip(piece_x.tolist(), piece_y.tolist())])
    return rows


def _pieces(binary: np.ndarray) -> list[tuple[np.ndarray, np.ndarray, tuple[int, int, int, int]]]:
    """The 8-connected pieces of a binary image: (xs, ys in raster order, box (x, y, w, h))."""
    n, labels, stats, _ = cv2.connectedComponentsWithStats(binary, connectivity=8)
    out = []
    if n <= 1:
        return out
    ys, xs = np.nonzero(labels)
    lab = labels[ys, xs]
    order = np.argsort(lab, kind="stable")
    ys, xs, lab = ys[order], xs[order], lab[order]
    bounds = np.searchsorted(lab, np.arange(1, n + 1))
    for k in range(1, n):
        sel = slice(bounds[k - 1], bounds[k])
        out.append((xs[sel], ys[sel], tuple(int(v) for v in stats[k, :4])))
    return out


class MarkerDetector:
    """Detection of one camera's frames, reusing its working buffers from frame to frame.

    (Fresh full-frame buffers cost page faults that can outweigh the detection itself.)
    Call it with an image (and optionally a region) to search all of it, or use
    `windows` to search around predicted markers only.
    """

    def __init__(self, config: DetectConfig):
        self.config = config
        self._binary: np.ndarray | None = None
        self._levels: np.ndarray | None = None

    def _buffers(self, shape: tuple[int, int]) -> None:
        if self._binary is None or self._binary.shape != shape:
            self._binary = np.empty(shape, np.uint8)
            self._levels = np.empty(shape, np.uint8)

    def __call__(self, image: np.ndarray, region: tuple[int, int, int, int] | None = None) -> Detections:
        """Blobs of `image` within `region` (x0, y0, x1, y1) (default all of it)."""
        sub, binary, (x0, y0) = self.candidates(image, region)
        cfg = self.config
        rows = []
        for xs, ys, (bx, by, bw, bh) in _pieces(binary):
            if bw * bh < cfg.min_area_px or len(xs) > 4 * cfg.max_area_px:
                continue
            rows += piece_blobs(sub, xs, ys, lambda sx, sy: _fitting_ring(sub, sx, sy, cfg))
        found = Detections.from_rows(unique_rows(rows))
        if x0 or y0:
            found.rows[:, :2] += (x0, y0)
        return found

    def candidates(self, image: np.ndarray, region: tuple[int, int, int, int] | None = None
                   ) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
        """The grey image within `region`, its candidate pixels (uint8 0/255, above the local
        background plus half `min_contrast`) and the region's origin (x0, y0). (Reused buffer:
        valid until the next call.)"""
        grey = to_grey(image)
        self._buffers(grey.shape)
        height, width = grey.shape
        cfg = self.config
        x0, y0, x1, y1 = region if region is not None else (0, 0, width, height)
        sub, binary, levels = grey[y0:y1, x0:x1], self._binary[y0:y1, x0:x1], self._levels[y0:y1, x0:x1]
        background = background_levels(sub, cfg.background_cell_px, cfg.background_cells)
        small = np.clip(cfg.candidate_level(background), 0, 255).astype(np.uint8)
        cv2.resize(small, (x1 - x0, y1 - y0), dst=levels, interpolation=cv2.INTER_LINEAR)
        cv2.compare(sub, levels, cv2.CMP_GT, dst=binary)
        return sub, binary, (x0, y0)

    def windows(self, image: np.ndarray, points: np.ndarray, radius: np.ndarray,
                marker_px: np.ndarray) -> Detections:
        """Blobs whose centre lies within `radius` (K,) px of `points` (K, 2) px, each
        marker's image radius about there `marker_px` (K,) px.

        Each point's square window (`window_bounds`) is searched on its own (`window_rows`);
        a blob cut by a window's edge is left to the window that holds it whole, and a blob
        found in two windows is kept once. (capture.windows does the same, compiled.)
        """
        grey = to_grey(image)
        rows: list = []
        for (px, py), r, m in zip(np.asarray(points, dtype=float).tolist(), np.asarray(radius, dtype=float).tolist(),
                                  np.asarray(marker_px, dtype=float).tolist()):
            if math.isfinite(px) and math.isfinite(py) and math.isfinite(r) and math.isfinite(m):
                rows += window_rows(grey, self.config, px, py, r, m)
        return Detections.from_rows(unique_rows(rows))


def _fitting_ring(grey: np.ndarray, sx: int, sy: int, config: DetectConfig):
    """`measure_blob` at the smallest of `marker_radii_px` whose blob fits its ring (its
    equivalent radius at most that radius): a whole image gives no expected size."""
    last = None
    for r in config.marker_radii_px:
        row, level, offsets = measure_blob(grey, sx, sy, r, config)
        last = (row, level, offsets)
        if row is not None and math.sqrt(row[2] / math.pi) <= r:
            return last
    return last


def window_bounds(px: float, py: float, radius: float, width: int, height: int) -> tuple[int, int, int] | None:
    """The window searched about a predicted marker at (px, py): origin (x0, y0) and size
    2 ceil(radius) + 1, centred on the point's nearest pixel and moved inside a width x
    height image; None if the image is smaller than that."""
    half = math.ceil(radius)
    size = 2 * half + 1
    if size > width or size > height:
        return None
    return min(max(round(px) - half, 0), width - size), min(max(round(py) - half, 0), height - size), size


def window_level(sub: np.ndarray, config: DetectConfig) -> int:
    """A window's candidate level: over the mean level of its brightest side (a window can
    straddle lit skin and the dark room; a marker stands out from the skin)."""
    size = sub.shape[0]
    sides = (int(sub[0].sum(dtype=np.int64)), int(sub[-1].sum(dtype=np.int64)), int(sub[:, 0].sum(dtype=np.int64)),
             int(sub[:, -1].sum(dtype=np.int64)))
    return int(config.candidate_level(max(sides) / size))


def window_rows(grey: np.ndarray, config: DetectConfig, px: float, py: float, r: float, marker_px: float) -> list:
    """The blobs of one window about (px, py) (`window_bounds`) whose centre lies within r px
    of the point, as rows of FIELDS; candidate pieces touching the window's edge are left
    out (the window that holds them whole finds them). marker_px: the marker's expected
    image radius there (sets the ring)."""
    height, width = grey.shape
    bounds = window_bounds(px, py, r, width, height)
    if bounds is None:
        x0, y0, x1, y1 = max(int(px - r), 0), max(int(py - r), 0), min(int(px + r) + 1, width), min(int(py + r) + 1, height)
        if x1 - x0 < 3 or y1 - y0 < 3:
            return []
        sub = grey[y0:y1, x0:x1]
        level = int(config.candidate_level(max(cv2.mean(sub[0])[0], cv2.mean(sub[-1])[0], cv2.mean(sub[:, 0])[0],
                                                   cv2.mean(sub[:, -1])[0])))
    else:
        x0, y0, size = bounds
        x1, y1 = x0 + size, y0 + size
        sub = grey[y0:y1, x0:x1]
        level = window_level(sub, config)
    binary = (sub > level).astype(np.uint8)
    rows = []
    w, h = x1 - x0, y1 - y0
    for xs, ys, (bx, by, bw, bh) in _pieces(binary):
        if bx == 0 or by == 0 or bx + bw == w or by + bh == h:
            continue
        rows += piece_blobs(grey, xs + x0, ys + y0, lambda sx, sy: measure_blob(grey, sx, sy, marker_px, config))
    return [row for row in rows if (row[0] - px) ** 2 + (row[1] - py) ** 2 <= r * r]


def unique_rows(rows: list, tol_px: float = 0.5) -> list:
    """Rows (x, y, ...) without repeats: a blob whole in two windows is found by both."""
    kept: list = []
    for row in rows:
        if not any(abs(row[0] - k[0]) < tol_px and abs(row[1] - k[1]) < tol_px for k in kept):
            kept.append(row)
    return kept


def detect_markers(image: np.ndarray, config: DetectConfig,
                   region: tuple[int, int, int, int] | None = None) -> Detections:
    """Sub-pixel centres of the marker-like blobs of one image.

    image: (H, W) uint8 grey (or RGB, converted). region: (x0, y0, x1, y1) pixels to
    search (default the whole image); centres are in the whole image's pixels either way.
    Returns the accepted blobs. (For a stream of frames, a `MarkerDetector` per camera
    reuses its buffers.)
    """
    return MarkerDetector(config)(image, region)


def detect_stream(frames: Iterable[np.ndarray], config: DetectConfig) -> Iterator[Detections]:
    """Detections of each frame as the frames arrive (memory does not grow with length)."""
    detector = MarkerDetector(config)
    for frame in frames:
        yield detector(frame)
