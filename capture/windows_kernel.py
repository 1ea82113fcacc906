"""capture.windows' measurement of the windows of one image, compiled (capture.jit).

For a window whose candidate pixels (above its brightest side's mean plus half
`min_contrast`) are one 8-connected piece off the window's edge, the blob the per-window
method (capture.detect.window_rows, the reference the tests hold this to) finds there:
the seed (the window's brightest pixel, first in raster order), the two passes of
capture.detect.measure_blob (ring quartiles, threshold, the 8-connected blob about the
seed, its moments) and the same acceptance tests. Anything the reference would look at
further (a second blob in the piece, a blob refused once cut out, which it measures again
at `split_fraction`) is left MIXED, for the per-window method. Sums of the weights are integers, exact in any order.
"""

from __future__ import annotations

import math

import numpy as np

from .jit import njit

#: Status of a window: nothing accepted in it, one blob measured, or anything else.
NONE, BLOB, MIXED = 0, 1, 2
#: Fields of a row: capture.detect.FIELDS.
N_FIELDS = 9
#: capture.detect.RING_WIDTH.
RING_WIDTH = 1.5


@njit
def _ring_quartiles(image, sx, sy, rho, buffer):  # pragma: no cover - compiled
    """capture.detect.ring_quartiles: (ok, upper quartile, lower quartile)."""
    height, width = image.shape
    reach = int(math.ceil(rho + RING_WIDTH))
    lo2 = rho * rho
    hi2 = (rho + RING_WIDTH) * (rho + RING_WIDTH)
    n = 0
    for dy in range(-reach, reach + 1):
        y = sy + dy
        if y < 0 or y >= height:
            continue
        for dx in range(-reach, reach + 1):
            x = sx + dx
            r2 = dx * dx + dy * dy
            if x < 0 or x >= width or r2 < lo2 or r2 >= hi2:
                continue
            buffer[n] = image[y, x]
            n += 1
    if n < 8:
        return False, 0.0, 0.0
    values = np.sort(buffer[:n])
    return True, float(values[(3 * (n - 1)) // 4]), float(values[(n - 1) // 4])


@njit
def _cut(image, sx, sy, rho, params, final, ring, labels, stack, out):  # pragma: no cover - compiled
    """One pass of capture.detect._cut about (sx, sy). Marks the blob's pixels in `labels`
    (a square of side 2 ceil(rho) + 1 about the seed, 1 = blob) and writes out[:N_FIELDS] (the
    row), out[9] T, out[10], out[11] the centroid. Returns 0 no blob cut out, 1 cut out but
    refused, 2 accepted (final pass) or centroid found (first pass)."""
    min_contrast, edge_fraction = params[0], params[1]
    min_area, max_area, max_elongation = params[2], params[3], params[4]
    height, width = image.shape
    ok, bg, low = _ring_quartiles(image, sx, sy, rho, ring)
    if not ok:
        out[9] = 0
        return 0
    reach = int(math.ceil(rho))
    side = 2 * reach + 1
    rho2 = rho * rho
    peak = np.int64(image[sy, sx])
    if final:
        for dy in range(-reach, reach + 1):
            y = sy + dy
            if y < 0 or y >= height:
                continue
            for dx in range(-reach, reach + 1):
                x = sx + dx
                if 0 <= x < width and dx * dx + dy * dy < rho2 and image[y, x] > peak:
                    peak = np.int64(image[y, x])
    contrast = float(peak) - bg
    level = int(math.floor(bg + edge_fraction * contrast))
    out[9] = level
    if contrast < min_contrast or np.int64(image[sy, sx]) <= level:
        return 0
    for i in range(side * side):
        labels[i] = 0
    # 8-connected flood fill from the seed over pixels above T inside the disc
    top = 0
    stack[0] = reach * side + reach
    labels[reach * side + reach] = 1
    top = 1
    area = 0
    m00 = 0
    s10 = 0
    s01 = 0
    s20 = 0
    s11 = 0
    s02 = 0
    s30 = 0
    s21 = 0
    s12 = 0
    s03 = 0
    spill = False
    edge2 = (rho - 1) * (rho - 1)
    while top > 0:
        top -= 1
        k = stack[top]
        dy = k // side - reach
        dx = k % side - reach
        w = np.int64(image[sy + dy, sx + dx]) - level
        area += 1
        m00 += w
        s10 += w * dx
        s01 += w * dy
        s20 += w * dx * dx
        s11 += w * dx * dy
        s02 += w * dy * dy
        s30 += w * dx * dx * dx
        s21 += w * dx * dx * dy
        s12 += w * dx * dy * dy
        s03 += w * dy * dy * dy
        if dx * dx + dy * dy >= edge2:
            spill = True
        for ny in range(dy - 1, dy + 2):
            y = sy + ny
            if y < 0 or y >= height or ny < -reach or ny > reach:
                continue
            for nx in range(dx - 1, dx + 2):
                x = sx + nx
                if x < 0 or x >= width or nx < -reach or nx > reach:
                    continue
                j = (ny + reach) * side + nx + reach
                if labels[j] != 0 or nx * nx + ny * ny >= rho2 or np.int64(image[y, x]) <= level:
                    continue
                labels[j] = 1
                stack[top] = j
                top += 1
    total = float(m00)
    cx = s10 / total
    cy = s01 / total
    c20 = s20 / total - cx * cx
    c02 = s02 / total - cy * cy
    c11 = s11 / total - cx * cy
    c30 = s30 / total - 3 * cx * s20 / total + 2 * cx ** 3
    c03 = s03 / total - 3 * cy * s02 / total + 2 * cy ** 3
    c21 = s21 / total - 2 * cx * s11 / total - cy * s20 / total + 2 * cx * cx * cy
    c12 = s12 / total - 2 * cy * s11 / total - cx * s02 / total + 2 * cx * cy * cy
    spread = math.sqrt(4 * c11 * c11 + (c20 - c02) ** 2)
    both = c20 + c02
    elongation = math.sqrt((both + spread) / (both - spread)) if both - spread > 0 else np.inf
    sigma3 = both ** 1.5 if both > 0 else np.inf
    skew = math.hypot(c30 + c12, c21 + c03) / sigma3
    out[10] = cx + sx
    out[11] = cy + sy
    if not final:
        return 2
    if spill or area < min_area or area > max_area or not elongation <= max_elongation:
        return 1
    out[0] = cx + sx
    out[1] = cy + sy
    out[2] = area
    out[3] = peak
    out[4] = contrast
    out[5] = bg
    out[6] = low
    out[7] = elongation
    out[8] = skew
    return 2


@njit
def _mark(labels, reach, cx, cy, x0, y0, size, taken):  # pragma: no cover - compiled
    """Copy a pass's blob (labels about (cx, cy), half-side reach) into the window's `taken`."""
    side = 2 * reach + 1
    for i in range(side):
        for j in range(side):
            if labels[i * side + j] != 0:
                y = cy + i - reach - y0
                x = cx + j - reach - x0
                if 0 <= y < size and 0 <= x < size:
                    taken[y * size + x] = 1


@njit
def measure_windows(image, points, radius, marker_px, params, status, rows):  # pragma: no cover - compiled
    """Measure the windows about `points` (K, 2) px with `radius` (K,) px, the marker's image
    radius `marker_px` (K,) px, in `image` (H, W) uint8; writes status (K,) int8 and rows
    (K, N_FIELDS) (NaN where no blob). params: min_contrast, edge_fraction, min_area_px,
    max_area_px, max_elongation, min_threshold, ring_factor, ring_gap_px."""
    min_contrast, min_threshold = params[0], params[5]
    ring_factor, ring_gap = params[6], params[7]
    height, width = image.shape
    n = points.shape[0]
    largest = 1
    widest = 1.0
    for k in range(n):
        if not math.isnan(points[k, 0] + points[k, 1] + radius[k] + marker_px[k]):
            largest = max(largest, 2 * int(math.ceil(radius[k])) + 1)
            widest = max(widest, ring_factor * marker_px[k] + ring_gap + marker_px[k])
    reach_max = int(math.ceil(widest)) + 2
    side_max = 2 * reach_max + 1
    labels = np.zeros(side_max * side_max, np.int8)
    stack = np.zeros(side_max * side_max, np.int64)
    ring = np.zeros(side_max * side_max, np.uint8)
    taken = np.zeros(largest * largest, np.int8)
    out = np.zeros(12)
    for k in range(n):
        status[k] = NONE
        for j in range(N_FIELDS):
            rows[k, j] = np.nan
        px, py, r, m = points[k, 0], points[k, 1], radius[k], marker_px[k]
        if math.isnan(px + py + r + m):
            continue
        half = int(math.ceil(r))
        size = 2 * half + 1
        if width - size < 0 or height - size < 0:
            status[k] = MIXED    # an image smaller than the window: the per-window method
            continue
        x0 = min(max(int(np.rint(px)) - half, 0), width - size)
        y0 = min(max(int(np.rint(py)) - half, 0), height - size)
        # the candidate level over the brightest side's mean
        top = 0
        bottom = 0
        left = 0
        right = 0
        for i in range(size):
            top += image[y0, x0 + i]
            bottom += image[y0 + size - 1, x0 + i]
            left += image[y0 + i, x0]
            right += image[y0 + i, x0 + size - 1]
        bg = max(max(top, bottom), max(left, right)) / size
        level = max(math.floor(bg + min_contrast / 2), min_threshold)
        # candidate pixels: one 8-connected piece off the window's edge (row by row), and the seed
        peak = -1
        seed_x = -1
        seed_y = -1
        lit_rows = 0
        runs = 0
        connected = True
        on_edge = False
        prev_first = -2
        prev_last = -2
        was_lit = False
        for y in range(size):
            first = -1
            last = -1
            pieces = 0
            for x in range(size):
                v = np.int64(image[y0 + y, x0 + x])
                if v > peak:
                    peak = v
                    seed_x = x
                    seed_y = y
                if v > level:
                    if last != x - 1:
                        pieces += 1
                    if first < 0:
                        first = x
                    last = x
            if pieces > 0:
                lit_rows += 1
                if not was_lit:
                    runs += 1
                if pieces > 1:
                    connected = False
                if prev_first >= 0 and (first > prev_last + 1 or prev_first > last + 1):
                    connected = False
                if y == 0 or y == size - 1 or first == 0 or last == size - 1:
                    on_edge = True
                prev_first = first
                prev_last = last
                was_lit = True
            else:
                prev_first = -2
                prev_last = -2
                was_lit = False
        if lit_rows == 0:
            continue                   # nothing above the candidate level
        status[k] = MIXED
        if not connected or runs != 1 or on_edge:
            continue
        sx = x0 + seed_x
        sy = y0 + seed_y
        rho = ring_factor * m + ring_gap
        for i in range(size * size):
            taken[i] = 0
        # the first pass, about the seed, with a ring wider by the marker's radius
        got = _cut(image, sx, sy, rho + m, params, False, ring, labels, stack, out)
        first_level = out[9]
        if got == 0:
            status[k] = NONE           # the brightest pixel does not stand out: no marker in the piece
            continue
        _mark(labels, int(math.ceil(rho + m)), sx, sy, x0, y0, size, taken)
        cx = int(np.rint(out[10]))
        cy = int(np.rint(out[11]))
        if not (0 <= cx < width and 0 <= cy < height):
            continue
        if _cut(image, cx, cy, rho, params, True, ring, labels, stack, out) != 2:
            continue                   # refused: the reference measures it again (split_fraction)
        _mark(labels, int(math.ceil(rho)), cx, cy, x0, y0, size, taken)
        # the reference seeds again at any pixel of the piece above the first T not cut out yet
        others = False
        for y in range(size):
            for x in range(size):
                if ((x != seed_x or y != seed_y) and taken[y * size + x] == 0
                        and np.int64(image[y0 + y, x0 + x]) > level
                        and np.int64(image[y0 + y, x0 + x]) > first_level):
                    others = True
        if others:
            continue
        status[k] = NONE
        if (out[0] - px) ** 2 + (out[1] - py) ** 2 <= r * r:
            status[k] = BLOB
            for j in range(N_FIELDS):
                rows[k, j] = out[j]
