"""capture.windows' measurement of the windows of one image, compiled (capture.jit).

The per-window method (capture.detect.window_rows, the reference the tests hold this to)
step by step: the window's candidate level (its brightest side's mean plus half
`min_contrast`), its candidate pixels' 8-connected pieces, those touching the window's
edge left out, and in each other piece the blobs of capture.detect.piece_blobs (seeds:
the piece's brightest pixel left, first in raster order; capture.detect.measure_blob's two
passes, ring quartiles, threshold, the 8-connected blob about the seed, its moments, the
acceptance tests, and the same again at `split_fraction` for a blob refused once cut out),
kept where the centre lies within the window's radius of its point. Only a window larger
than the image (or holding more than MAX_ROWS blobs) is left to the reference. Sums of
the weights are integers, exact in any order.
"""

from __future__ import annotations

import math

import numpy as np

from .jit import njit

#: A window's count when the per-window method must measure it (capture.windows).
MIXED = -1
#: Blobs of one window the kernel keeps at most (more: MIXED).
MAX_ROWS = 8
#: Fields of a row: capture.detect.FIELDS (the order _cut writes them in).
N_FIELDS = 9


@njit
def _below(limit, dy2):  # pragma: no cover - compiled
    """The largest dx >= 0 with dx^2 + dy2 < limit, -1 if none (the exact integer test)."""
    if dy2 >= limit:
        return -1
    dx = int(math.sqrt(limit - dy2))
    while dx >= 0 and dx * dx + dy2 >= limit:
        dx -= 1
    while (dx + 1) * (dx + 1) + dy2 < limit:
        dx += 1
    return dx


@njit
def _ring_quartiles(image, sx, sy, rho, ring_width, histogram):  # pragma: no cover - compiled
    """capture.detect.ring_quartiles: (ok, upper quartile, lower quartile). The ring's pixels
    row by row (each row's run between the two circles), their levels counted in `histogram`
    (256,) (quartiles by nearest rank, as from the sorted levels)."""
    height, width = image.shape
    reach = int(math.ceil(rho + ring_width))
    lo2 = rho * rho
    hi2 = (rho + ring_width) * (rho + ring_width)
    for v in range(256):
        histogram[v] = 0
    n = 0
    for dy in range(-reach, reach + 1):
        y = sy + dy
        if y < 0 or y >= height:
            continue
        dy2 = dy * dy
        outer = _below(hi2, dy2)
        inner = _below(lo2, dy2) + 1        # the smallest dx >= 0 with dx^2 + dy^2 >= rho^2
        for dx in range(inner, outer + 1):
            x = sx + dx
            if x < width:
                histogram[image[y, x]] += 1
                n += 1
            x = sx - dx
            if dx > 0 and x >= 0:
                histogram[image[y, x]] += 1
                n += 1
    if n < 8:
        return False, 0.0, 0.0
    low_rank, high_rank = (n - 1) // 4, (3 * (n - 1)) // 4
    low = -1
    seen = 0
    for v in range(256):
        seen += histogram[v]
        if low < 0 and seen > low_rank:
            low = v
        if seen > high_rank:
            return True, float(v), float(low)
    return True, 255.0, float(low)


@njit
def _cut(image, sx, sy, rho, params, fraction, final, work, labels, stack, out, marks, n_marks
         ):  # pragma: no cover - compiled
    """One pass of capture.detect._cut about (sx, sy), threshold at `fraction` of the contrast.
    Appends the blob's pixels (x, y) to `marks` after the first `n_marks` and writes
    out[:N_FIELDS] (the row), out[9] T, out[10], out[11] the centroid. Returns (0 no blob cut
    out, 1 cut out but refused, 2 accepted (final pass) or centroid found (first pass); the
    number of marks). labels: (side^2,) int64 for a square of side 2 ceil(rho) + 1 about the
    seed, a pixel of this pass's blob where it holds this pass's stamp (work[256] counts the
    passes, work[257:] holds the disc's rows); stack (4 side^2 + 4, 2) (a run pushes at most
    one pixel per run it touches in the rows above and below: width + 3)."""
    min_contrast = params[0]
    min_area, max_area, max_elongation = params[2], params[3], params[4]
    height, width = image.shape
    ok, bg, low = _ring_quartiles(image, sx, sy, rho, params[9], work)
    if not ok:
        out[9] = 0
        return 0, n_marks
    reach = int(math.ceil(rho))
    side = 2 * reach + 1
    rho2 = rho * rho
    peak = np.int64(image[sy, sx])
    if final:
        for dy in range(max(-reach, -sy), min(reach, height - 1 - sy) + 1):
            y = sy + dy
            half = _below(rho2, dy * dy)
            for x in range(max(sx - half, 0), min(sx + half, width - 1) + 1):
                if image[y, x] > peak:
                    peak = np.int64(image[y, x])
    contrast = float(peak) - bg
    level = int(math.floor(bg + fraction * contrast))
    out[9] = level
    if contrast < min_contrast or np.int64(image[sy, sx]) <= level:
        return 0, n_marks
    work[256] += 1
    stamp = work[256]
    # the disc's half-width in each row (work[257:]: from the top row, dy = -reach)
    for i in range(side):
        work[257 + i] = _below(rho2, (i - reach) * (i - reach))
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
    # the 8-connected blob of the pixels above T inside the disc about the seed, run by run
    # (scanline fill: each run extended left and right, the rows above and below scanned
    # along it for the runs they touch)
    stack[0, 0] = 0
    stack[0, 1] = 0
    top = 1
    while top > 0:
        top -= 1
        dx = stack[top, 0]
        dy = stack[top, 1]
        row = (dy + reach) * side + reach
        if labels[row + dx] == stamp:
            continue
        y = sy + dy
        half = work[257 + dy + reach]
        lo = max(-half, -sx)
        hi = min(half, width - 1 - sx)
        xl = dx
        while xl > lo and labels[row + xl - 1] != stamp and np.int64(image[y, sx + xl - 1]) > level:
            xl -= 1
        xr = dx
        while xr < hi and labels[row + xr + 1] != stamp and np.int64(image[y, sx + xr + 1]) > level:
            xr += 1
        for x in range(xl, xr + 1):
            labels[row + x] = stamp
            marks[n_marks, 0] = sx + x
            marks[n_marks, 1] = y
            n_marks += 1
            w = np.int64(image[y, sx + x]) - level
            area += 1
            m00 += w
            s10 += w * x
            s01 += w * dy
            s20 += w * x * x
            s11 += w * x * dy
            s02 += w * dy * dy
            s30 += w * x * x * x
            s21 += w * x * x * dy
            s12 += w * x * dy * dy
            s03 += w * dy * dy * dy
            if x * x + dy * dy >= edge2:
                spill = True
        for ny in range(dy - 1, dy + 2, 2):
            if ny < -reach or ny > reach or sy + ny < 0 or sy + ny >= height:
                continue
            half = work[257 + ny + reach]
            nrow = (ny + reach) * side + reach
            run = False
            for nx in range(max(xl - 1, -half, -sx), min(xr + 1, half, width - 1 - sx) + 1):
                if labels[nrow + nx] != stamp and np.int64(image[sy + ny, sx + nx]) > level:
                    if not run:
                        stack[top, 0] = nx
                        stack[top, 1] = ny
                        top += 1
                        run = True
                else:
                    run = False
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
        return 2, n_marks
    if spill or area < min_area or area > max_area or not elongation <= max_elongation:
        return 1, n_marks
    out[0] = cx + sx
    out[1] = cy + sy
    out[2] = area
    out[3] = peak
    out[4] = contrast
    out[5] = bg
    out[6] = low
    out[7] = elongation
    out[8] = skew
    return 2, n_marks


@njit
def _two_passes(image, sx, sy, marker_px, params, fraction, work, labels, stack, out, marks
                ):  # pragma: no cover - compiled
    """capture.detect._two_passes: (row accepted (in out[:N_FIELDS]), the first pass's T, whether
    pixels were cut out, how many (in marks))."""
    rho = params[6] * marker_px + params[7]
    height, width = image.shape
    got, n = _cut(image, sx, sy, rho + marker_px, params, fraction, False, work, labels, stack, out, marks, 0)
    if got == 0:
        return False, int(out[9]), False, 0
    level = int(out[9])
    cx = int(np.rint(out[10]))
    cy = int(np.rint(out[11]))
    if not (0 <= cx < width and 0 <= cy < height):
        return False, level, True, n
    got, n = _cut(image, cx, cy, rho, params, fraction, True, work, labels, stack, out, marks, n)
    return got == 2, level, True, n


@njit
def _measure_blob(image, sx, sy, marker_px, params, work, labels, stack, out, marks):  # pragma: no cover - compiled
    """capture.detect.measure_blob: (row accepted (in out[:N_FIELDS]), T, pixels cut out, how many)."""
    got, level, cut_out, n = _two_passes(image, sx, sy, marker_px, params, params[1], work, labels, stack, out, marks)
    if not got and cut_out:
        got, _, cut_out, n = _two_passes(image, sx, sy, marker_px, params, params[8], work, labels, stack, out,
                                         marks)
    return got, level, cut_out, n


@njit
def measure_windows(image, points, radius, marker_px, params, count, rows):  # pragma: no cover - compiled
    """Measure the windows about `points` (K, 2) px with `radius` (K,) px, the marker's image
    radius `marker_px` (K,) px, in `image` (H, W) uint8; writes count (K,) int8 (the blobs
    found, or MIXED) and rows (K, MAX_ROWS, N_FIELDS) (NaN past the count). params:
    min_contrast, edge_fraction, min_area_px, max_area_px, max_elongation, min_threshold,
    ring_factor, ring_gap_px, split_fraction, capture.detect's RING_WIDTH and
    MAX_BLOBS_PER_PIECE (given, not imported: a kernel's disk cache does not see another
    module's constants change)."""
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
    reach_max = int(math.ceil(widest + params[9])) + 1
    side_max = 2 * reach_max + 1
    labels = np.zeros(side_max * side_max, np.int64)
    stack = np.empty((4 * side_max * side_max + 4, 2), np.int64)
    work = np.zeros(257 + side_max, np.int64)           # a ring's histogram, the passes so far, a disc's rows
    marks = np.empty((2 * side_max * side_max, 2), np.int64)
    piece = np.zeros(largest * largest, np.int64)       # each window pixel's piece (below `base`: none yet)
    taken = np.zeros(largest * largest, np.int64)       # stamp of the piece whose blobs took the pixel
    # a run pushes at most one pixel per run of the rows above and below along it (width + 3):
    # at most 4 pushes per pixel filled
    stack_x = np.empty(4 * largest * largest + 4, np.int64)
    stack_y = np.empty(4 * largest * largest + 4, np.int64)
    order_x = np.empty(largest * largest, np.int64)     # the pieces' pixels, piece after piece
    order_y = np.empty(largest * largest, np.int64)
    start = np.empty(largest * largest + 1, np.int64)   # piece p's pixels: order[start[p]:start[p + 1]]
    inner = np.empty(largest * largest, np.bool_)       # the piece does not touch the window's edge
    out = np.zeros(12)
    stamp = 0
    base = 1
    for k in range(n):
        count[k] = 0
        for s in range(MAX_ROWS):
            for j in range(N_FIELDS):
                rows[k, s, j] = np.nan
        px, py, r, m = points[k, 0], points[k, 1], radius[k], marker_px[k]
        if math.isnan(px + py + r + m):
            continue
        half = int(math.ceil(r))
        size = 2 * half + 1
        if width - size < 0 or height - size < 0:
            count[k] = MIXED    # an image smaller than the window: the per-window method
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
        # the candidate pixels' 8-connected pieces (which pixel of a piece comes first does not
        # matter: seeds are chosen by value, ties by raster order)
        base += size * size + 1
        n_pieces = 0
        filled = 0
        for y in range(size):
            brightest = 0
            for x in range(x0, x0 + size):
                brightest = max(brightest, image[y0 + y, x])
            if brightest <= level:
                continue            # no candidate in this row (most rows of a window)
            for x in range(size):
                if np.int64(image[y0 + y, x0 + x]) <= level or piece[y * size + x] >= base:
                    continue
                start[n_pieces] = filled
                label = base + n_pieces
                edge = False
                # the piece, run by run (scanline fill, as capture.windows_kernel._cut's)
                stack_x[0] = x
                stack_y[0] = y
                depth = 1
                while depth > 0:
                    depth -= 1
                    cx = stack_x[depth]
                    cy = stack_y[depth]
                    row = cy * size
                    if piece[row + cx] >= base:
                        continue
                    xl = cx
                    while xl > 0 and piece[row + xl - 1] < base and np.int64(image[y0 + cy, x0 + xl - 1]) > level:
                        xl -= 1
                    xr = cx
                    while (xr < size - 1 and piece[row + xr + 1] < base
                           and np.int64(image[y0 + cy, x0 + xr + 1]) > level):
                        xr += 1
                    for xx in range(xl, xr + 1):
                        piece[row + xx] = label
                        order_x[filled] = xx
                        order_y[filled] = cy
                        filled += 1
                    if cy == 0 or cy == size - 1 or xl == 0 or xr == size - 1:
                        edge = True
                    for ny in range(cy - 1, cy + 2, 2):
                        if ny < 0 or ny >= size:
                            continue
                        nrow = ny * size
                        run = False
                        for nx in range(max(xl - 1, 0), min(xr + 1, size - 1) + 1):
                            if piece[nrow + nx] < base and np.int64(image[y0 + ny, x0 + nx]) > level:
                                if not run:
                                    stack_x[depth] = nx
                                    stack_y[depth] = ny
                                    depth += 1
                                    run = True
                            else:
                                run = False
                inner[n_pieces] = not edge
                n_pieces += 1
        start[n_pieces] = filled
        found = 0
        for p in range(n_pieces):
            if not inner[p]:
                continue            # the window that holds it whole finds it
            stamp += 1
            floor = -1
            first = True
            for _ in range(int(params[10])):
                best = -1
                best_value = -1
                for t in range(start[p], start[p + 1]):
                    i = order_y[t] * size + order_x[t]
                    v = np.int64(image[y0 + order_y[t], x0 + order_x[t]])
                    if taken[i] != stamp and v > floor and (v > best_value or (v == best_value and i < best)):
                        best = i
                        best_value = v
                if best < 0:
                    break
                sy = y0 + best // size
                sx = x0 + best % size
                got, blob_level, cut_out, n_marks = _measure_blob(image, sx, sy, m, params, work, labels, stack,
                                                                  out, marks)
                if first:
                    if not cut_out:
                        break       # the piece's brightest pixel does not stand out from its surround
                    floor = blob_level
                    first = False
                if got and (out[0] - px) ** 2 + (out[1] - py) ** 2 <= r * r:
                    if found < MAX_ROWS:
                        for j in range(N_FIELDS):
                            rows[k, found, j] = out[j]
                    found += 1
                taken[best] = stamp
                for t in range(n_marks):
                    x = marks[t, 0] - x0
                    y = marks[t, 1] - y0
                    if 0 <= x < size and 0 <= y < size:
                        taken[y * size + x] = stamp
        count[k] = found if found <= MAX_ROWS else MIXED


@njit
def measure_pieces(image, labels, stats, params, radii, rows):  # pragma: no cover - compiled
    """capture.detect.MarkerDetector's search of a whole image, its pieces measured here: for
    each 8-connected candidate piece p >= 1 (labels (H, W) int32 and stats (n, 5) int32 of
    cv2.connectedComponentsWithStats over the image's candidate pixels) whose bounding box
    holds at least min_area_px pixels and which has at most 4 max_area_px pixels, the blobs of
    capture.detect.piece_blobs seeded as there, each measured at the smallest of `radii` px
    whose blob fits its ring (capture.detect._fitting_ring; else at the largest). Writes rows
    (R, N_FIELDS) in the reference's order (pieces by label, their blobs as found); returns
    how many, or -1 when `rows` has too few. params as for measure_windows."""
    min_area, max_area = params[2], params[3]
    ring_factor, ring_gap = params[6], params[7]
    n = stats.shape[0]
    box_max = 1
    area_max = 1
    for p in range(1, n):
        if stats[p, 2] * stats[p, 3] >= min_area and stats[p, 4] <= 4 * max_area:
            box_max = max(box_max, stats[p, 2] * stats[p, 3])
            area_max = max(area_max, stats[p, 4])
    widest = 1.0
    for r in radii:
        widest = max(widest, ring_factor * r + ring_gap + r)
    reach_max = int(math.ceil(widest + params[9])) + 1
    side_max = 2 * reach_max + 1
    blob_labels = np.zeros(side_max * side_max, np.int64)
    stack = np.empty((4 * side_max * side_max + 4, 2), np.int64)
    work = np.zeros(257 + side_max, np.int64)
    marks = np.empty((2 * side_max * side_max, 2), np.int64)
    out = np.zeros(12)
    taken = np.zeros(box_max, np.int64)          # stamp of the piece whose blobs took the pixel (its box)
    xs = np.empty(area_max, np.int64)
    ys = np.empty(area_max, np.int64)
    stamp = 0
    found = 0
    for p in range(1, n):
        bx, by, bw, bh = stats[p, 0], stats[p, 1], stats[p, 2], stats[p, 3]
        if bw * bh < min_area or stats[p, 4] > 4 * max_area:
            continue
        count = 0
        for y in range(by, by + bh):
            for x in range(bx, bx + bw):
                if labels[y, x] == p:
                    xs[count] = x
                    ys[count] = y
                    count += 1
        stamp += 1
        floor = -1
        first = True
        for _ in range(int(params[10])):
            best = -1
            best_value = -1
            for t in range(count):          # raster order: the first of equal levels wins
                v = np.int64(image[ys[t], xs[t]])
                if taken[(ys[t] - by) * bw + xs[t] - bx] != stamp and v > floor and v > best_value:
                    best = t
                    best_value = v
            if best < 0:
                break
            sx = xs[best]
            sy = ys[best]
            got = False
            level = 0
            cut_out = False
            n_marks = 0
            for r in radii:
                got, level, cut_out, n_marks = _measure_blob(image, sx, sy, r, params, work, blob_labels, stack,
                                                             out, marks)
                if got and math.sqrt(out[2] / math.pi) <= r:
                    break
            if first:
                if not cut_out:
                    break           # the piece's brightest pixel does not stand out from its surround
                floor = level
                first = False
            if got:
                if found >= rows.shape[0]:
                    return -1
                for j in range(N_FIELDS):
                    rows[found, j] = out[j]
                found += 1
            taken[(sy - by) * bw + sx - bx] = stamp
            for t in range(n_marks):
                x = marks[t, 0] - bx
                y = marks[t, 1] - by
                if 0 <= x < bw and 0 <= y < bh:
                    taken[y * bw + x] = stamp
    return found
