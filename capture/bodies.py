"""A rigid body's pose from what the cameras give of its markers: 3D points and single rays.

Tracking uses it when some markers of a body are reconstructed (two or more views)
and others are seen by one camera only: each single view constrains its marker to a
ray (two equations), each reconstructed marker to a point (three). A body with
three markers is fixed by, e.g., one point and two rays, or two points and one ray.

Shapes: n markers; shape (n, 3) the body's markers in its own frame (or any fixed
frame), m; poses R (3, 3), t (3,) with position = R shape + t.
"""

from __future__ import annotations

import numpy as np


def rigid_fit(reference: np.ndarray, measured: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Weighted rigid fit R, t with measured ~ R reference + t; reference, measured (n, 3), weights (n,) > 0."""
    w = weights / weights.sum()
    ca, cb = w @ reference, w @ measured
    cov = ((measured - cb) * w[:, None]).T @ (reference - ca)
    u, _, vt = np.linalg.svd(cov)
    d = np.sign(np.linalg.det(u @ vt)) or 1.0
    R = u @ np.diag([1.0, 1.0, d]) @ vt
    return R, cb - R @ ca


def closest_on_ray(centre: np.ndarray, direction: np.ndarray, point: np.ndarray) -> np.ndarray:
    """The point of the ray centre + s direction (s >= 0) closest to `point`, (3,)."""
    d = direction / np.linalg.norm(direction)
    return centre + max(float((point - centre) @ d), 0.0) * d


def skew(v: np.ndarray) -> np.ndarray:
    """(n, 3) -> (n, 3, 3) cross-product matrices."""
    z = np.zeros(len(v))
    return np.stack([np.stack([z, -v[:, 2], v[:, 1]], -1), np.stack([v[:, 2], z, -v[:, 0]], -1),
                     np.stack([-v[:, 1], v[:, 0], z], -1)], axis=1)


def rotation_from_vector(w: np.ndarray) -> np.ndarray:
    """exp([w]x), (3,) -> (3, 3) (Rodrigues)."""
    angle = float(np.linalg.norm(w))
    if angle < 1e-12:
        return np.eye(3) + skew(w[None])[0]
    k = skew((w / angle)[None])[0]
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def constraint_count(n_points: int, n_rays: int) -> int:
    """Equations that points and rays put on a pose (6 unknowns)."""
    return 3 * n_points + 2 * n_rays


def fit_points_and_rays(shape: np.ndarray, R: np.ndarray, t: np.ndarray, points: np.ndarray,
                        point_weight: np.ndarray, ray_centres: np.ndarray, ray_directions: np.ndarray,
                        ray_weight: np.ndarray, iterations: int = 5) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pose of a body whose markers are observed as points and/or rays (Gauss-Newton from R, t).

    shape (n, 3); points (n, 3) where point_weight > 0 (a reconstructed marker, or a weak
    prior); ray_centres, ray_directions (n, 3) where ray_weight > 0 (a single view).
    Minimises sum_w |p_k - X_k|^2 + sum_w |(I - d d^T)(p_k - c_k)|^2 over the pose,
    p = R shape + t. Returns R, t and the rays' misses (n,) (distance of each marker
    from its ray, m; 0 where no ray).
    """
    pw = np.asarray(point_weight, dtype=float)
    rw = np.asarray(ray_weight, dtype=float)
    n = len(shape)
    d = np.where(rw[:, None] > 0, ray_directions, 0.0)
    d = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-300)
    # per marker, the weighted metric of its residual: w_p I (point) + w_r (I - d d^T) (ray)
    metric = pw[:, None, None] * np.eye(3) + rw[:, None, None] * (np.eye(3) - d[:, :, None] * d[:, None, :])
    X = np.where(pw[:, None] > 0, points, 0.0)
    C = np.where(rw[:, None] > 0, ray_centres, 0.0)
    # the metric's target: sum_w (I) X + sum_w (I - dd^T) C, so r_k = metric_k p_k - target_k
    target = pw[:, None] * X + np.einsum("nij,nj->ni", metric - pw[:, None, None] * np.eye(3), C)
    for _ in range(iterations):
        p = shape @ R.T + t
        centre = p.mean(axis=0)
        q = p - centre
        # d p / d (w, v) = [-[q]x, I]; normal equations of sum r^T M r with r = p - target point
        J = np.zeros((n, 3, 6))
        J[:, 0, 1], J[:, 0, 2] = q[:, 2], -q[:, 1]
        J[:, 1, 0], J[:, 1, 2] = -q[:, 2], q[:, 0]
        J[:, 2, 0], J[:, 2, 1] = q[:, 1], -q[:, 0]
        J[:, 0, 3] = J[:, 1, 4] = J[:, 2, 5] = 1.0
        MJ = metric @ J                                   # (n, 3, 6)
        g = np.einsum("nij,ni->j", MJ, p) - np.einsum("nij,ni->j", J, target)
        H = np.einsum("nki,nkj->ij", J, MJ) + 1e-12 * np.eye(6)
        step = -np.linalg.solve(H, g)
        dR = rotation_from_vector(step[:3])
        R = dR @ R
        t = dR @ (t - centre) + centre + step[3:]
        if abs(step).max() < 1e-9:
            break
    p = shape @ R.T + t
    rel = p - C
    miss = np.where(rw > 0, np.linalg.norm(rel - (rel * d).sum(axis=1, keepdims=True) * d, axis=1), 0.0)
    return R, t, miss
