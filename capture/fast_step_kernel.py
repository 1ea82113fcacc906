"""capture.fast_step's two steps compiled (capture.jit): the same arithmetic, one call each.

The undistortion is OpenCV's (cv2.undistortPoints with the criteria of
capture.camera.Camera.undistort_pixels: damped fixed-point iteration of the Brown-Conrady
model, at most 50 passes, until the point reprojects within 1e-12 px), the
triangulation capture.triangulate's linear pass (normal equations from the per-camera
basis, solved by cofactors). Shapes and meaning: capture.fast_step.
"""

from __future__ import annotations

import math

import numpy as np

from .jit import njit

#: Undistortion: at most this many passes, until the point reprojects this close (px).
UNDISTORT_ITERATIONS = 50
UNDISTORT_EPS_PX = 1e-12


@njit
def undistort_point(u, v, K, dist):  # pragma: no cover - compiled
    """Distorted pixel (u, v) -> undistorted normalised (x, y), K (3, 3), dist (5,) k1 k2 p1 p2 k3."""
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    k1, k2, p1, p2, k3 = dist[0], dist[1], dist[2], dist[3], dist[4]
    x = (u - cx) * (1.0 / fx)
    y = (v - cy) * (1.0 / fy)
    x0, y0 = x, y
    error = np.inf
    previous = np.inf
    alpha = 1.0   # damping, halved whenever a pass moves the point away
    for _ in range(UNDISTORT_ITERATIONS):
        if error < UNDISTORT_EPS_PX:
            break
        r2 = x * x + y * y
        icdist = 1.0 / (1 + ((k3 * r2 + k2) * r2 + k1) * r2)
        if icdist < 0:
            return (u - cx) * (1.0 / fx), (v - cy) * (1.0 / fy)
        dx = 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        dy = p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        nx = (1.0 - alpha) * x + alpha * (x0 - dx) * icdist
        ny = (1.0 - alpha) * y + alpha * (y0 - dy) * icdist
        # how far the new estimate lands from (u, v) when distorted again
        r2 = nx * nx + ny * ny
        r4 = r2 * r2
        cdist = 1 + k1 * r2 + k2 * r4 + k3 * r4 * r2
        xd = nx * cdist + p1 * 2 * nx * ny + p2 * (r2 + 2 * nx * nx)
        yd = ny * cdist + p1 * (r2 + 2 * ny * ny) + p2 * 2 * nx * ny
        ex = xd * fx + cx - u
        ey = yd * fy + cy - v
        error = math.sqrt(ex * ex + ey * ey)
        if error > previous:
            alpha *= 0.5
        else:
            x, y = nx, ny
        previous = error
    return x, y


@njit
def plan_windows(position, velocity, age, R, t, K, dist, focal, limits, margin,
                 predicted, px, uv, radius):  # pragma: no cover - compiled
    """capture.fast_step.search_windows: writes predicted (M, 3), px, uv (C, M, 2), radius (C, M)."""
    gate_px, gate_growth, max_gate, innovation, rescue_growth, rescue_radius = (
        limits[0], limits[1], limits[2], limits[3], limits[4], limits[5])
    n_cams, n_markers = px.shape[0], px.shape[1]
    for m in range(n_markers):
        for i in range(3):
            predicted[m, i] = position[m, i] + velocity[m, i]
    for c in range(n_cams):
        k1, k2, p1, p2, k3 = dist[c, 0], dist[c, 1], dist[c, 2], dist[c, 3], dist[c, 4]
        for m in range(n_markers):
            X, Y, Z = predicted[m, 0], predicted[m, 1], predicted[m, 2]
            pc0 = R[c, 0, 0] * X + R[c, 0, 1] * Y + R[c, 0, 2] * Z + t[c, 0]
            pc1 = R[c, 1, 0] * X + R[c, 1, 1] * Y + R[c, 1, 2] * Z + t[c, 1]
            depth = R[c, 2, 0] * X + R[c, 2, 1] * Y + R[c, 2, 2] * Z + t[c, 2]
            if not depth > 0:
                px[c, m, 0] = px[c, m, 1] = uv[c, m, 0] = uv[c, m, 1] = radius[c, m] = np.nan
                continue
            x = pc0 / depth
            y = pc1 / depth
            r2 = x * x + y * y
            radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
            xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
            yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
            px[c, m, 0] = K[c, 0, 0] * xd + K[c, 0, 1] * yd + K[c, 0, 2]
            px[c, m, 1] = K[c, 1, 1] * yd + K[c, 1, 2]
            uv[c, m, 0] = K[c, 0, 0] * x + K[c, 0, 1] * y + K[c, 0, 2]
            uv[c, m, 1] = K[c, 1, 1] * y + K[c, 1, 2]
            gate = min(gate_px + gate_growth * age[m], max_gate)
            reach = 0.0
            if age[m] > 0:
                reach = min(innovation + rescue_growth * age[m], rescue_radius) * focal[c] / depth
            r = max(gate, reach) + margin
            radius[c, m] = r if math.isfinite(px[c, m, 0]) else np.nan


@njit
def step_clean(centres, K, dist, projections, basis_t, focal, predicted, projected, position, velocity,
               age, trusted, shape_distances, same_body, plan_limits, limits, labels, new_position,
               new_velocity):  # pragma: no cover - compiled
    """capture.fast_step.fast_step: True (and labels, new_position, new_velocity written)
    when the frame passes, False when the general step must take it."""
    gate_px, gate_growth, max_gate = plan_limits[0], plan_limits[1], plan_limits[2]
    factor, floor, max_reprojection, innovation = limits[0], limits[1], limits[2], limits[3]
    shape_tol, max_step2, damping = limits[4], limits[5], limits[6]
    n_cams, n_markers = centres.shape[0], centres.shape[1]
    # one blob in two markers' windows: the assignment decides
    for c in range(n_cams):
        for m in range(n_markers):
            for m2 in range(m + 1, n_markers):
                if (abs(centres[c, m, 0] - centres[c, m2, 0]) < 0.5
                        and abs(centres[c, m, 1] - centres[c, m2, 1]) < 0.5):
                    return False
    xn = np.full((n_cams, n_markers, 2), np.nan)
    gap = np.full((n_cams, n_markers), np.inf)
    chosen = np.zeros((n_cams, n_markers), np.bool_)
    for c in range(n_cams):
        for m in range(n_markers):
            if not math.isfinite(centres[c, m, 0]):
                continue
            x, y = undistort_point(centres[c, m, 0], centres[c, m, 1], K[c], dist[c])
            xn[c, m, 0] = x
            xn[c, m, 1] = y
            du = K[c, 0, 0] * x + K[c, 0, 1] * y + K[c, 0, 2] - projected[c, m, 0]
            dv = K[c, 1, 0] * x + K[c, 1, 1] * y + K[c, 1, 2] - projected[c, m, 1]
            g = math.sqrt(du * du + dv * dv)
            if g < min(gate_px + gate_growth * age[m], max_gate):
                chosen[c, m] = True
                gap[c, m] = g
    # a view much further from the prediction than the marker's others (median) is dropped
    ranked = np.empty(n_cams)
    for m in range(n_markers):
        count = 0
        for c in range(n_cams):
            ranked[c] = gap[c, m]
            count += chosen[c, m]
        if count < 2:
            return False
        ranked.sort()
        typical = 0.5 * (ranked[(count - 1) // 2] + ranked[count // 2])
        limit = max(factor * typical, floor)
        kept = 0
        for c in range(n_cams):
            if chosen[c, m] and gap[c, m] > limit:
                chosen[c, m] = False
            kept += chosen[c, m]
        if kept < 2:
            return False
    # one linear pass of capture.triangulate: normal equations of each marker, by cofactors
    points = np.empty((n_markers, 3))
    entries = np.empty(9)
    features = np.empty(4)
    for m in range(n_markers):
        for j in range(9):
            entries[j] = 0.0
        for c in range(n_cams):
            if not chosen[c, m]:
                continue
            x, y = xn[c, m, 0], xn[c, m, 1]
            w = focal[c] * focal[c]
            features[0] = w * (x * x + y * y)
            features[1] = -(w * x)
            features[2] = -(w * y)
            features[3] = w
            for j in range(9):
                for k in range(4):
                    entries[j] += basis_t[j, 4 * c + k] * features[k]
        a, b, cc, d, e, f, g, h, i = (entries[0], entries[1], entries[2], entries[3], entries[4], entries[5],
                                      entries[6], entries[7], entries[8])
        c11 = d * f - e * e
        c12 = cc * e - b * f
        c13 = b * e - cc * d
        c22 = a * f - cc * cc
        c23 = b * cc - a * e
        c33 = a * d - b * b
        inv = -1.0 / (a * c11 + b * c12 + cc * c13)
        points[m, 0] = (c11 * g + c12 * h + c13 * i) * inv
        points[m, 1] = (c12 * g + c22 * h + c23 * i) * inv
        points[m, 2] = (c13 * g + c23 * h + c33 * i) * inv
    # the checks: each view's reprojection, the innovation, the bodies' shapes
    for m in range(n_markers):
        X, Y, Z = points[m, 0], points[m, 1], points[m, 2]
        for c in range(n_cams):
            if not chosen[c, m]:
                continue
            P = projections[c]
            h0 = P[0, 0] * X + P[0, 1] * Y + P[0, 2] * Z + P[0, 3]
            h1 = P[1, 0] * X + P[1, 1] * Y + P[1, 2] * Z + P[1, 3]
            h2 = P[2, 0] * X + P[2, 1] * Y + P[2, 2] * Z + P[2, 3]
            ex = h0 / h2 - xn[c, m, 0]
            ey = h1 / h2 - xn[c, m, 1]
            if not focal[c] * math.sqrt(ex * ex + ey * ey) <= max_reprojection:
                return False
        if age[m] == 0 and trusted[m]:
            jx, jy, jz = X - predicted[m, 0], Y - predicted[m, 1], Z - predicted[m, 2]
            if not math.sqrt(jx * jx + jy * jy + jz * jz) <= innovation:
                return False
    for m in range(n_markers):
        for m2 in range(n_markers):
            if m2 == m or not same_body[m, m2]:
                continue
            dx = points[m, 0] - points[m2, 0]
            dy = points[m, 1] - points[m2, 1]
            dz = points[m, 2] - points[m2, 2]
            if abs(math.sqrt(dx * dx + dy * dy + dz * dz) - shape_distances[m, m2]) > shape_tol:
                return False
    # every marker measured: the general step's update
    for m in range(n_markers):
        s2 = 0.0
        for i in range(3):
            s = points[m, i] - position[m, i]
            s2 += s * s
        both = trusted[m] and s2 < max_step2
        for i in range(3):
            new_position[m, i] = points[m, i]
            new_velocity[m, i] = points[m, i] - position[m, i] if both else velocity[m, i] * damping
        for c in range(n_cams):
            for i in range(2):
                labels[c, m, i] = centres[c, m, i] if chosen[c, m] else np.nan
    return True
