"""Jaw kinematics: the skull frame {H} and the mandible frame {M} from their markers, and
the mandible's 6 DOF relative to the skull, from the rest pose (paper Table III).

Frames. Both {H} and {M} are jawlab's anatomical frame (x anterior, y left, z superior,
DESIGN.md) carried by their bone: at rest, with the mouth closed, they coincide, as in
the jaw model where one frame serves skull and mandible. They are tied to the anatomy
through the marker set's positions: the session's own, digitised on the subject at
set-up (SESSION/markers.toml), or else the nominal layout (data/markers.toml).

Templates (how the rest segment defines them). A real subject's markers sit off the
marker set's positions (by millimetres off a nominal layout, by the digitising error off
a digitised one), so those positions are not used as the bodies' templates directly (a
template that does not match the markers would bend every fit). Instead:
1. during the rest segment the head may move but the jaw is closed, so all markers
   form one rigid body: their mean shape over the rest frames (generalised Procrustes,
   `rigid.mean_shape`) is the subject's own marker geometry;
2. one least-squares rigid fit of the marker set's positions onto that shape (all
   markers, skull and mandible together) places the anatomical frame in it;
3. each body's template is its markers' part of the shape, expressed in that frame.
So the fits use the subject's real marker geometry, and at rest {M} = {H} exactly: the
jaw pose is zero there by construction, not by subtracting a measured rest pose. The
anatomical frame is as good as the positions it was fitted from: their mismatch
(`anatomy_rms_m`) tilts it, and a tilted frame tilts the rotation axis, so rx and rz pick
up about (frame tilt x ry). With the nominal layout and 1.5 mm placement error per axis
the tilt is about 1 deg, and at 14 deg of opening rx or rz was off by more than 0.1 deg
RMS for 6 of 30 subjects; with the markers digitised to 0.3 mm it is a fifth of that.
pipeline/anatomy.py says how large the error is expected to be, for the report.

Jaw pose. With {H} and {M} fitted in the world every frame (R_H, t_H), (R_M, t_M), the
mandible in the skull frame is R = R_H^T R_M, t = R_H^T (t_M - t_H). The pose reported
is [x, y, z, rx, ry, rz]: the displacement of the reference point p (the lower incisor)
from rest, R p + t - p, in the skull frame, and the rotation from rest as extrinsic
x-y-z Euler angles, R = Rz(rz) Ry(ry) Rx(rx) (scipy `from_euler("xyz")`), metres and
radians. The frame is right-handed, so opening the mouth (incisor down and back) is a
positive rotation about y; the paper's Table III gives opening as -14 deg: its sign
about y is the opposite (see `CONVENTION`).

A frame where either body has fewer than three markers (after gap filling), or markers
that do not fit its shape (RMS residual above a limit: a wrong label), has no pose:
NaN, reported by `missing_stretches`, never made up.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from capture.markerset import MarkerSet
from jawcore import rigid
from jawcore.errors import InputError
from jawcore.runs import runs as gap_runs

from .rest import not_seen_at_rest

#: The convention, as written into the output files' metadata.
CONVENTION = (
    "mandible pose relative to the skull, from the rest (closed-mouth) pose; skull frame {H} and "
    "mandible frame {M} are jawlab's anatomical frame (x anterior, y left, z superior, right-handed) "
    "carried by each bone, coincident at rest; x_mm, y_mm, z_mm: displacement of the reference point "
    "(REFERENCE) in {H}; rx_deg, ry_deg, rz_deg: extrinsic x-y-z Euler angles of the rotation from "
    "rest, R = Rz(rz) Ry(ry) Rx(rx) (scipy Rotation.from_euler('xyz')); opening the mouth is a positive "
    "rotation about y, the opposite sign of the paper's Table III (opening -14 deg)"
)

#: The convention for a marker set without anatomical positions.
CLUSTER_CONVENTION = (
    "mandible cluster's frame relative to the skull cluster's, from the rest pose; both frames carry the rest "
    "shape of the markers with the axes of the capture's world frame as the rest segment saw them (not "
    "anatomical: x, y, z are not anterior, left, superior); x_mm, y_mm, z_mm: displacement of the reference point "
    "(REFERENCE) in the skull cluster's frame; rx_deg, ry_deg, rz_deg: extrinsic x-y-z Euler angles of the rotation "
    "from rest, R = Rz(rz) Ry(ry) Rx(rx) (scipy Rotation.from_euler('xyz'))"
)


@dataclass(frozen=True)
class BodyTemplates:
    """Each body's markers in the anatomical frame (m), from the rest segment.

    skull / mandible: (K, 3) templates, in the order of skull_names / mandible_names;
    anatomy_rms_m: RMS distance between the marker set's positions and the subject's markers
    after the best rigid fit (how far this subject's markers sit off them);
    rest_frames: number of rest frames used; reference_point: (3,) m, the point whose
    displacement the jaw pose reports, in the templates' frame (the marker set's, or for a set
    without positions its reference marker's rest position or the mandible markers' centroid).
    Without positions the frame is the capture's axes at rest, not anatomical; anatomy_rms_m NaN.
    """

    skull_names: tuple[str, ...]
    skull: np.ndarray
    mandible_names: tuple[str, ...]
    mandible: np.ndarray
    anatomy_rms_m: float
    rest_frames: int
    reference_point: np.ndarray


@dataclass
class BodyPoses:
    """World poses of {H} and {M} per frame and their fit residuals.

    skull_R, mandible_R: (F, 3, 3); skull_t, mandible_t: (F, 3) m, such that a point q in
    the body frame sits at R q + t in the capture's world; NaN where the body could not
    be fitted. skull_rms_m, mandible_rms_m: (F,) RMS marker residual of each fit, m.
    skull_rejected, mandible_rejected: (F,) frames whose fit residual exceeded the limit
    (a marker at odds with its body's shape, e.g. a wrong label): no pose there.
    """

    skull_R: np.ndarray
    skull_t: np.ndarray
    mandible_R: np.ndarray
    mandible_t: np.ndarray
    skull_rms_m: np.ndarray
    mandible_rms_m: np.ndarray
    skull_rejected: np.ndarray | None = None
    mandible_rejected: np.ndarray | None = None


def check_markers(names: Sequence[str], marker_set: MarkerSet, source: str) -> list[int]:
    """Indices into `names` of the marker set's markers, in the marker set's order.

    Raises InputError naming `source` when a marker of the set is absent.
    """
    absent = [n for n in marker_set.names if n not in names]
    if absent:
        raise InputError(f"{source}: has no marker{'s' if len(absent) > 1 else ''} {', '.join(absent)} "
                         f"of the marker set (it has {', '.join(names) or 'none'})")
    return [list(names).index(n) for n in marker_set.names]


def rest_mask(time_s: np.ndarray, start_s: float, duration_s: float) -> np.ndarray:
    """(F,) True for the frames of the rest segment [start_s, start_s + duration_s)."""
    t = np.asarray(time_s, dtype=float) - float(np.asarray(time_s)[0])
    return (t >= start_s) & (t < start_s + duration_s)


def body_templates(positions: np.ndarray, marker_set: MarkerSet, rest: np.ndarray,
                   source: str = "recording") -> BodyTemplates:
    """The bodies' templates from the rest segment (see the module docstring).

    positions: (F, M, 3) m, markers in the marker set's order; rest: (F,) bool mask.
    Raises InputError when the rest segment lacks a marker or is too short.
    """
    x = np.asarray(positions, dtype=float)[np.asarray(rest, dtype=bool)]
    if x.shape[0] < 1:
        raise InputError(f"{source}: the rest segment has no frames")
    never = not_seen_at_rest(positions, rest, marker_set.names)
    if never:
        raise InputError(f"{source}: marker{'s' if len(never) > 1 else ''} {', '.join(never)} "
                         f"not seen in the rest segment ({x.shape[0]} frames): no template for its body")
    try:
        shape = rigid.mean_shape(x)
    except ValueError:
        raise InputError(f"{source}: the rest segment does not show every marker with enough others to place it") \
            from None
    skull, mandible = marker_set.index("skull"), marker_set.index("mandible")
    if marker_set.anatomical:
        R, t = rigid.kabsch(marker_set.positions, shape[None])
        if np.isnan(R).any():
            raise InputError(f"{source}: the rest segment's markers cannot be fitted to the marker set")
        template = (shape - t[0]) @ R[0]  # R^T (q - t): the shape in the anatomical frame
        anatomy_rms = float(np.sqrt(np.mean(np.sum((template - marker_set.positions) ** 2, axis=1))))
        reference = np.asarray(marker_set.reference_point, dtype=float)
    else:
        # No anatomical positions: the rest shape in the capture's axes (as its first rest frame
        # with every marker saw them); the reference point is a named marker or the centroid.
        template, anatomy_rms = shape, float("nan")
        named = marker_set.reference_marker
        reference = template[marker_set.names.index(named)] if named else template[mandible].mean(axis=0)
    return BodyTemplates(
        tuple(marker_set.names[i] for i in skull), template[skull],
        tuple(marker_set.names[i] for i in mandible), template[mandible],
        anatomy_rms, int(x.shape[0]), reference,
    )


def fit_weights(confidence: np.ndarray, seen: np.ndarray, filled_weight: float) -> np.ndarray:
    """Each sample's weight in the body fits, (F, M): its capture confidence (F, M) in [0, 1]
    where seen (F, M) bool, `filled_weight` where a gap was filled (NaN samples weigh nothing
    in the fit whatever their weight)."""
    return np.where(seen, np.nan_to_num(np.asarray(confidence, dtype=float)), filled_weight)


def body_poses(positions: np.ndarray, marker_set: MarkerSet, templates: BodyTemplates,
               weights: np.ndarray | None = None, max_residual_m: float = np.inf) -> BodyPoses:
    """Fit {H} and {M} to their markers in every frame (batched Kabsch).

    positions: (F, M, 3) m in the marker set's order, NaN gaps; weights: optional (F, M).
    A frame whose RMS fit residual exceeds `max_residual_m` gets no pose for that body
    (its markers do not form the body's shape: one is wrong).
    """
    x = np.asarray(positions, dtype=float)
    out = {}
    for body, template in (("skull", templates.skull), ("mandible", templates.mandible)):
        idx = marker_set.index(body)
        w = None if weights is None else np.asarray(weights)[:, idx]
        R, t = rigid.kabsch(template, x[:, idx], w)
        rms = rigid.rms_residual(template, x[:, idx], R, t)
        rejected = rms > max_residual_m
        R[rejected], t[rejected] = np.nan, np.nan
        out[body] = (R, t, rms, rejected)
    return BodyPoses(out["skull"][0], out["skull"][1], out["mandible"][0], out["mandible"][1],
                     out["skull"][2], out["mandible"][2], out["skull"][3], out["mandible"][3])


def reject_inconsistent(positions: np.ndarray, marker_set: MarkerSet, templates: BodyTemplates,
                        max_residual_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Drop the markers that do not fit their body's shape, before gaps are filled.

    In each frame where a body's markers fit its template with an RMS residual above
    `max_residual_m`, one of them is wrong (a mislabelled blob): with four or more seen,
    the one whose removal brings the fit within the limit is dropped; otherwise (three
    markers cannot say which) all of the body's markers in that frame are. Dropped
    samples become NaN, so gap filling treats them as any gap. Returns the positions and
    the (F, M) mask of what was dropped.
    """
    x = np.array(positions, dtype=float)
    dropped = np.zeros(x.shape[:2], dtype=bool)
    for body, template in (("skull", templates.skull), ("mandible", templates.mandible)):
        idx = marker_set.index(body)
        sub = x[:, idx]
        R, t = rigid.kabsch(template, sub)
        bad = np.flatnonzero(rigid.rms_residual(template, sub, R, t) > max_residual_m)
        if bad.size == 0:
            continue
        seen = np.isfinite(sub[bad]).all(axis=-1)
        best = np.full(bad.size, -1)
        if len(idx) >= 4:
            best_rms = np.full(bad.size, np.inf)
            for k in range(len(idx)):
                trial = sub[bad].copy()
                trial[:, k] = np.nan
                Rk, tk = rigid.kabsch(template, trial)
                rms = rigid.rms_residual(template, trial, Rk, tk)
                better = (rms < best_rms) & (seen.sum(axis=1) >= 4) & seen[:, k]
                best_rms[better], best[better] = rms[better], k
            best[~(best_rms <= max_residual_m)] = -1
        for row, frame in enumerate(bad):
            cols = [idx[best[row]]] if best[row] >= 0 else list(idx)
            dropped[frame, cols] |= np.isfinite(x[frame, cols]).all(axis=-1)
            x[frame, cols] = np.nan
    return x, dropped


def relative_transform(poses: BodyPoses) -> tuple[np.ndarray, np.ndarray]:
    """The mandible in the skull frame: R (F, 3, 3) = R_H^T R_M, t (F, 3) = R_H^T (t_M - t_H)."""
    RH_T = poses.skull_R.transpose(0, 2, 1)
    return RH_T @ poses.mandible_R, np.einsum("fij,fj->fi", RH_T, poses.mandible_t - poses.skull_t)


def jaw_pose(R: np.ndarray, t: np.ndarray, reference_point: np.ndarray) -> np.ndarray:
    """(F, 6) [x, y, z, rx, ry, rz] (m, rad) from the mandible's transform in the skull frame.

    Translation: the reference point's displacement R p + t - p; rotation: extrinsic x-y-z
    Euler angles of R. NaN rows where R or t is NaN.
    """
    p = np.asarray(reference_point, dtype=float)
    pose = np.full((R.shape[0], 6), np.nan)
    ok = np.isfinite(R).all(axis=(1, 2)) & np.isfinite(t).all(axis=1)
    pose[ok, :3] = np.einsum("fij,j->fi", R[ok], p) + t[ok] - p
    if ok.any():
        pose[ok, 3:] = Rotation.from_matrix(R[ok]).as_euler("xyz")
    return pose


def pose_to_transform(pose: np.ndarray, reference_point: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of `jaw_pose`: (F, 6) pose -> R (F, 3, 3), t (F, 3) of {M} in {H}; NaN rows stay NaN."""
    pose = np.atleast_2d(np.asarray(pose, dtype=float))
    p = np.asarray(reference_point, dtype=float)
    R = np.full((pose.shape[0], 3, 3), np.nan)
    ok = np.isfinite(pose).all(axis=1)
    if ok.any():
        R[ok] = Rotation.from_euler("xyz", pose[ok, 3:]).as_matrix()
    t = pose[:, :3] + p - np.einsum("fij,j->fi", R, p)
    return R, t


def missing_stretches(pose: np.ndarray, time_s: np.ndarray) -> list[tuple[float, float, int]]:
    """Stretches where the pose is NaN: (first time s, last time s, frames)."""
    bad = np.isnan(np.asarray(pose)).any(axis=1)
    return [(float(time_s[a]), float(time_s[b - 1]), b - a) for a, b in gap_runs(bad)]
