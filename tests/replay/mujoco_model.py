"""The jawlab robot built in MuJoCo as a closed chain: the independent dynamics reference.

Test-only (MuJoCo is a test dependency). Each leg is a cylinder body at its base joint
with two hinges (the U-joint: first axis `robot.base_joint_axes[i]` fixed in the base,
second perpendicular to it and to the leg at home) and a piston body on a slide joint
along the leg, driven by a motor; the piston's tip is tied to the platform's S-joint
point by an `<equality><connect>` (a ball joint as a constraint). The platform is a free
body. The model is written at the home pose (MuJoCo computes the connect's second anchor
from the model's own pose), without contacts, damping, armature or joint limits.

Reading leg forces out of MuJoCo: `mj_inverse` gives qfrc_inverse, the total generalized
force the motion needs. It is NOT the leg forces at the slide joints: part of it is carried
by the closing constraints. With constraints disabled in the inverse call,

    qfrc_inverse = B f + J_eq^T lambda

where B picks the slide dofs (the motors) and J_eq is the connect constraints' Jacobian
(efc_J, dense); the 6 + 18 unknowns are solved from these 24 equations.

Use (engineer B's closed-loop peer, the benchmarks):

    mj = MujocoRobot(robot)                       # builds model and data
    mj.set_state(p, R, twist, twist_dot)          # one platform state -> consistent qpos/qvel/qacc
    f = mj.inverse_leg_forces(p, R, twist, twist_dot, wrench)   # (N, 6) via mj_inverse
    mj.data.ctrl[:] = forces; mujoco.mj_step(mj.model, mj.data) # closed-loop simulation
    p, R, twist = mj.platform_state(); mj.leg_lengths(); mj.leg_rates()
"""

from __future__ import annotations

import mujoco
import numpy as np

from replay.robot import Robot


def _fmt(values) -> str:
    return " ".join(f"{float(v):.17g}" for v in np.ravel(values))


def model_xml(robot: Robot, timestep: float = 5e-4, integrator: str = "RK4",
              solref: tuple[float, float] | None = None) -> str:
    """MJCF text of `robot` as a closed chain at its home pose (see the module docstring).

    `solref` sets the connect constraints' (timeconst, dampratio) for simulation; the
    default (2 timestep, 1) is the stiffest MuJoCo advises: holding the static leg forces
    at home, the closure then sags 2 um at a 0.5 ms step, where MuJoCo's own default
    (0.02, 1) sags 0.5 mm. The inverse-dynamics read-out does not depend on it.
    """
    if solref is None:
        solref = (2 * timestep, 1.0)
    home_lengths = robot.home_leg_lengths
    directions = robot.base_neutral_axes
    I_c = robot.platform_inertia
    eq_solref = f' solref="{_fmt(solref)}"' if solref is not None else ""
    legs, connects, motors = [], [], []
    for i in range(6):
        u1 = robot.base_joint_axes[i]
        u2 = np.cross(directions[i], u1)  # x = u1, y = u2, z = leg at home: right-handed
        q0 = home_lengths[i]
        legs.append(f"""
    <body name="cylinder{i}" pos="{_fmt(robot.base_points[i])}" xyaxes="{_fmt(u1)} {_fmt(u2)}">
      <joint name="u{i}a" type="hinge" axis="1 0 0"/>
      <joint name="u{i}b" type="hinge" axis="0 1 0"/>
      <inertial pos="0 0 {robot.cylinder_com:.17g}" mass="{robot.cylinder_mass:.17g}"
                diaginertia="{_fmt([robot.cylinder_inertia[0]] * 2 + [robot.cylinder_inertia[1]])}"/>
      <body name="piston{i}">
        <joint name="slide{i}" type="slide" axis="0 0 1"/>
        <inertial pos="0 0 {q0 - robot.piston_com:.17g}" mass="{robot.piston_mass:.17g}"
                  diaginertia="{_fmt([robot.piston_inertia[0]] * 2 + [robot.piston_inertia[1]])}"/>
        <site name="tip{i}" pos="0 0 {q0:.17g}"/>
      </body>
    </body>""")
        connects.append(f'    <connect name="S{i}" body1="piston{i}" body2="platform" anchor="0 0 {q0:.17g}"{eq_solref}/>')
        motors.append(f'    <motor name="leg{i}" joint="slide{i}" gear="1"/>')
    full_inertia = [I_c[0, 0], I_c[1, 1], I_c[2, 2], I_c[0, 1], I_c[0, 2], I_c[1, 2]]
    return f"""<mujoco model="{robot.name}">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{timestep:.17g}" gravity="{_fmt(robot.gravity)}" integrator="{integrator}" jacobian="dense"/>
  <worldbody>{''.join(legs)}
    <body name="platform" pos="{_fmt(robot.home_position)}">
      <freejoint name="platform"/>
      <inertial pos="{_fmt(robot.platform_com)}" mass="{robot.platform_mass:.17g}" fullinertia="{_fmt(full_inertia)}"/>
    </body>
  </worldbody>
  <equality>
{chr(10).join(connects)}
  </equality>
  <actuator>
{chr(10).join(motors)}
  </actuator>
</mujoco>
"""


def build_model(robot: Robot, **kwargs) -> mujoco.MjModel:
    """The compiled MuJoCo model of `robot` (keyword arguments as `model_xml`)."""
    return mujoco.MjModel.from_xml_string(model_xml(robot, **kwargs))


def _quat(R: np.ndarray) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R).ravel())
    return q


class MujocoRobot:
    """A MuJoCo model and data of `robot`, with the platform-state and leg-force read-outs."""

    def __init__(self, robot: Robot, **kwargs):
        self.robot = robot
        self.model = build_model(robot, **kwargs)
        self.data = mujoco.MjData(self.model)
        m = self.model
        jid = lambda name: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)  # noqa: E731
        self.slide_dofs = np.array([m.jnt_dofadr[jid(f"slide{i}")] for i in range(6)])
        self.slide_qpos = np.array([m.jnt_qposadr[jid(f"slide{i}")] for i in range(6)])
        self.leg_dofs = np.array(sorted({m.jnt_dofadr[jid(n)] for i in range(6) for n in (f"u{i}a", f"u{i}b", f"slide{i}")}))
        self.leg_qpos = np.array(sorted({m.jnt_qposadr[jid(n)] for i in range(6) for n in (f"u{i}a", f"u{i}b", f"slide{i}")}))
        free = jid("platform")
        self.free_dof = m.jnt_dofadr[free]
        self.free_qpos = m.jnt_qposadr[free]
        self.platform_body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "platform")
        self.piston_bodies = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"piston{i}") for i in range(6)]
        self.home_lengths = robot.home_leg_lengths
        assert m.nv == 24 and m.neq == 6 and len(self.leg_dofs) == 18

    # --- state ---------------------------------------------------------------------------------

    def _closure(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Connect-point residual (18,), its Jacobian (18, nv) and Jacobian-dot times qvel (18,).

        Needs positions and velocities computed (mj_forward)."""
        m, d = self.model, self.data
        res, jac, jdot = np.zeros(18), np.zeros((18, m.nv)), np.zeros(18)
        for i in range(6):
            anchor1, anchor2 = m.eq_data[i, 0:3], m.eq_data[i, 3:6]
            b1, b2 = m.eq_obj1id[i], m.eq_obj2id[i]
            x1 = d.xpos[b1] + d.xmat[b1].reshape(3, 3) @ anchor1
            x2 = d.xpos[b2] + d.xmat[b2].reshape(3, 3) @ anchor2
            res[3 * i:3 * i + 3] = x1 - x2
            j1, j2, jd1, jd2 = (np.zeros((3, m.nv)) for _ in range(4))
            mujoco.mj_jac(m, d, j1, None, x1, b1)
            mujoco.mj_jac(m, d, j2, None, x2, b2)
            mujoco.mj_jacDot(m, d, jd1, None, x1, b1)
            mujoco.mj_jacDot(m, d, jd2, None, x2, b2)
            jac[3 * i:3 * i + 3] = j1 - j2
            jdot[3 * i:3 * i + 3] = (jd1 - jd2) @ d.qvel
        return res, jac, jdot

    def set_state(self, p: np.ndarray, R: np.ndarray, twist: np.ndarray, twist_dot: np.ndarray | None = None,
                  tol: float = 1e-14) -> None:
        """Set qpos, qvel (and qacc) of the whole closed chain from one platform state.

        The platform's free joint takes p, R, and [v, R^T w] (MuJoCo's free joint has its
        angular velocity in the body frame); the legs' hinges and slides are solved from
        the closure constraints with MuJoCo's own Jacobians (Newton, warm-started from the
        current leg joint values), their rates and accelerations from J q' = 0 and
        J q'' + J' q' = 0."""
        m, d = self.model, self.data
        R = np.asarray(R).reshape(3, 3)
        d.qpos[self.free_qpos:self.free_qpos + 3] = p
        d.qpos[self.free_qpos + 3:self.free_qpos + 7] = _quat(R)
        d.qvel[:] = 0
        for _ in range(30):
            mujoco.mj_fwdPosition(m, d)
            res, jac, _ = self._closure()
            if np.max(np.abs(res)) < tol:
                break
            d.qpos[self.leg_qpos] -= np.linalg.solve(jac[:, self.leg_dofs], res)
        else:
            raise RuntimeError(f"MuJoCo closure did not converge (residual {np.max(np.abs(res)):.3g} m)")
        free = slice(self.free_dof, self.free_dof + 6)
        qvel_free = np.r_[twist[:3], R.T @ twist[3:]]
        d.qvel[free] = qvel_free
        d.qvel[self.leg_dofs] = np.linalg.solve(jac[:, self.leg_dofs], -jac[:, free] @ qvel_free)
        if twist_dot is not None:
            mujoco.mj_forward(m, d)
            _, jac, jdot = self._closure()
            qacc_free = np.r_[twist_dot[:3], R.T @ twist_dot[3:]]
            d.qacc[free] = qacc_free
            d.qacc[self.leg_dofs] = np.linalg.solve(jac[:, self.leg_dofs], -jac[:, free] @ qacc_free - jdot)

    def platform_state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """p (3,), R (3, 3), twist (6,) [v, w] in the base frame, from qpos and qvel."""
        d = self.data
        q = d.qpos[self.free_qpos:self.free_qpos + 7]
        R = np.zeros(9)
        mujoco.mju_quat2Mat(R, q[3:] / np.linalg.norm(q[3:]))
        R = R.reshape(3, 3)
        v = d.qvel[self.free_dof:self.free_dof + 6]
        return q[:3].copy(), R, np.r_[v[:3], R @ v[3:]]

    def leg_lengths(self) -> np.ndarray:
        """(6,) actuator lengths, m (slide positions plus the home lengths)."""
        return self.data.qpos[self.slide_qpos] + self.home_lengths

    def leg_rates(self) -> np.ndarray:
        """(6,) actuator rates, m/s."""
        return self.data.qvel[self.slide_dofs].copy()

    def full_mass_matrix(self) -> np.ndarray:
        """(nv, nv) MuJoCo's joint-space inertia at the current qpos (after mj_fwdPosition)."""
        full = np.zeros((self.model.nv, self.model.nv))
        try:
            mujoco.mj_fullM(self.model, self.data, full)  # MuJoCo >= 3.4 / 4.x
        except TypeError:
            mujoco.mj_fullM(self.model, full, self.data.qM)  # older signature
        return full

    # --- inverse dynamics ------------------------------------------------------------------------

    def _leg_forces_now(self, wrench: np.ndarray | None) -> np.ndarray:
        """Leg forces for the state in data (qpos, qvel, qacc), by mj_inverse and the 24x24 solve."""
        m, d = self.model, self.data
        qacc = d.qacc.copy()  # mj_forward overwrites it
        mujoco.mj_forward(m, d)  # constraints on: efc_J holds the 18 connect rows
        J_eq = np.array(d.efc_J).reshape(d.nefc, m.nv)
        flags = m.opt.disableflags
        m.opt.disableflags = flags | mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
        try:
            d.qacc[:] = qacc
            mujoco.mj_inverse(m, d)
            qfrc = d.qfrc_inverse.copy()
        finally:
            m.opt.disableflags = flags
        if wrench is not None:
            applied = np.zeros(m.nv)
            p = d.xpos[self.platform_body]  # the platform origin: the wrench's moment point
            mujoco.mj_applyFT(m, d, np.asarray(wrench[:3], float), np.asarray(wrench[3:], float),
                              p, self.platform_body, applied)
            qfrc = qfrc - applied
        B = np.zeros((m.nv, 6))
        B[self.slide_dofs, np.arange(6)] = 1.0
        A = np.hstack([B, J_eq.T])
        x = np.linalg.solve(A, qfrc)
        return x[:6]

    def inverse_leg_forces(self, p: np.ndarray, R: np.ndarray, twist: np.ndarray, twist_dot: np.ndarray,
                           wrench: np.ndarray | None = None) -> np.ndarray:
        """(N, 6) leg forces, N, along N platform states (arrays as replay.dynamics)."""
        p = np.reshape(p, (-1, 3))
        R = np.reshape(R, (-1, 3, 3))
        twist, twist_dot = np.reshape(twist, (-1, 6)), np.reshape(twist_dot, (-1, 6))
        wrench = None if wrench is None else np.broadcast_to(np.reshape(wrench, (-1, 6)), (len(p), 6))
        out = np.zeros((len(p), 6))
        for k in range(len(p)):
            self.set_state(p[k], R[k], twist[k], twist_dot[k])
            out[k] = self._leg_forces_now(None if wrench is None else wrench[k])
        return out
