"""Kinematics against independent references: hand evaluation of eq. 2, finite differences,
scipy's rotations; forward kinematics recovers poses; limits and bad input are named."""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from jawcore.errors import InputError
from replay import kinematics as kin
from replay.limits import check_limits, joint_angles, require_within_limits


def workspace_poses(robot, n, seed=0):
    """n random platform poses across the Table III box about home (both y-rotation signs)."""
    rng = np.random.default_rng(seed)
    lo, hi = robot.jaw_workspace_min, robot.jaw_workspace_max
    x = lo + (hi - lo) * rng.random((n, 6))
    x[: n // 2, 4] *= -1  # jawlab's frame opens the mouth with +ry, the paper's with -ry
    x[:, :3] += robot.home_position
    return x


def hand_rotation(rx, ry, rz):
    """Rz @ Ry @ Rx written out element by element."""
    cx, sx, cy, sy, cz, sz = math.cos(rx), math.sin(rx), math.cos(ry), math.sin(ry), math.cos(rz), math.sin(rz)
    Rx = [[1, 0, 0], [0, cx, -sx], [0, sx, cx]]
    Ry = [[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]]
    Rz = [[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]]

    def mul(A, B):
        return [[sum(A[i][k] * B[k][j] for k in range(3)) for j in range(3)] for i in range(3)]

    return mul(Rz, mul(Ry, Rx))


HAND_POSES = [
    (0, 0, 0.10, 0, 0, 0),
    (0.0, 0.0, 0.085, 0, 0, 0),
    (0.004, -0.008, 0.10, 0, 0, 0),
    (0, 0, 0.10, 0.0, 0.0, math.radians(10)),
    (0, 0, 0.10, math.radians(5), 0.0, 0.0),
    (0, 0, 0.10, 0.0, math.radians(-14), 0.0),
    (-0.021, 0.008, 0.07, math.radians(1), math.radians(-14), math.radians(0.5)),
    (0.01, -0.02, 0.11, math.radians(-7), math.radians(12), math.radians(-20)),
]


def test_pose_to_matrix_is_extrinsic_xyz(robot):
    poses = np.array(HAND_POSES)
    p, R = kin.pose_to_matrix(poses)
    for k, pose in enumerate(HAND_POSES):
        assert np.allclose(R[k], hand_rotation(*pose[3:]), atol=1e-15)
        assert np.allclose(p[k], pose[:3])
    assert np.allclose(kin.matrix_to_pose(p, R), poses, atol=1e-14)


def test_euler_matrix_and_quaternion_match_scipy():
    """The numpy Euler conversions (replay.kinematics: no scipy import in `jawlab replay`) against
    scipy's Rotation over all angles, gimbal lock included."""
    rng = np.random.default_rng(4)
    angles = rng.uniform([-np.pi, -np.pi / 2, -np.pi], [np.pi, np.pi / 2, np.pi], (2000, 3))
    angles[:3, 1] = [np.pi / 2, -np.pi / 2, 0.0]
    ref = Rotation.from_euler("xyz", angles)
    np.testing.assert_allclose(kin.euler_to_matrix(angles), ref.as_matrix(), atol=1e-15)
    q, q_ref = kin.euler_to_quaternion(angles), ref.as_quat()
    np.testing.assert_allclose(q * np.sign(np.sum(q * q_ref, axis=1))[:, None], q_ref, atol=1e-15)
    back = kin.matrix_to_euler(ref.as_matrix())
    np.testing.assert_allclose(Rotation.from_euler("xyz", back).as_matrix(), ref.as_matrix(), atol=1e-12)
    regular = np.abs(np.cos(angles[:, 1])) > 1e-6
    np.testing.assert_allclose(back[regular], ref[regular].as_euler("xyz"), atol=1e-12)


def test_inverse_kinematics_matches_hand_evaluation_of_eq2(robot):
    angles_b = [15, 105, 135, 225, 255, 345]
    angles_p = [45, 75, 165, 195, 285, 315]
    p, R = kin.pose_to_matrix(np.array(HAND_POSES))
    lengths, unit = kin.inverse_kinematics(robot, p, R)
    for k, (x, y, z, rx, ry, rz) in enumerate(HAND_POSES):
        Rh = hand_rotation(rx, ry, rz)
        for i in range(6):
            a = (0.12 * math.cos(math.radians(angles_b[i])), 0.12 * math.sin(math.radians(angles_b[i])), 0.0)
            b = (0.07 * math.cos(math.radians(angles_p[i])), 0.07 * math.sin(math.radians(angles_p[i])), 0.0)
            d = [Rh[j][0] * b[0] + Rh[j][1] * b[1] + Rh[j][2] * b[2] + (x, y, z)[j] - a[j] for j in range(3)]
            q = math.sqrt(d[0] ** 2 + d[1] ** 2 + d[2] ** 2)
            assert abs(lengths[k, i] - q) < 1e-15
            assert np.allclose(unit[k, i], [c / q for c in d], atol=1e-14)
    # Pure height change and pure rotation about z in closed form.
    horizontal = math.hypot(0.12 * math.cos(math.radians(15)) - 0.07 * math.cos(math.radians(45)),
                            0.12 * math.sin(math.radians(15)) - 0.07 * math.sin(math.radians(45)))
    assert np.allclose(lengths[1], math.hypot(horizontal, 0.085), atol=1e-15)
    gamma = math.radians(10)
    odd = math.sqrt(0.12**2 + 0.07**2 - 2 * 0.12 * 0.07 * math.cos(math.radians(30) + gamma) + 0.1**2)
    even = math.sqrt(0.12**2 + 0.07**2 - 2 * 0.12 * 0.07 * math.cos(math.radians(30) - gamma) + 0.1**2)
    assert np.allclose(lengths[3], [odd, even, odd, even, odd, even], atol=1e-15)


def test_leg_vectors_general_k_points():
    base = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    moving = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [1.0, 1.0, 1.0]])[:2]
    p = np.array([[0.0, 0.0, 0.0], [1.0, 2.0, 3.0]])
    R = Rotation.from_euler("z", [[0.0], [90.0]], degrees=True).as_matrix()
    v = kin.leg_vectors(base, moving, p, R)
    assert v.shape == (2, 2, 3)
    assert np.allclose(v[1, 0], [1, 2, 4])  # Rz90 (0,0,1) = (0,0,1)
    assert np.allclose(v[1, 1], [1 - 1 - 1, 2 + 0, 3])  # Rz90 (0,1,0) = (-1,0,0)
    assert np.allclose(kin.leg_lengths(base, moving, p, R), np.linalg.norm(v, axis=-1))


def test_inverse_jacobian_matches_finite_differences(robot):
    poses = workspace_poses(robot, 20, seed=1)
    p, R = kin.pose_to_matrix(poses)
    J = kin.inverse_jacobian(robot, p, R)
    h = 1e-6
    for j in range(6):
        twist = np.zeros(6)
        twist[j] = 1.0
        # Move along the twist with scipy's exponential map, in the base frame.
        dR = Rotation.from_rotvec(h * twist[3:]).as_matrix()
        plus, _ = kin.inverse_kinematics(robot, p + h * twist[:3], dR @ R)
        minus, _ = kin.inverse_kinematics(robot, p - h * twist[:3], dR.T @ R)
        assert np.allclose(J[:, :, j], (plus - minus) / (2 * h), atol=1e-9)


def test_direct_relation_eq5_recovers_twist(robot):
    poses = workspace_poses(robot, 50, seed=2)
    p, R = kin.pose_to_matrix(poses)
    twist = np.random.default_rng(3).normal(size=(50, 6)) * [0.05, 0.05, 0.05, 0.5, 0.5, 0.5]
    h = 1e-6
    # Leg rates by central differences of IK along the twist, then eq. 5 back to the twist.
    dR = Rotation.from_rotvec(h * twist[:, 3:]).as_matrix()
    rates = (kin.inverse_kinematics(robot, p + h * twist[:, :3], dR @ R)[0]
             - kin.inverse_kinematics(robot, p - h * twist[:, :3], np.transpose(dR, (0, 2, 1)) @ R)[0]) / (2 * h)
    assert np.allclose(kin.platform_twist(robot, p, R, rates), twist, atol=1e-7)
    assert np.allclose(kin.leg_rates(robot, p, R, twist), rates, atol=1e-9)


def test_pose_rates_to_twist_matches_rotation_differences(robot):
    t = np.linspace(0, 1, 7)
    f = 2 * np.pi * 1.3

    def pose(t):
        return np.stack([0.01 * np.sin(f * t), 0.003 * np.cos(f * t), 0.1 + 0.002 * t,
                         0.2 * np.sin(f * t), -0.3 * np.cos(0.5 * f * t), 0.25 * np.sin(2 * f * t + 1)], -1)

    h = 1e-5
    pd = (pose(t + h) - pose(t - h)) / (2 * h)
    pdd = (pose(t + h) - 2 * pose(t) + pose(t - h)) / h**2
    twist, twist_dot = kin.pose_rates_to_twist(pose(t), pd, pdd)

    def omega(t):  # from Rotation differences: log(R(t+h) R(t-h)^T) / 2h
        Rp = Rotation.from_euler("xyz", pose(t + h)[:, 3:])
        Rm = Rotation.from_euler("xyz", pose(t - h)[:, 3:])
        return (Rp * Rm.inv()).as_rotvec() / (2 * h)

    assert np.allclose(twist[:, 3:], omega(t), atol=1e-7)
    h2 = 1e-4
    assert np.allclose(twist_dot[:, 3:], (omega(t + h2) - omega(t - h2)) / (2 * h2), atol=1e-4)


def test_conditioning_is_scale_free_and_flags_the_torsion_singularity(robot):
    p, R = kin.pose_to_matrix(np.array(HAND_POSES))
    cond = kin.condition_number(robot, p, R)
    assert np.all(np.isfinite(cond)) and np.all(cond < robot.max_condition_number)
    # A robot twice as large (all lengths doubled) must have the same conditioning.
    big = dataclasses.replace(robot, base_points=2 * robot.base_points, platform_points=2 * robot.platform_points,
                              characteristic_length=2 * robot.characteristic_length)
    assert np.allclose(kin.condition_number(big, 2 * p, R), cond, rtol=1e-12)
    # Turning the platform about z, det(J) (here: of a finite-difference Jacobian) changes sign
    # at the torsion singularity: the measure must blow up there.
    gammas = np.radians(np.linspace(0, 150, 3001))
    poses = np.zeros((gammas.size, 6))
    poses[:, 2], poses[:, 5] = 0.10, gammas
    pg, Rg = kin.pose_to_matrix(poses)
    h = 1e-7
    cols = []
    for j in range(6):
        tw = np.zeros(6)
        tw[j] = h
        dR = Rotation.from_rotvec(tw[3:]).as_matrix()
        cols.append((kin.inverse_kinematics(robot, pg + tw[:3], dR @ Rg)[0]
                     - kin.inverse_kinematics(robot, pg - tw[:3], dR.T @ Rg)[0]) / (2 * h))
    det = np.linalg.det(np.stack(cols, -1))
    flip = np.flatnonzero(np.sign(det[1:]) != np.sign(det[:-1]))
    assert flip.size >= 1
    k = flip[0]
    near = kin.condition_number(robot, pg[k:k + 2], Rg[k:k + 2])
    assert near.max() > 100 * robot.max_condition_number
    assert kin.condition_number(robot, pg[:1], Rg[:1])[0] < 5


def test_forward_kinematics_recovers_workspace_poses(robot):
    poses = workspace_poses(robot, 2000, seed=4)
    p, R = kin.pose_to_matrix(poses)
    lengths, _ = kin.inverse_kinematics(robot, p, R)
    fk = kin.forward_kinematics(robot, lengths)
    assert np.abs(fk.p - p).max() < 1e-9
    angle_error = (Rotation.from_matrix(fk.R) * Rotation.from_matrix(R).inv()).magnitude()
    assert angle_error.max() < 1e-9
    assert fk.residual.max() <= 1e-10
    assert fk.iterations.max() <= 6  # quadratic convergence from home
    assert np.allclose(fk.pose, poses, atol=1e-9)
    # And from a nearby pose (the previous sample of a trajectory) in fewer steps.
    fk2 = kin.forward_kinematics(robot, lengths, guess=poses + 1e-4)
    assert fk2.iterations.max() <= 3 and np.abs(fk2.p - p).max() < 1e-9


@pytest.mark.parametrize("lengths, expected", [
    (np.full(6, 0.01), r"did not converge|diverged"),
    (np.full(6, 1.0), r"did not converge|diverged"),
    (np.r_[0.08, 0.08, 0.08, 0.15, 0.15, 0.15] * [1, 1, 1, 1, 1, 3], r"did not converge|diverged"),
    (np.r_[0.12, np.nan, 0.12, 0.12, 0.12, 0.12], r"not finite positive"),
    (np.r_[0.12, -0.12, 0.12, 0.12, 0.12, 0.12], r"not finite positive"),
])
def test_forward_kinematics_fails_loudly(robot, lengths, expected):
    with pytest.raises(kin.ForwardKinematicsError, match=expected):
        kin.forward_kinematics(robot, lengths)


def test_forward_kinematics_refuses_the_mirror_assembly(robot):
    home_lengths = robot.home_leg_lengths
    with pytest.raises(kin.ForwardKinematicsError, match="wrong assembly mode"):
        kin.forward_kinematics(robot, home_lengths, guess=[0, 0, -0.1, 0, 0, 0])
    assert isinstance(kin.ForwardKinematicsError("x"), InputError)


def test_limits_say_where_a_trajectory_leaves_them(robot):
    poses = np.tile(np.r_[robot.home_position, 0, 0, 0], (10, 1))
    poses[4, 2] = 0.16   # legs too long: hypot(0.0689, 0.16) = 0.174 m > 0.155 m
    poses[7, 2] = 0.05   # shorter, still within: hypot(0.0689, 0.05) = 0.085 m
    poses[8, 2] = 0.02   # too short: hypot(0.0689, 0.02) = 0.0717 m < 0.075 m
    p, R = kin.pose_to_matrix(poses)
    check = check_limits(robot, p, R)
    horizontal = np.linalg.norm((robot.platform_points - robot.base_points)[0, :2])
    assert not check.ok
    expected = [4, 8]
    assert sorted({v.sample for v in check.violations()}) == expected
    for sample, limit, excess in [(4, "stroke_max", math.hypot(horizontal, 0.16) - 0.155),
                                  (8, "stroke_min", 0.075 - math.hypot(horizontal, 0.02))]:
        found = [v for v in check.violations() if v.sample == sample and v.limit.startswith("stroke")]
        assert {v.leg for v in found} == set(range(6)) and {v.limit for v in found} == {limit}
        assert np.allclose([v.excess for v in found], excess, atol=1e-12)
    assert list(np.flatnonzero(check.outside)) == expected
    with pytest.raises(InputError, match=r"trajectory\.parquet: out of reach .* sample 4 leg 1: length above the stroke maximum by 19"):
        require_within_limits(robot, p, R, source="trajectory.parquet")


def test_joint_angle_limits(robot):
    # A sideways shift tilts the legs equally in both frames; a turn about z tilts them
    # mostly at the platform. Tighter joint limits make each leave its cone within the stroke.
    strict = dataclasses.replace(robot, base_joint_max_angle=math.radians(15),
                                 platform_joint_max_angle=math.radians(30))
    poses = np.array([np.r_[robot.home_position + [0.04, 0, 0], 0, 0, 0],
                      np.r_[robot.home_position, 0, 0, 0.6]])
    p, R = kin.pose_to_matrix(poses)
    base, platform = joint_angles(strict, p, R)
    # Hand check of the angles of every leg: between the leg now and the leg at home,
    # in the base frame (U-joint) and in the platform frame (S-joint).
    Rh = hand_rotation(0, 0, 0.6)
    for i in range(6):
        a, b = robot.base_points[i], robot.platform_points[i]
        home = robot.home_position + b - a
        home /= np.linalg.norm(home)
        shifted = poses[0, :3] + b - a
        assert math.isclose(base[0, i], math.acos(shifted @ home / np.linalg.norm(shifted)), abs_tol=1e-12)
        turned = poses[1, :3] + np.array(Rh) @ b - a
        in_platform = np.array(Rh).T @ turned
        assert math.isclose(base[1, i], math.acos(turned @ home / np.linalg.norm(turned)), abs_tol=1e-12)
        assert math.isclose(platform[1, i], math.acos(in_platform @ home / np.linalg.norm(in_platform)), abs_tol=1e-12)
    assert np.allclose(base[0], platform[0])
    check = check_limits(strict, p, R)
    found = {(v.sample, v.leg, v.limit) for v in check.violations()}
    expected = {(0, i, "base_joint") for i in range(6) if base[0, i] > math.radians(15)}
    expected |= {(0, i, "platform_joint") for i in range(6) if platform[0, i] > math.radians(30)}
    expected |= {(1, i, "base_joint") for i in range(6) if base[1, i] > math.radians(15)}
    expected |= {(1, i, "platform_joint") for i in range(6) if platform[1, i] > math.radians(30)}
    assert found == expected
    assert {(0, 0, "base_joint"), (1, 1, "platform_joint")} <= found and (1, 0, "platform_joint") not in found
    assert check.worst_margin("base_joint") == pytest.approx(math.radians(15) - base.max(), abs=1e-15)
    assert check_limits(robot, p, R).ok  # the default robot's joints allow both


def test_workspace_corners_are_within_limits(robot):
    lo, hi = robot.jaw_workspace_min, robot.jaw_workspace_max
    corners = np.array(list(itertools.product(*zip(lo, hi))))
    corners[:, :3] += robot.home_position
    p, R = kin.pose_to_matrix(corners)
    check = check_limits(robot, p, R)
    assert check.ok, check.summary()
    lengths = check.lengths
    assert lengths.min() == pytest.approx(0.0789, abs=1e-4) and lengths.max() == pytest.approx(0.1480, abs=1e-4)


def test_nan_pose_is_named(robot):
    poses = np.tile(np.r_[robot.home_position, 0, 0, 0], (6, 1))
    poses[3, 4] = np.nan
    p, R = kin.pose_to_matrix(poses)
    with pytest.raises(InputError, match=r"jaw_pose\.parquet: 1 of 6 poses contain NaN or inf \(samples 3\)"):
        check_limits(robot, p, R, source="jaw_pose.parquet")
