"""Robot benchmarks: inverse kinematics, forward kinematics, inverse dynamics.

Peers measured in the same run, timed in turn with ours (common.run_times_pair): the textbook
batched numpy IK (one matmul for the rotated platform points, norms, unit vectors: what anyone
would write; checked equal to ours first), scipy.optimize.root on the same equations (FK), and
MuJoCo's mj_inverse per sample (inverse dynamics; MuJoCo has no batched call).
"""

from __future__ import annotations

import statistics

import mujoco
import numpy as np
from scipy.optimize import root
from scipy.spatial.transform import Rotation

from replay.dynamics import inverse_dynamics
from replay.kinematics import forward_kinematics, inverse_kinematics, pose_to_matrix
from replay.robot import load_robot
from tests.bench.common import Row, rate_row, run_times, run_times_pair
from tests.replay.mujoco_model import MujocoRobot
from tests.replay.trajectories import chewing


def _workspace_poses(robot, n, seed=0):
    rng = np.random.default_rng(seed)
    lo, hi = robot.jaw_workspace_min, robot.jaw_workspace_max
    x = lo + (hi - lo) * rng.random((n, 6))
    x[:, :3] += robot.home_position
    return x


def bench(repeats: int) -> list[Row]:
    robot = load_robot()
    rows = []

    # Inverse kinematics, N = 100,000 poses.
    n = 100_000
    p, R = pose_to_matrix(_workspace_poses(robot, n))

    def ik_numpy():
        legs = p[:, None, :] + (R @ robot.platform_points.T).swapaxes(1, 2) - robot.base_points  # (N, 6, 3)
        q = np.linalg.norm(legs, axis=2)
        return q, legs / q[..., None]

    ours_ik, peer_ik = inverse_kinematics(robot, p, R), ik_numpy()
    if not all(np.abs(a - b).max() < 1e-12 for a, b in zip(ours_ik, peer_ik)):
        raise AssertionError("the peer's leg lengths or unit vectors differ from ours: not the same computation")
    rows.append(rate_row("inverse kinematics, N = 100,000 poses (lengths + unit vectors)",
                         lambda: inverse_kinematics(robot, p, R), n, "poses/s", repeats,
                         peer_fn=ik_numpy, peer_name="numpy batched matmul IK"))

    # Forward kinematics: one solve from home to a random workspace pose, and batched.
    poses = _workspace_poses(robot, 200, seed=1)
    lengths, _ = inverse_kinematics(robot, *pose_to_matrix(poses))
    iterations = forward_kinematics(robot, lengths).iterations

    def fk_each():
        for k in range(len(lengths)):
            forward_kinematics(robot, lengths[k])

    def residual(x, k):
        Rk = Rotation.from_rotvec(x[3:]).as_matrix()
        q, u = inverse_kinematics(robot, x[:3], Rk)
        return q[0] - lengths[k]

    def fk_scipy():
        for k in range(len(lengths)):
            sol = root(residual, np.r_[robot.home_position, 0, 0, 0], args=(k,), method="hybr", tol=1e-13)
            assert sol.success

    ours, peer = ([t / len(lengths) * 1e6 for t in times] for times in run_times_pair(fk_each, fk_scipy, repeats))
    rows.append(Row("forward kinematics, one solve from home (Newton on SE(3))", statistics.median(ours), "us/solve",
                    statistics.median(peer), "scipy root (hybr)", higher_is_better=False,
                    spread=(min(ours), max(ours)),
                    note=f"iterations to 1e-12 m: median {int(np.median(iterations))}, max {iterations.max()} "
                         f"over {len(lengths)} Table III poses"))
    big = np.tile(lengths, (50, 1))
    rows.append(rate_row("forward kinematics, batch of 10,000 solves", lambda: forward_kinematics(robot, big),
                         len(big), "solves/s", repeats))

    # Inverse dynamics along a chewing trajectory: ours vectorised, MuJoCo's mj_inverse per sample.
    t = np.arange(0, 20.0, 0.002)  # 10,000 samples
    _, p, R, twist, twist_dot = chewing(robot, t)
    mj = MujocoRobot(robot)
    mj.set_state(p[0], R[0], twist[0], twist_dot[0])
    m, d = mj.model, mj.data
    calls = 2_000

    def mj_inverse():  # constraints off, as in the leg-force read-out
        flags = m.opt.disableflags
        m.opt.disableflags = flags | mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
        for _ in range(calls):
            mujoco.mj_inverse(m, d)
        m.opt.disableflags = flags

    full = 200
    full_times = run_times(lambda: mj.inverse_leg_forces(p[:full], R[:full], twist[:full], twist_dot[:full]), 1)
    rows.append(rate_row("inverse dynamics, 10,000 samples of chewing (leg forces)",
                         lambda: inverse_dynamics(robot, p, R, twist, twist_dot), len(t), "samples/s", repeats,
                         peer_fn=mj_inverse, peer_count=calls, peer_name="MuJoCo mj_inverse",
                         note=f"MuJoCo's mj_inverse alone, per sample; reading the 6 leg forces out of it "
                              f"(closure state + 24x24 solve) runs at {full / min(full_times):.0f} samples/s"))
    return rows
