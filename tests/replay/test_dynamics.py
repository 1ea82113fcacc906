"""Dynamics against MuJoCo (the same robot as a closed chain) and against hand statics;
forward dynamics integrated with the inverse-dynamics forces reproduces the motion."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.spatial.transform import Rotation

from replay import dynamics as dyn
from replay.kinematics import pose_to_matrix, skew
from tests.replay.mujoco_model import MujocoRobot
from tests.replay.trajectories import chewing


@pytest.fixture(scope="module")
def mj(robot):
    return MujocoRobot(robot)


@pytest.fixture(scope="module")
def massless_legs(robot):
    """The robot with legs of no mass and no inertia: only the platform moves mass."""
    return dataclasses.replace(robot, cylinder_mass=0.0, piston_mass=0.0, cylinder_inertia=(0.0, 0.0),
                               piston_inertia=(0.0, 0.0))


@pytest.fixture(scope="module")
def lopsided(robot):
    """The robot with nothing symmetric left: COM off every axis, a full inertia tensor,
    different leg parts, gravity not along z."""
    rot = Rotation.from_euler("xyz", [0.3, -0.2, 0.5]).as_matrix()
    return dataclasses.replace(
        robot, platform_mass=0.37, platform_com=np.array([0.011, -0.007, 0.018]),
        platform_inertia=rot @ np.diag([6e-4, 8e-4, 1.1e-3]) @ rot.T,
        cylinder_mass=0.07, cylinder_com=0.033, cylinder_inertia=(4.1e-5, 3.0e-6),
        piston_mass=0.021, piston_com=0.052, piston_inertia=(2.6e-5, 9e-7),
        gravity=np.array([0.8, -1.1, -9.7]))


def test_static_home_matches_hand_statics_and_mujoco(robot, mj, massless_legs):
    home = robot.home_position
    f = dyn.inverse_dynamics(robot, home, np.eye(3), np.zeros(6), np.zeros(6))
    f_mj = mj.inverse_leg_forces(home, np.eye(3), np.zeros(6), np.zeros(6))
    assert np.abs(f - f_mj).max() < 1e-6
    # Massless legs, COM on the axis: by symmetry each leg's vertical component carries 1/6 of the weight.
    f_bare = dyn.inverse_dynamics(massless_legs, home, np.eye(3), np.zeros(6), np.zeros(6))
    vertical = robot.home_position[2] / robot.home_leg_lengths[0]
    assert np.allclose(f_bare, 0.5 * 9.81 / (6 * vertical), atol=1e-12)
    # The legs' own weight is partly carried at the S-joints: the full robot needs more.
    assert np.all(f > f_bare + 0.2)


def test_inverse_dynamics_matches_mujoco_along_chewing(robot, mj, massless_legs):
    t = np.arange(0.0, 1.2, 0.002)  # 1.2 s at 500 Hz, all six DOF moving
    pose, p, R, twist, twist_dot = chewing(robot, t)
    assert np.all(np.ptp(pose, axis=0) > [0.01, 0.01, 0.02, 0.02, 0.2, 0.01])
    f = dyn.inverse_dynamics(robot, p, R, twist, twist_dot)
    f_mj = mj.inverse_leg_forces(p, R, twist, twist_dot)
    assert np.abs(f - f_mj).max() < 1e-6
    # The legs' mass and inertia matter far beyond that tolerance (DESIGN.md: ~0.5 N).
    assert np.abs(dyn.inverse_dynamics(massless_legs, p, R, twist, twist_dot) - f_mj).max() > 0.3
    points = dataclasses.replace(robot, cylinder_inertia=(0.0, 0.0), piston_inertia=(0.0, 0.0))
    assert np.abs(dyn.inverse_dynamics(points, p, R, twist, twist_dot) - f_mj).max() > 1e-3


def test_inverse_dynamics_with_external_wrench_matches_mujoco(robot, mj):
    t = np.arange(0.0, 1.0, 0.01)
    _, p, R, twist, twist_dot = chewing(robot, t)
    rng = np.random.default_rng(5)
    wrench = rng.normal(size=(t.size, 6)) * [3, 3, 10, 0.2, 0.2, 0.2]
    f = dyn.inverse_dynamics(robot, p, R, twist, twist_dot, wrench)
    f_mj = mj.inverse_leg_forces(p, R, twist, twist_dot, wrench)
    assert np.abs(f - f_mj).max() < 1e-6
    assert np.abs(f - dyn.inverse_dynamics(robot, p, R, twist, twist_dot)).max() > 1.0


def test_lopsided_robot_matches_mujoco_at_random_states(lopsided):
    mj = MujocoRobot(lopsided)
    rng = np.random.default_rng(6)
    lo, hi = lopsided.jaw_workspace_min, lopsided.jaw_workspace_max
    pose = lo + (hi - lo) * rng.random((60, 6))
    pose[:, :3] += lopsided.home_position
    p, R = pose_to_matrix(pose)
    twist = rng.normal(size=(60, 6)) * [0.2, 0.2, 0.2, 2, 2, 2]
    twist_dot = rng.normal(size=(60, 6)) * [3, 3, 3, 30, 30, 30]
    wrench = rng.normal(size=(60, 6)) * [5, 5, 5, 0.3, 0.3, 0.3]
    f = dyn.inverse_dynamics(lopsided, p, R, twist, twist_dot, wrench)
    assert np.abs(f - mj.inverse_leg_forces(p, R, twist, twist_dot, wrench)).max() < 1e-6


def test_mass_matrix_is_mujocos_kinetic_energy(lopsided):
    """t^T M t / 2 is the kinetic energy: M = G^T M_mujoco G with G the twist-to-qvel map."""
    mj = MujocoRobot(lopsided)
    rng = np.random.default_rng(7)
    for _ in range(5):
        pose = np.r_[lopsided.home_position, 0, 0, 0] + rng.normal(size=6) * [0.01, 0.01, 0.01, 0.1, 0.1, 0.1]
        p, R = pose_to_matrix(pose)
        G = np.zeros((mj.model.nv, 6))
        for j in range(6):
            mj.set_state(p[0], R[0], np.eye(6)[j])
            G[:, j] = mj.data.qvel
        full = mj.full_mass_matrix()
        M = dyn.mass_matrix(lopsided, p, R)[0]
        assert np.allclose(M, G.T @ full @ G, rtol=0, atol=1e-12)
        assert np.all(np.linalg.eigvalsh(M) > 0)


def test_forward_dynamics_reproduces_the_trajectory(robot):
    """Integrate the platform under the inverse-dynamics forces (and a wrench) from the
    trajectory's initial state: it must follow the trajectory."""
    duration = 1.0

    def wrench(t):
        return np.array([0.5 * math.sin(7 * t), -0.3, 4.0 * math.sin(3 * t) ** 2, 0.02, -0.01 * t, 0.03])

    def forces(t):
        _, p, R, twist, twist_dot = chewing(robot, t)
        return dyn.inverse_dynamics(robot, p, R, twist, twist_dot, wrench(t))[0]

    def rhs(t, y):
        p, R, twist = y[:3], y[3:12].reshape(3, 3), y[12:]
        acc = dyn.forward_dynamics(robot, p, R, twist, forces(t), wrench(t))[0]
        return np.r_[twist[:3], (skew(twist[3:]) @ R).ravel(), acc]

    _, p0, R0, tw0, _ = chewing(robot, 0.0)
    times = np.linspace(0, duration, 101)
    sol = solve_ivp(rhs, (0, duration), np.r_[p0[0], R0[0].ravel(), tw0[0]], method="DOP853",
                    t_eval=times, rtol=1e-11, atol=1e-12)
    assert sol.success
    _, p, R, twist, _ = chewing(robot, times)
    assert np.abs(sol.y[:3].T - p).max() < 1e-7
    R_sim = sol.y[3:12].T.reshape(-1, 3, 3)
    rot_err = (Rotation.from_matrix(R_sim) * Rotation.from_matrix(R).inv()).magnitude()
    assert rot_err.max() < 1e-7
    assert np.abs(sol.y[12:].T - twist).max() < 1e-6
    # Without the forces the platform would have fallen: the agreement is not trivial.
    assert np.ptp(p[:, 2]) > 0.02


def test_dynamics_is_vectorised(robot):
    t = np.linspace(0, 1, 9)
    _, p, R, twist, twist_dot = chewing(robot, t)
    batch = dyn.inverse_dynamics(robot, p, R, twist, twist_dot)
    one = np.vstack([dyn.inverse_dynamics(robot, p[i], R[i], twist[i], twist_dot[i]) for i in range(9)])
    assert batch.shape == (9, 6) and np.allclose(batch, one, atol=1e-13)
    acc = dyn.forward_dynamics(robot, p, R, twist, batch)
    assert acc.shape == (9, 6) and np.allclose(acc, twist_dot, atol=1e-9)
    assert dyn.mass_matrix(robot, p, R).shape == (9, 6, 6)
    assert dyn.bias_forces(robot, p, R, twist).shape == (9, 6)


def test_mujoco_peer_holds_still_under_our_static_forces(robot):
    """The MuJoCo builder as a simulator (engineer B's closed-loop peer): our static leg
    forces at a workspace pose hold MuJoCo's platform there."""
    pose = np.r_[robot.home_position + [-0.01, 0.004, -0.015], 0.01, -0.1, 0.005]
    p, R = pose_to_matrix(pose)
    f = dyn.inverse_dynamics(robot, p, R, np.zeros(6), np.zeros(6))[0]
    mj = MujocoRobot(robot, timestep=5e-4)
    mj.set_state(p[0], R[0], np.zeros(6))
    import mujoco

    mujoco.mj_forward(mj.model, mj.data)
    for _ in range(400):  # 0.2 s
        mj.data.ctrl[:] = f
        mujoco.mj_step(mj.model, mj.data)
    p_mj, R_mj, twist = mj.platform_state()
    assert np.abs(p_mj - p[0]).max() < 2e-5  # the soft closure sags a few micrometres
    assert np.abs(twist).max() < 1e-3
    assert np.allclose(mj.leg_lengths(), np.linalg.norm(p_mj + robot.platform_points @ R_mj.T - robot.base_points,
                                                        axis=1), atol=2e-5)
