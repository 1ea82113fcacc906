"""The anatomical frame's expected error (pipeline/anatomy.py) against Monte Carlo draws fitted
by scipy's Rotation.align_vectors, and the conjugated transform against moving points by hand."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pipeline import anatomy, jaw


def test_frame_covariance_and_sigma_match_monte_carlo_fits(marker_set):
    p = marker_set.positions
    c = p.mean(axis=0)
    sigma = 1.5e-3
    rng = np.random.default_rng(0)
    n = 3000
    rotvecs, shifts, sigma2 = np.empty((n, 3)), np.empty((n, 3)), np.empty(n)
    for k in range(n):
        q = p + rng.normal(0, sigma, p.shape)
        # The fit of the layout onto where the markers are: rotation about the centroids, then shift.
        rot, _ = Rotation.align_vectors(q - q.mean(0), p - c)
        rotvecs[k], shifts[k] = rot.as_rotvec(), q.mean(0) - c
        residual = q - (rot.apply(p - c) + q.mean(0))
        sigma2[k] = anatomy.position_sigma(np.sqrt(np.mean(np.sum(residual ** 2, 1))), len(p)) ** 2
    cov = anatomy.frame_covariance(p, sigma)
    mc = np.cov(np.hstack([rotvecs, shifts]).T)
    scale = np.sqrt(np.outer(np.diag(cov), np.diag(cov)))
    assert np.abs(mc - cov).max() / scale.max() < 0.06
    np.testing.assert_allclose(np.diag(mc), np.diag(cov), rtol=0.08)
    assert np.mean(sigma2) == pytest.approx(sigma ** 2, rel=0.04)  # unbiased in sigma^2


def test_conjugate_is_the_motion_seen_from_the_other_frame():
    rng = np.random.default_rng(1)
    R = Rotation.random(5, random_state=2).as_matrix()
    t = rng.normal(0, 0.01, (5, 3))
    D = Rotation.from_rotvec([0.02, -0.01, 0.03]).as_matrix()
    u = np.array([0.001, -0.002, 0.0005])
    Rp, tp = anatomy.conjugate(R, t, D, u)
    x_est = rng.normal(0, 0.05, 3)
    x_true = D @ x_est + u                                 # the point in the true frame
    moved_true = np.einsum("fij,j->fi", R, x_true) + t     # moved by the true motion
    moved_est = (moved_true - u) @ D                       # back into the estimated frame
    np.testing.assert_allclose(np.einsum("fij,j->fi", Rp, x_est) + tp, moved_est, atol=1e-15)


def test_expected_pose_error_matches_monte_carlo_frames(marker_set):
    # An opening to 14 deg with some roll, yaw and translation, seen from frames drawn from
    # the covariance: the mean square pose error per DOF is what the linearisation says.
    a = np.radians(np.linspace(0, 14, 50))
    pose = np.stack([-0.006 * a / a[-1], 0.002 * np.sin(3 * a), -0.02 * a / a[-1],
                     0.01 * np.sin(2 * a), a, 0.005 * np.cos(a)], 1)
    R, t = jaw.pose_to_transform(pose, marker_set.reference_point)
    c = marker_set.positions.mean(axis=0)
    cov = anatomy.frame_covariance(marker_set.positions, 1.5e-3)
    expected = anatomy.expected_pose_error(R, t, marker_set.reference_point, c, cov)
    rng = np.random.default_rng(3)
    draws = rng.multivariate_normal(np.zeros(6), cov, 2000)
    square = np.zeros(6)
    for z in draws:
        D = Rotation.from_rotvec(z[:3]).as_matrix()
        seen = jaw.jaw_pose(*anatomy.conjugate(R, t, D, c + z[3:] - D @ c), marker_set.reference_point)
        square += ((seen - pose) ** 2).mean(axis=0)
    mc = np.sqrt(square / len(draws))
    first = [0, 1, 2, 3, 5]
    np.testing.assert_allclose(expected[first], mc[first], rtol=0.06)
    # ry's error is tiny and partly second order in the frame error: the linearisation misses that part.
    assert 0.7 * mc[4] < expected[4] <= mc[4]
    # The rule of thumb: rx and rz pick up (opening angle) x (frame tilt about z and x).
    tilt = np.sqrt(np.diag(cov)[:3])
    rms_angle = np.sqrt(np.mean(a ** 2))
    assert expected[3] == pytest.approx(rms_angle * tilt[2], rel=0.15)
    assert expected[5] == pytest.approx(rms_angle * tilt[0], rel=0.15)
    assert expected[4] < 0.1 * expected[3]  # the opening itself is second order


def test_statement_says_where_the_frame_comes_from(marker_set):
    R, t = jaw.pose_to_transform(np.array([[0, 0, -0.01, 0, 0.2, 0]]), marker_set.reference_point)
    nominal = anatomy.frame_accuracy(marker_set, 2e-3, R, t)
    line = anatomy.statement(nominal, "data/markers.toml")
    assert "nominal marker layout (data/markers.toml)" in line and "digitise" in line and "2.00 mm" in line
    import dataclasses

    digitised = anatomy.frame_accuracy(dataclasses.replace(marker_set, layout="digitised"), 0.4e-3, R, t)
    assert "digitised on this subject" in anatomy.statement(digitised, "S/markers.toml")
    assert digitised.expected_rms[3] == pytest.approx(nominal.expected_rms[3] * 0.2, rel=1e-6)  # linear in sigma
