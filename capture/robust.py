"""Robust multi-view estimates: each view weighed by its quality and its consistency with the others.

A marker partly hidden in one view (an eyebrow, a face edge, a glasses rim) or a fragment
of a marker on bright skin gives a detection whose centre is off by a pixel or more,
though it passes every fixed gate. Such a view must not pull the point:

1. quality (`detection_quality`): how far each detection departs from the disc the marker
   makes there, as robust z-scores against what the camera's other detections show: its
   size against the size expected at its distance (focal length x marker radius / range)
   and its elongation (a disc cut by an edge is shorter across the cut). Within
   `shape_sigmas_ok` the view keeps its full weight; beyond, its weight falls as
   (shape_sigmas_ok / z)^2; beyond `shape_sigmas_biased` it counts as biased.
2. consistency (`robust_points`): where three or more views see the marker, each view's
   residual against the point triangulated from the others (leave-one-out), over the
   noise level the data shows (per camera: the median of those residuals over the points
   whose views are all of full quality, as a Rayleigh scale). The view whose leaving out
   leaves the others most consistent is dropped if it lies beyond
   `consistency_sigmas_drop` from their point (and again, as long as two others remain;
   the view that lies furthest is not always the biased one: a biased view pulls the
   others' points too); beyond `consistency_sigmas_down` a view's weight falls as
   (sigmas_down / z)^2.
3. a marker seen by three or more views and left with fewer than two unbiased ones is
   not triangulated from biased ones: with one unbiased view it falls back to its rigid
   body along that view's ray (capture.single_view); with none it is a gap, which the
   body's other markers fill (pipeline.gaps). A marker seen by two views, one biased beyond
   `shape_sigmas_two_view` (with no third view to confirm it, only a shape far off counts), falls
   back to its body along the other; where the body cannot place it (capture.single_view
   refuses), the two views' point is restored, down-weighted and counted as such (nothing
   else is left to measure it). Seen by two views, both biased, it keeps both; seen by one, it
   keeps it.

Every view of every marker gets a status (`STATUS`) and a weight; `view_counts` sums the
statuses per marker and camera. No threshold is a pixel count: each is a number of the
data's own standard deviations.

Shapes: F frames, C cameras, M markers; N = F M points; pixels (C, N, 2).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .camera import Rig
from .detect import FIELDS
from .triangulate import RigGeometry, triangulate_normalized

#: Status of each view of each point, in this order.
STATUS = ("unseen", "used", "down-weighted: shape", "down-weighted: residual", "dropped: inconsistent",
          "dropped: biased shape", "dropped: marker fell back to its body")
UNSEEN, USED, DOWN_SHAPE, DOWN_RESIDUAL, DROP_INCONSISTENT, DROP_SHAPE, DROP_FALLBACK = range(len(STATUS))
#: Median of a Rayleigh distribution over its scale: a 2D residual's median length / sigma.
RAYLEIGH_MEDIAN = float(np.sqrt(2 * np.log(2)))
#: MAD of a normal distribution over its sigma.
MAD_SIGMA = 1.4826

_AREA, _ELONGATION = FIELDS.index("area"), FIELDS.index("elongation")


@dataclass(frozen=True)
class RobustConfig:
    """Settings (data/reconstruct.toml, [robust]); see that file for their meaning."""

    shape_sigmas_ok: float
    shape_sigmas_biased: float
    shape_sigmas_two_view: float
    consistency_sigmas_down: float
    consistency_sigmas_drop: float
    min_noise_samples: int


def robust_z(values: np.ndarray, groups: np.ndarray, n_groups: int) -> np.ndarray:
    """(values - median) / (1.4826 MAD) within each group; values (K,), groups (K,) ints.
    NaN for a group whose MAD is 0 or that has fewer than 3 values."""
    z = np.full(values.shape, np.nan)
    for g in range(n_groups):
        sel = (groups == g) & np.isfinite(values)
        if sel.sum() < 3:
            continue
        med = np.median(values[sel])
        mad = MAD_SIGMA * np.median(np.abs(values[sel] - med))
        if mad > 0:
            z[sel] = (values[sel] - med) / mad
    return z


def expected_radius_px(rig: Rig, points: np.ndarray, radius_m: np.ndarray) -> np.ndarray:
    """(C, N) px: the image radius of a marker of radius `radius_m` (N,) m at each of `points`
    (N, 3) m in each camera (focal length x radius / range)."""
    centres = np.stack([cam.center for cam in rig])
    focal = np.array([0.5 * (cam.K[0, 0] + cam.K[1, 1]) for cam in rig])
    with np.errstate(invalid="ignore"):
        distance = np.linalg.norm(points[None] - centres[:, None], axis=-1)
    return focal[:, None] * radius_m[None] / distance


def shape_scores(detections: np.ndarray, expected_px: np.ndarray) -> np.ndarray:
    """(C, N) robust z of each detection's departure from a disc: the larger of |z| of its
    size against the size expected (log of the equivalent radius over `expected_px`) and
    z of its elongation (log), each against its camera's detections. detections (C, N, R)
    rows of capture.detect.FIELDS, NaN where none."""
    n_cams = detections.shape[0]
    cams = np.broadcast_to(np.arange(n_cams)[:, None], detections.shape[:2])
    with np.errstate(invalid="ignore", divide="ignore"):
        size = np.log(np.sqrt(detections[..., _AREA] / np.pi) / expected_px)
        elongation = np.log(detections[..., _ELONGATION])
    z_size = robust_z(size.ravel(), cams.ravel(), n_cams).reshape(size.shape)
    z_elong = robust_z(elongation.ravel(), cams.ravel(), n_cams).reshape(size.shape)
    return np.fmax(np.abs(z_size), np.fmax(z_elong, 0.0))


def falloff(z: np.ndarray, sigmas: float) -> np.ndarray:
    """Weight 1 within `sigmas`, (sigmas / z)^2 beyond (NaN z: 1)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(np.isfinite(z) & (z > sigmas), (sigmas / z) ** 2, 1.0)


@dataclass
class RobustPoints:
    """What `robust_points` found for N points: points (N, 3) m (NaN: fewer than two unbiased
    views); reprojection_error (N,) weighted RMS px over the views used; n_views (N,);
    used (C, N); weight (C, N) each view's final weight (0 where not used); status (C, N)
    int8 of STATUS; shape_z, consistency_z (C, N) the scores behind them; noise_px (C,) each
    camera's leave-one-out noise level (NaN where too few points showed it); aside_points (N, 3),
    aside_weight (C, N), aside_rms (N,): for a marker seen by two views, one biased (sent to its
    body along the other), the point of both views, their weights and its RMS (NaN, 0 elsewhere)."""

    points: np.ndarray
    reprojection_error: np.ndarray
    n_views: np.ndarray
    used: np.ndarray
    weight: np.ndarray
    status: np.ndarray
    shape_z: np.ndarray
    consistency_z: np.ndarray
    noise_px: np.ndarray
    aside_points: np.ndarray
    aside_weight: np.ndarray
    aside_rms: np.ndarray


def _solve(geo: RigGeometry, xn: np.ndarray, weights: np.ndarray, iterations: int) -> np.ndarray:
    return triangulate_normalized(geo.projections, xn, weights, geo.focal, iterations, geo.basis_t)


def leave_one_out(geo: RigGeometry, xn: np.ndarray, weights: np.ndarray, iterations: int,
                  noise: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """For each view with two or more other views: its distance (undistorted px) from the
    point triangulated from the marker's other views, and the RMS of those other views'
    own residuals there (over `noise` (C,) px per camera, if given, else in px); (C, N)
    each, NaN where fewer than two others."""
    n_cams = xn.shape[0]
    out = np.full(weights.shape, np.nan)
    rest = np.full(weights.shape, np.nan)
    scale = np.ones(n_cams) if noise is None else noise
    seen = weights > 0
    for c in range(n_cams):
        sel = np.flatnonzero(seen[c] & ((seen.sum(axis=0) - 1) >= 2))
        if sel.size == 0:
            continue
        w = weights[:, sel].copy()
        w[c] = 0.0
        X = _solve(geo, xn[:, sel], w, iterations)
        errors = geo.pinhole_errors(X, xn[:, sel])
        out[c, sel] = errors[c]
        others = w > 0
        with np.errstate(invalid="ignore"):
            rest[c, sel] = np.sqrt(np.where(others, (errors / scale[:, None]) ** 2, 0.0).sum(axis=0) / others.sum(axis=0))
    return out, rest


def weighted_rms(geo: RigGeometry, points: np.ndarray, xn: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """(N,) px: the weighted RMS reprojection error of points (N, 3) over the views of weight > 0."""
    errors = geo.pinhole_errors(points, xn)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.sqrt(np.where(weight > 0, weight * errors ** 2, 0.0).sum(axis=0) / weight.sum(axis=0))


def robust_points(rig: Rig, xn: np.ndarray, detections: np.ndarray, radius_m: np.ndarray,
                  config: RobustConfig, iterations: int = 2, geometry: RigGeometry | None = None) -> RobustPoints:
    """Triangulate N points from views xn (C, N, 2) (undistorted normalised, NaN: not seen)
    whose detections' rows are `detections` (C, N, R), markers of radius `radius_m` (N,) m;
    see the module docstring."""
    geo = geometry if geometry is not None else RigGeometry.of(rig)
    n_cams, n_points = xn.shape[:2]
    seen = np.isfinite(xn).all(axis=-1)
    status = np.where(seen, USED, UNSEEN).astype(np.int8)
    first = _solve(geo, xn, seen.astype(float), iterations)
    shape_z = shape_scores(detections, expected_radius_px(rig, first, radius_m))
    shape_z = np.where(seen, shape_z, np.nan)
    quality = np.where(seen, falloff(shape_z, config.shape_sigmas_ok), 0.0)
    biased = seen & (shape_z > config.shape_sigmas_biased)
    status[seen & (quality < 1)] = DOWN_SHAPE

    # the data's noise: leave-one-out residuals of points whose views are all of full quality
    loo, _ = leave_one_out(geo, xn, quality, iterations)
    clean = (seen.sum(axis=0) >= 3) & ((quality == 1) | ~seen).all(axis=0)
    noise = np.full(n_cams, np.nan)
    for c in range(n_cams):
        sample = loo[c, clean & seen[c]]
        sample = sample[np.isfinite(sample)]
        if sample.size >= config.min_noise_samples:
            noise[c] = np.median(sample) / RAYLEIGH_MEDIAN
    consistency = loo / noise[:, None]

    # drop a view whose point from the others leaves those others consistent (the subset with
    # the smallest residual, as capture.triangulate) and that lies beyond the limit from it;
    # again while two others remain
    weight = quality.copy()
    dropped = np.zeros_like(seen)
    _, rest = leave_one_out(geo, xn, quality, iterations, noise)
    for _ in range(max(n_cams - 2, 0)):
        live = seen & ~dropped & np.isfinite(consistency) & np.isfinite(rest)
        score = np.where(live, rest, np.inf)
        best = np.argmin(score, axis=0)
        cols = np.arange(n_points)
        over = (live[best, cols] & (consistency[best, cols] > config.consistency_sigmas_drop)
                & ((seen & ~dropped).sum(axis=0) >= 3))
        if not over.any():
            break
        dropped[best[over], cols[over]] = True
        # the others' consistency again, without the dropped view
        idx = np.flatnonzero(over)
        w = np.where(dropped[:, idx], 0.0, weight[:, idx])
        loo_idx, rest_idx = leave_one_out(geo, xn[:, idx], w, iterations, noise)
        consistency[:, idx] = loo_idx / noise[:, None]
        rest[:, idx] = rest_idx
    status[dropped] = DROP_INCONSISTENT
    weight[dropped] = 0.0
    down = seen & ~dropped & (consistency > config.consistency_sigmas_down)
    weight = np.where(down, weight * falloff(consistency, config.consistency_sigmas_down), weight)
    status[down & (status == USED)] = DOWN_RESIDUAL

    # biased views go when two unbiased ones remain; with fewer the marker falls back to its body.
    # A marker seen by two views, one biased, goes to its body along the clean view; its pair is
    # kept aside for where the body cannot place it (capture.reconstruct restores it, flagged).
    # Seen by two views, both biased, it keeps both (nothing says which is worse); seen by one, it
    # keeps it (for its body, as any single view).
    live = seen & ~dropped
    n_seen = seen.sum(axis=0)
    two_view = n_seen == 2
    # of two views, one is biased only far off (no third view confirms it): `shape_sigmas_two_view`
    biased = np.where(two_view[None], seen & (shape_z > config.shape_sigmas_two_view), biased)
    biased &= ((n_seen >= 3) | (two_view & (biased.sum(axis=0) == 1)))[None]
    good = live & ~biased
    enough = good.sum(axis=0) >= 2
    aside = np.flatnonzero(two_view & (good.sum(axis=0) == 1) & (biased.sum(axis=0) == 1))
    aside_weight = np.zeros_like(weight)
    aside_weight[:, aside] = np.where(live[:, aside], weight[:, aside], 0.0)
    drop_biased = biased & ~dropped & enough[None]
    weight[drop_biased] = 0.0
    status[drop_biased] = DROP_SHAPE
    fallback = seen & ~dropped & ~enough[None] & biased
    status[fallback] = DROP_FALLBACK
    weight[fallback] = 0.0
    weight[:, ~enough] = np.where(good[:, ~enough], weight[:, ~enough], 0.0)

    used = weight > 0
    n_views = used.sum(axis=0)
    points = _solve(geo, xn, weight, iterations)
    rms = weighted_rms(geo, points, xn, weight)
    gap = ~enough | (n_views < 2) | ~np.isfinite(rms)
    points[gap] = np.nan
    rms[gap] = np.nan
    n_views = np.where(gap, 0, n_views)
    # a marker with one unbiased view keeps it, for capture.single_view; its status says "used"
    used = np.where(gap[None], False, used)
    aside_points = np.full_like(points, np.nan)
    aside_rms = np.full_like(rms, np.nan)
    if aside.size:
        aside_points[aside] = _solve(geo, xn[:, aside], aside_weight[:, aside], iterations)
        aside_rms[aside] = weighted_rms(geo, aside_points[aside], xn[:, aside], aside_weight[:, aside])
    return RobustPoints(points, rms, n_views, used, np.where(used, weight, 0.0), status, shape_z,
                        consistency, noise, aside_points, aside_weight, aside_rms)


def view_counts(status: np.ndarray, n_markers: int) -> np.ndarray:
    """(M, C, len(STATUS)) how many frames each view of each marker had each status; status
    (C, F M) as `RobustPoints.status` of a recording's points (frame-major)."""
    n_cams = status.shape[0]
    per = status.reshape(n_cams, -1, n_markers)
    counts = np.stack([(per == k).sum(axis=1) for k in range(len(STATUS))], axis=-1)   # (C, M, S)
    return counts.transpose(1, 0, 2)
