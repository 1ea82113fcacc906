"""Triangulation against OpenCV's triangulatePoints and against the known 3D points."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy.optimize import least_squares

from capture.triangulate import TriangulateConfig, triangulate, triangulate_normalized, undistort
from tests.capture.synthetic import make_rig


@pytest.fixture(scope="module")
def config(config):
    """The [triangulate] settings of tests/capture/conftest.py's configuration."""
    return config.triangulate


@pytest.fixture(scope="module")
def rig():
    return make_rig(4, distortion=True, seed=1)


def cv2_pixels(rig, points):
    """Distorted pixels (C, N, 2) by cv2.projectPoints: independent of capture.camera.project."""
    out = []
    for cam in rig:
        px, _ = cv2.projectPoints(points.reshape(-1, 1, 3), cam.rvec, cam.t, cam.K, cam.dist)
        out.append(px.reshape(-1, 2))
    return np.stack(out)


def face_points(n, seed=0):
    return np.random.default_rng(seed).uniform([-0.08, -0.08, -0.08], [0.08, 0.08, 0.08], (n, 3))


def test_matches_cv2_triangulate_points_for_two_views(rig):
    X = face_points(5000)
    px = cv2_pixels(rig, X) + np.random.default_rng(1).normal(0, 0.2, (4, 5000, 2))
    xn = undistort(type(rig)(rig.cameras[:2]), px[:2])
    P = [np.hstack([cam.R, cam.t[:, None]]) for cam in rig.cameras[:2]]
    h = cv2.triangulatePoints(P[0], P[1], xn[0].T.copy(), xn[1].T.copy())
    ref = (h[:3] / h[3]).T
    ours = triangulate_normalized(np.stack(P), xn, np.ones((2, 5000)), reweight_iterations=0)
    # the same linear estimate (homogeneous SVD vs inhomogeneous normal equations): within 1 um
    assert np.abs(ours - ref).max() < 1e-6


def optimal_points(rig, px, start):
    """The maximum-likelihood points: least squares on the reprojection error (scipy), per point."""
    out = []
    for n in range(px.shape[1]):
        def residual(X):
            return (cv2_pixels(rig, X[None])[:, 0] - px[:, n]).ravel()
        out.append(least_squares(residual, start[n], x_scale=1e-3, xtol=1e-12, ftol=1e-12).x)
    return np.array(out)


@pytest.mark.parametrize("n_views", [2, 3, 4])
def test_recovers_ground_truth(rig, config, n_views):
    n, noise = 150, 0.15
    X = face_points(n, seed=n_views)
    sub = type(rig)(rig.cameras[:n_views])
    px = cv2_pixels(sub, X) + np.random.default_rng(n_views).normal(0, noise, (n_views, n, 2))
    res = triangulate(sub, px, config)
    assert (res.n_views == n_views).all()
    rms = lambda e: np.sqrt(np.mean(np.sum(e ** 2, axis=1)))  # noqa: E731
    # as accurate as the best one can do with these pixels (to 2 %), and sub-0.3 mm
    best = optimal_points(sub, px, X)
    assert rms(res.points - X) <= 1.02 * rms(best - X)
    assert rms(res.points - X) < 0.3e-3
    # the RMS reprojection error, recomputed here with OpenCV, matches the one reported
    back = cv2_pixels(sub, res.points)
    per_point = np.sqrt(np.mean(np.sum((back - px) ** 2, axis=-1), axis=0))
    np.testing.assert_allclose(res.reprojection_error, per_point, rtol=1e-6, atol=1e-9)
    # and is of the noise level: the residual of a 3-parameter fit to 2C numbers
    dof = (2 * n_views - 3) / (2 * n_views)
    assert np.sqrt(np.mean(per_point ** 2)) == pytest.approx(noise * np.sqrt(2 * dof), rel=0.15)


def test_no_less_accurate_than_cv2(rig, config):
    X = face_points(4000, seed=7)
    px = cv2_pixels(rig, X)[:2] + np.random.default_rng(7).normal(0, 0.3, (2, 4000, 2))
    sub = type(rig)(rig.cameras[:2])
    ours = triangulate(sub, px, TriangulateConfig(1e9, config.reweight_iterations)).points
    xn = undistort(sub, px)
    P = [np.hstack([cam.R, cam.t[:, None]]) for cam in sub]
    h = cv2.triangulatePoints(P[0], P[1], xn[0].T.copy(), xn[1].T.copy())
    ref = (h[:3] / h[3]).T
    rms = lambda e: np.sqrt(np.mean(np.sum(e ** 2, axis=1)))  # noqa: E731
    assert rms(ours - X) <= 1.01 * rms(ref - X)


def test_disagreeing_view_is_rejected(rig, config):
    X = face_points(3000, seed=3)
    px = cv2_pixels(rig, X) + np.random.default_rng(3).normal(0, 0.1, (4, 3000, 2))
    rng = np.random.default_rng(4)
    bad_view = rng.integers(0, 4, 3000)
    shift = rng.uniform(8, 40, 3000)[:, None] * np.array([np.cos(a := rng.uniform(0, 2 * np.pi, 3000)),
                                                          np.sin(a)]).T
    corrupt = px.copy()
    corrupt[bad_view, np.arange(3000)] += shift
    res = triangulate(rig, corrupt, config)
    assert (res.n_views == 3).all()
    assert not res.used[bad_view, np.arange(3000)].any()
    assert np.sqrt(np.mean(np.sum((res.points - X) ** 2, axis=1))) < 0.1e-3
    # with three views, one wrong: two remain
    res3 = triangulate(type(rig)(rig.cameras[:3]), np.where((bad_view < 3)[None, :, None], corrupt[:3], px[:3]),
                       config)
    hit = bad_view < 3
    assert (res3.n_views[~hit] == 3).all()
    # a shift the other two views can absorb (along the epipolar lines) is not detectable,
    # and a shift along the epipolar line of ONE good view makes that pair as consistent as
    # the good pair (two views have a single epipolar degree of freedom): with three views
    # that is ambiguous. A few of the random shifts are such; all others are caught.
    dropped = hit & (res3.n_views == 2)
    assert dropped.sum() > 0.99 * hit.sum()
    right = dropped & ~res3.used[np.minimum(bad_view, 2), np.arange(3000)]
    assert right.sum() > 0.98 * hit.sum()
    assert np.linalg.norm(res3.points[right] - X[right], axis=1).max() < 1e-3
    undetected = hit & (res3.n_views == 3)
    assert (res3.reprojection_error[undetected] < config.max_reprojection_px).all()


def test_gaps_where_fewer_than_two_views_agree(rig, config):
    X = face_points(400, seed=5)
    px = cv2_pixels(rig, X)
    px[1:, :100] = np.nan        # seen by one camera only
    px[:, 100:200] = np.nan      # seen by none
    px[2:, 200:300] = np.nan     # two views ...
    px[1, 250:300] += 25.0       # ... that disagree
    res = triangulate(rig, px, config)
    gap = np.zeros(400, dtype=bool)
    gap[:200] = True
    gap[250:300] = True
    assert np.isnan(res.points[gap]).all() and (res.n_views[gap] == 0).all()
    assert np.isnan(res.reprojection_error[gap]).all()
    assert np.isfinite(res.points[~gap]).all()
    assert np.linalg.norm(res.points[~gap] - X[~gap], axis=1).max() < 1e-6
    assert (res.n_views[200:250] == 2).all() and (res.n_views[300:] == 4).all()
