"""The closed loop with MuJoCo as the plant: an independent check of replay.simulate and the
benchmark peer (a MuJoCo plant stepped from Python with the same PID).

Test-only. The robot is engineer A's closed-chain MuJoCo model (tests/replay/mujoco_model.py);
every step reads the platform pose and the actuators' lengths and rates from MuJoCo, computes
the contact force (eq. 9) from the platform pose, runs the same force side of the controller
(replay.control.ForceLoop), takes the reference leg lengths from inverse kinematics of the
modified reference pose and their rates from the inverse Jacobian, applies the PID forces
(eq. 7) to the slide motors and the contact force to the platform, and calls mj_step. None of
replay.simulate's own plant, integrator or reference-leg shortcuts is used.
"""

from __future__ import annotations

import mujoco
import numpy as np

from replay.control import ControlSettings, ForceLoop
from replay.kinematics import inverse_jacobian, inverse_kinematics, pose_to_matrix
from replay.robot import Robot
from replay.scenario import Scenario
from replay.simulate import motion_reference
from tests.replay.mujoco_model import MujocoRobot


def mujoco_closed_loop(robot: Robot, settings: ControlSettings, scenario: Scenario, dt: float = 5e-4,
                       integrator: str = "RK4") -> dict:
    """Run `scenario` with MuJoCo as the plant at step dt. Returns time (N,), force (N,) and the
    platform's R (N, 3, 3)."""
    mj = MujocoRobot(robot, timestep=dt, integrator=integrator)
    m, d = mj.model, mj.data
    ref = motion_reference(robot, scenario, dt)
    p_ref, R_ref = pose_to_matrix(ref.pose)
    p0, R0 = p_ref[0], R_ref[0]
    mj.set_state(p0, R0, np.zeros(6))
    mujoco.mj_forward(m, d)
    static = mj.inverse_leg_forces(p0, R0, np.zeros(6), np.zeros(6))[0]
    mj.set_state(p0, R0, np.zeros(6))
    mujoco.mj_forward(m, d)
    pid = settings.pid
    sigma = static / pid.i
    surf = scenario.surface
    loop = ForceLoop(settings, scenario.control == "fuzzy", dt, surf.side * surf.z)
    s = surf.side
    force_ref = scenario.force_reference(ref.time)
    n_steps = len(ref.time)
    out_F = np.empty(n_steps)
    out_R = np.empty((n_steps, 3, 3))
    body = mj.platform_body
    for n in range(n_steps):
        p, R, _ = mj.platform_state()
        lengths = mj.leg_lengths()
        rates = mj.leg_rates()
        zc = p[2] + (R @ surf.point)[2]
        F = surf.stiffness * max(s * (zc - surf.z), 0.0)
        nxt = min(n + 1, n_steps - 1)  # the controller sets the reference for the end of the step
        delta, ddelta, _ = loop.step(F, s * zc, float(force_ref[n]), s * ref.pose[nxt, 2], s * ref.twist[nxt, 2])
        delta, ddelta = float(delta[0]), float(ddelta[0])
        pm = p_ref[nxt].copy()
        pm[2] += s * delta
        tw = ref.twist[nxt].copy()
        tw[2] += s * ddelta
        l_ref, _ = inverse_kinematics(robot, pm, R_ref[nxt])
        ldot_ref = inverse_jacobian(robot, pm, R_ref[nxt])[0] @ tw
        err = l_ref[0] - lengths
        d.ctrl[:] = pid.p * err + pid.d * (ldot_ref - rates) + pid.i * sigma
        sigma = sigma + dt * err
        # The contact force acts at the contact point; xfrc_applied is about the body's COM.
        f = np.array([0.0, 0.0, -s * F])
        point = p + R @ surf.point
        d.xfrc_applied[body, :3] = f
        d.xfrc_applied[body, 3:] = np.cross(point - d.xipos[body], f)
        out_F[n] = F
        out_R[n] = R
        mujoco.mj_step(m, d)
    return {"time": ref.time, "force": out_F, "R": out_R}
