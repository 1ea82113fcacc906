"""Rigid-body poses from markers: batched weighted least-squares fit (Kabsch), residuals.

Every function works on all frames at once. A frame whose markers cannot define a
pose (fewer than three seen, or the seen ones on a line) gets a NaN pose: a pose
is never made up from too little.

Shapes: F frames, M markers. Positions in metres.
"""

from __future__ import annotations

import numpy as np

#: Smallest ratio of the second to the first singular value of the centred marker
#: cloud below which the seen markers count as collinear (rotation about their line
#: is then undetermined).
COLLINEAR_RATIO = 1e-3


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
    non-negative (default 1). Minimises sum_m w_m |R a_m + t - b_m|^2 (Kabsch / Horn),
    with det R = +1. Returns R (F, 3, 3) and t (F, 3) (so b ~ R a + t); NaN for frames
    with fewer than `min_markers` markers of positive weight, or collinear ones.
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
    # Collinear (or coincident) markers leave one rotation free: no pose.
    ok &= s[:, 1] > COLLINEAR_RATIO * np.maximum(s[:, 0], 1e-300)
    d = np.sign(np.linalg.det(vt.transpose(0, 2, 1) @ u.transpose(0, 2, 1)))
    d[d == 0] = 1.0
    vt[:, 2, :] *= d[:, None]  # reflection guard: R = V diag(1, 1, d) U^T
    rotation = vt.transpose(0, 2, 1) @ u.transpose(0, 2, 1)
    translation = cb - np.einsum("fij,fj->fi", rotation, ca)
    rotation[~ok] = np.nan
    translation[~ok] = np.nan
    return rotation, translation


def apply(rotation: np.ndarray, translation: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Points (M, 3), or (F, M, 3) per frame, carried by the poses R (F, 3, 3), t (F, 3): (F, M, 3)."""
    points = np.asarray(points, dtype=float)
    spec = "fij,mj->fmi" if points.ndim == 2 else "fij,fmj->fmi"
    return np.einsum(spec, rotation, points) + translation[:, None, :]


def residuals(reference: np.ndarray, measured: np.ndarray, rotation: np.ndarray,
              translation: np.ndarray) -> np.ndarray:
    """Distance (F, M), metres, between each seen marker and the fitted template's; NaN where not seen."""
    fitted = apply(rotation, translation, np.asarray(reference, dtype=float))
    return np.linalg.norm(np.asarray(measured, dtype=float) - fitted, axis=-1)


def rms_residual(reference: np.ndarray, measured: np.ndarray, rotation: np.ndarray,
                 translation: np.ndarray) -> np.ndarray:
    """RMS over the seen markers of each frame's fit residual (F,), metres; NaN where no pose."""
    r = residuals(reference, measured, rotation, translation)
    seen = ~np.isnan(r)
    count = seen.sum(axis=1)
    sq = np.where(seen, r, 0.0) ** 2
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, np.sqrt(sq.sum(axis=1) / np.maximum(count, 1)), np.nan)


def mean_shape(measured: np.ndarray, frames: np.ndarray | None = None, iterations: int = 5,
               min_markers: int = 3) -> np.ndarray:
    """A rigid body's marker template (M, 3) from many frames (generalised Procrustes).

    measured: (F, M, 3) with NaN gaps; frames: optional boolean mask or indices of the
    frames to use. Each frame is fitted onto the current template and carried back into
    its frame; the template is the per-marker mean of those. The template's frame is
    that of the first frame where every marker is seen (or the one with most markers);
    its markers are in the measured units. Needs each marker seen in at least one frame.
    """
    x = np.asarray(measured, dtype=float)
    if frames is not None:
        x = x[frames]
    seen = ~np.isnan(x).any(axis=-1)
    if x.shape[0] == 0 or not seen.any(axis=0).all():
        raise ValueError("every marker must be seen in at least one frame to build its template")
    first = int(np.argmax(seen.sum(axis=1)))
    template = x[first].copy()
    for _ in range(iterations):
        # Markers not yet in the template (absent in `first`) are filled by the fit.
        rotation, translation = kabsch(template, x, min_markers=min_markers)
        good = ~np.isnan(rotation[:, 0, 0])
        back = np.einsum("fji,fmj->fmi", rotation[good], x[good] - translation[good, None, :])
        template = np.nanmean(back, axis=0)
        if np.isnan(template).any():
            raise ValueError("a marker is never seen together with enough others to place it")
    return template
