"""How well the anatomical frame is known, and what its error does to the jaw pose.

The anatomical frame is placed in the subject's marker geometry by one rigid fit of the
marker set's positions (pipeline/jaw.py, `body_templates`). Those positions are off where
the markers really sit: by the placement error for the nominal layout (data/markers.toml;
a millimetre or two per axis on a real face), by the digitising error for a marker set
measured on the subject at set-up (SESSION/markers.toml; a few tenths of a millimetre).

Model: the M position errors are independent and isotropic, N(0, s^2) per axis. Then, as
for any linear least-squares fit:
- residual: E[sum_i |r_i|^2] = s^2 (3M - 6), so the fit's RMS residual per marker
  (BodyTemplates.anatomy_rms_m) estimates s = rms * sqrt(M / (3M - 6))  (`position_sigma`);
- frame error: the part of the errors the fit absorbs, a small rotation d about the
  markers' centroid c and a shift e of c: d ~ N(0, s^2 A^-1), A = sum_i (|q_i|^2 I - q_i q_i^T)
  with q_i = p_i - c, and e ~ N(0, s^2 / M), independent (`frame_covariance`). The fit
  cannot see it; only its size is known;
- jaw pose error: with the estimated frame F (its coordinates to the true frame's,
  x = D x' + u) the mandible's transform (R, t) in the skull is seen conjugated,
  R' = D^T R D, t' = D^T (R u + t - u) (`conjugate`): the rotation angle is unchanged but
  its axis tilts by d, so an opening of angle a about y puts about a d_z into rx and
  a d_x into rz, and the reference point's displacement turns and shifts with the frame.
  Linearised in the six frame parameters about the measured motion, the expected mean
  square error of each DOF over the recording is mean_f sum_k (dpose_f / dz_k)^2, z the
  frame error in units of its standard deviations (`expected_pose_error`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from capture.markerset import MarkerSet

from .jaw import jaw_pose


def position_sigma(rms_m: float, n_markers: int) -> float:
    """Per-axis standard deviation (m) of the position errors from the fit's RMS residual per marker."""
    return float(rms_m) * np.sqrt(n_markers / (3.0 * n_markers - 6.0))


def frame_covariance(positions: np.ndarray, sigma_m: float) -> np.ndarray:
    """(6, 6) covariance of the frame error [d (rad, about the centroid), e (m, shift of the centroid)]
    of a rigid fit to `positions` (M, 3) m whose errors are N(0, sigma^2) per axis."""
    p = np.asarray(positions, dtype=float)
    q = p - p.mean(axis=0)
    inertia = np.sum(q * q) * np.eye(3) - q.T @ q
    cov = np.zeros((6, 6))
    cov[:3, :3] = sigma_m ** 2 * np.linalg.inv(inertia)
    cov[3:, 3:] = sigma_m ** 2 / len(p) * np.eye(3)
    return cov


def conjugate(R: np.ndarray, t: np.ndarray, D: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The transform (R (F, 3, 3), t (F, 3)) seen from a frame whose coordinates map to the
    original's by x = D x' + u (D (3, 3), u (3,)): R' = D^T R D, t' = D^T (R u + t - u)."""
    Rp = D.T @ R @ D
    tp = (np.einsum("fij,j->fi", R, u) + t - u) @ D
    return Rp, tp


def expected_pose_error(R: np.ndarray, t: np.ndarray, reference_point: np.ndarray, centroid: np.ndarray,
                        covariance: np.ndarray, step: float = 1e-3) -> np.ndarray:
    """(6,) expected RMS error over the frames of the jaw pose [x, y, z, rx, ry, rz] (m, rad)
    from a frame error of `covariance` (`frame_covariance`, about `centroid` (3,) m).

    R (F, 3, 3), t (F, 3): the mandible in the skull frame (jaw.relative_transform), NaN
    frames ignored. Central differences along each factor of the covariance, `step` of
    its standard deviation (the pose is smooth in the frame: linear to well below 1e-6).
    """
    ok = np.isfinite(R).all(axis=(1, 2)) & np.isfinite(t).all(axis=1)
    R, t = R[ok], t[ok]
    if not len(R):
        return np.full(6, np.nan)
    c = np.asarray(centroid, dtype=float)
    factors = np.linalg.cholesky(covariance + 1e-30 * np.eye(6))
    square = np.zeros((len(R), 6))
    for g in factors.T:
        poses = []
        for sign in (1.0, -1.0):
            D = Rotation.from_rotvec(sign * step * g[:3]).as_matrix()
            u = c + sign * step * g[3:] - D @ c  # turn about the centroid, then shift it
            poses.append(jaw_pose(*conjugate(R, t, D, u), reference_point))
        square += ((poses[0] - poses[1]) / (2 * step)) ** 2
    return np.sqrt(square.mean(axis=0))


@dataclass(frozen=True)
class FrameAccuracy:
    """How well the anatomical frame is known and what that costs the jaw pose.

    layout: the marker set's ("nominal" or "digitised"); marker_rms_m: RMS residual of the
    marker set's positions fitted to the subject's markers; sigma_m: per-axis position error
    it implies; tilt_rad: the frame's rotation error, 1 sigma about its worst axis;
    shift_m: its translation error at the markers' centroid, 1 sigma per axis;
    expected_rms: (6,) expected RMS error of [x, y, z, rx, ry, rz] (m, rad) on this recording.
    """

    layout: str
    marker_rms_m: float
    sigma_m: float
    tilt_rad: float
    shift_m: float
    expected_rms: np.ndarray


def frame_accuracy(marker_set: MarkerSet, marker_rms_m: float, R: np.ndarray, t: np.ndarray) -> FrameAccuracy:
    """The anatomical frame's accuracy (see the module docstring) for a recording whose mandible
    moved by R (F, 3, 3), t (F, 3) in the skull frame."""
    p = np.asarray(marker_set.positions, dtype=float)
    sigma = position_sigma(marker_rms_m, len(p))
    cov = frame_covariance(p, sigma)
    expected = expected_pose_error(R, t, marker_set.reference_point, p.mean(axis=0), cov)
    return FrameAccuracy(marker_set.layout, float(marker_rms_m), sigma,
                         float(np.sqrt(np.linalg.eigvalsh(cov[:3, :3]).max())), float(np.sqrt(cov[3, 3])), expected)


def statement(acc: FrameAccuracy, source: str) -> str:
    """One line for the report: where the anatomical frame comes from and its expected cost."""
    e = acc.expected_rms
    cost = (f"the markers sit {acc.marker_rms_m * 1e3:.2f} mm RMS off those positions, so the frame is uncertain "
            f"by about {np.degrees(acc.tilt_rad):.2f} deg and {acc.shift_m * 1e3:.2f} mm (1 sigma), which alone puts the "
            f"jaw pose off by RMS x y z {e[0] * 1e3:.3f} {e[1] * 1e3:.3f} {e[2] * 1e3:.3f} mm, "
            f"rx ry rz {np.degrees(e[3]):.3f} {np.degrees(e[4]):.3f} {np.degrees(e[5]):.3f} deg on this recording "
            "(RMS over such placements; one subject's can be 2-3 times it)")
    if acc.layout == "digitised":
        return f"anatomical frame from the marker positions digitised on this subject ({source}): {cost}"
    return (f"anatomical frame from the nominal marker layout ({source}), not from positions digitised on this "
            f"subject: {cost}; digitise where the markers sit into the session's markers.toml "
            f"(layout = \"digitised\") to remove most of it")
