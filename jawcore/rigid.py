"""Rigid-body primitives, one home for capture, replay and pipeline: cross-product matrices,
rotation vectors to matrices (Rodrigues), weighted least-squares rigid fits (Kabsch), their
residuals, and a body's mean shape over many frames (generalised Procrustes).

One degeneracy policy for every fit: a frame whose markers cannot define a pose gets a NaN
pose, never a guess. That is a frame with fewer than `min_markers` markers of positive
weight (NaN markers weigh nothing), or whose weighted markers are collinear: the second
singular value of the weighted cross-covariance below COLLINEAR_RATIO times the first (the
rotation about their line is then undetermined; weights that leave one or two markers
dominant reach it too).

Shapes: F frames, M markers; positions in metres (any unit works; the policy is relative).
"""

from __future__ import annotations

import numpy as np

#: Smallest ratio of the second to the first singular value of the weighted cross-covariance
#: below which a frame's markers count as collinear.
COLLINEAR_RATIO = 1e-3


def skew(v: np.ndarray) -> np.ndarray:
    """(..., 3) -> (..., 3, 3) cross-product matrices: skew(a) @ b = a x b."""
    v = np.asarray(v, dtype=float)
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def rotation_exp(theta: np.ndarray) -> np.ndarray:
    """(N, 3) rotation vectors (rad) -> (N, 3, 3) rotation matrices, exp([theta]x) (Rodrigues).

    R = I + a [theta]x + b [theta]x^2 with a = sin|theta| / |theta|, b = (1 - cos|theta|) / |theta|^2
    (their series below 1e-6 rad), written with [theta]x^2 = theta theta^T - |theta|^2 I.
    """
    theta = np.asarray(theta, dtype=float)
    angle2 = np.einsum("ni,ni->n", theta, theta)[:, None, None]
    angle = np.sqrt(angle2)
    small = angle < 1e-6
    safe = np.where(small, 1.0, angle)
    a = np.where(small, 1.0 - angle2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - angle2 / 24.0, (1.0 - np.cos(safe)) / safe**2)
    return (np.eye(3) * (1.0 - b * angle2) + a * skew(theta)
            + b * theta[:, :, None] * theta[:, None, :])


def _weights(reference: np.ndarray, measured: np.ndarray, weights: np.ndarray | None) -> np.ndarray:
    """(F, M) weights, zero where a marker is NaN in either set."""
    n_frames, n_markers = measured.shape[:2]
    w = np.ones((n_frames, n_markers)) if weights is None else np.broadcast_to(
        np.asarray(weights, dtype=float), (n_frames, n_markers)).copy()
    seen = ~(np.isnan(measured).any(axis=-1) | np.isnan(reference).any(axis=-1))
    w[~seen] = 0.0
    if (w < 0).any():
        raise ValueError("weights must be non-negative")
    return w


def kabsch(reference: np.ndarray, measured: np.ndarray, weights: np.ndarray | None = None,
           min_markers: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Rotation and translation that best map `reference` onto `measured`, every frame.

    reference: (M, 3) a body's marker template in its own frame, or (F, M, 3) per frame;
    measured: (F, M, 3) the markers seen, NaN where not seen; weights: (M,) or (F, M),
    non-negative (default 1; e.g. a per-marker confidence). Minimises
    sum_m w_m |R a_m + t - b_m|^2 (Kabsch / Horn), with det R = +1. Returns R (F, 3, 3) and
    t (F, 3) (so b ~ R a + t); NaN for degenerate frames (module docstring).
    """
    measured = np.asarray(measured, dtype=float)
    reference = np.broadcast_to(np.asarray(reference, dtype=float), measured.shape)
    w = _weights(reference, measured, weights)
    a = np.where(w[..., None] > 0, reference, 0.0)
    b = np.where(w[..., None] > 0, measured, 0.0)
    total = w.sum(axis=1)
    ok = ((w > 0).sum(axis=1) >= min_markers) & (total > 0)
    safe_total = np.where(ok, total, 1.0)[:, None]
    ca = np.einsum("fm,fmi->fi", w, a) / safe_total
    cb = np.einsum("fm,fmi->fi", w, b) / safe_total
    a0 = (a - ca[:, None]) * w[..., None]
    b0 = b - cb[:, None]
    cov = np.einsum("fmi,fmj->fij", a0, b0)  # sum_m w a0 b0^T
    u, s, vt = np.linalg.svd(cov)
    ok &= s[:, 1] > COLLINEAR_RATIO * np.maximum(s[:, 0], 1e-300)
    d = np.sign(np.linalg.det(vt.transpose(0, 2, 1) @ u.transpose(0, 2, 1)))
    d[d == 0] = 1.0
    vt[:, 2, :] *= d[:, None]  # reflection guard: R = V diag(1, 1, d) U^T
    rotation = vt.transpose(0, 2, 1) @ u.transpose(0, 2, 1)
    translation = cb - np.einsum("fij,fj->fi", rotation, ca)
    rotation[~ok] = np.nan
    translation[~ok] = np.nan
    return rotation, translation


def kabsch_one(reference: np.ndarray, measured: np.ndarray, weights: np.ndarray,
               min_markers: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """`kabsch` of one frame without the batch's overhead (a tracker's per-frame fit): reference,
    measured (M, 3), weights (M,) >= 0; R (3, 3), t (3,), NaN when degenerate (the same policy)."""
    w = np.asarray(weights, dtype=float)
    a, b = reference, measured
    # A NaN or inf coordinate of either set makes the row's sum non-finite: one test for both.
    finite = np.isfinite(a.sum(axis=1) + b.sum(axis=1))
    if not finite.all():
        w = np.where(finite, w, 0.0)
        a, b = np.where(finite[:, None], a, 0.0), np.where(finite[:, None], b, 0.0)
    if w.size and w.min() < 0:
        raise ValueError("weights must be non-negative")
    if np.count_nonzero(w) < min_markers:
        return _no_pose()
    wn = w / w.sum()
    ca, cb = wn @ a, wn @ b
    cov = ((a - ca) * w[:, None]).T @ (b - cb)  # sum_m w a0 b0^T, as in `kabsch`
    u, s, vt = np.linalg.svd(cov)
    if not s[1] > COLLINEAR_RATIO * max(s[0], 1e-300):
        return _no_pose()
    R = vt.T @ u.T
    if _det3(R) < 0:  # a mirror: R = V diag(1, 1, -1) U^T
        vt[2] *= -1.0
        R = vt.T @ u.T
    return R, cb - R @ ca


def _no_pose() -> tuple[np.ndarray, np.ndarray]:
    return np.full((3, 3), np.nan), np.full(3, np.nan)


def _det3(m: np.ndarray) -> float:
    """Determinant of one 3 x 3 matrix in plain floats (np.linalg.det's call costs more than the sum)."""
    (a, b, c), (d, e, f), (g, h, i) = m.tolist()
    return a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)


def apply(rotation: np.ndarray, translation: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Points (M, 3), or (F, M, 3) per frame, carried by the poses R (F, 3, 3), t (F, 3): (F, M, 3)."""
    points = np.asarray(points, dtype=float)
    spec = "fij,mj->fmi" if points.ndim == 2 else "fij,fmj->fmi"
    return np.einsum(spec, rotation, points) + translation[:, None, :]


def residuals(reference: np.ndarray, measured: np.ndarray, rotation: np.ndarray,
              translation: np.ndarray) -> np.ndarray:
    """Distance (F, M) between each seen marker and the fitted template's; NaN where not seen."""
    fitted = apply(rotation, translation, np.asarray(reference, dtype=float))
    return np.linalg.norm(np.asarray(measured, dtype=float) - fitted, axis=-1)


def rms_residual(reference: np.ndarray, measured: np.ndarray, rotation: np.ndarray,
                 translation: np.ndarray) -> np.ndarray:
    """RMS over the seen markers of each frame's fit residual (F,); NaN where no pose."""
    r = residuals(reference, measured, rotation, translation)
    seen = ~np.isnan(r)
    count = seen.sum(axis=1)
    sq = np.where(seen, r, 0.0) ** 2
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, np.sqrt(sq.sum(axis=1) / np.maximum(count, 1)), np.nan)


def mean_shape(measured: np.ndarray, frames: np.ndarray | None = None, iterations: int = 5,
               min_markers: int = 3, outlier_factor: float | None = None) -> np.ndarray:
    """A rigid body's marker template (M, 3) from many frames (generalised Procrustes).

    measured: (F, M, 3) with NaN gaps; frames: optional boolean mask or indices of the frames
    to use. Each frame is fitted onto the current template and carried back into its frame;
    the template is the per-marker mean of those. The template's frame is that of the first
    frame with the most markers seen. With `outlier_factor`, frames whose RMS residual exceeds
    that many times the median (a wrong label) are left out of the next pass. Needs each
    marker seen with enough others to place it (ValueError otherwise).
    """
    x = np.asarray(measured, dtype=float)
    if frames is not None:
        x = x[frames]
    seen = ~np.isnan(x).any(axis=-1)
    if x.shape[0] == 0 or not seen.any(axis=0).all():
        raise ValueError("every marker must be seen in at least one frame to build its template")
    template = x[int(np.argmax(seen.sum(axis=1)))].copy()
    keep = np.ones(x.shape[0], dtype=bool)
    for _ in range(iterations):
        # Markers not yet in the template (absent in the first frame) are filled by the fit.
        kept = np.flatnonzero(keep)
        xk = x if kept.size == len(x) else x[kept]  # (no copy while every frame is kept)
        rotation, translation = kabsch(template, xk, min_markers=min_markers)
        good = ~np.isnan(rotation[:, 0, 0])
        if good.all():
            back = np.einsum("fji,fmj->fmi", rotation, xk - translation[:, None, :])
        else:
            back = np.einsum("fji,fmj->fmi", rotation[good], xk[good] - translation[good, None, :])
        if outlier_factor is not None:
            residual = np.sqrt(np.nanmean(((back - template) ** 2).sum(axis=-1), axis=-1))
            limit = outlier_factor * max(float(np.median(residual)), 1e-9)
            keep[kept[good][residual > limit]] = False
        template = np.nanmean(back, axis=0)
        if np.isnan(template).any():
            raise ValueError("a marker is never seen together with enough others to place it")
    return template
