"""Dynamics of the 6-UPS robot by the principle of virtual work (paper eq. 6).

Bodies: the platform, and in every leg a cylinder that pivots with the base U-joint and
a piston that slides inside it (turning with it) and carries the platform S-joint. Each
has its mass and inertia. The U-joint lets the leg spin about its own axis only as its
two hinges impose: with first axis u1 (fixed in the base) and leg direction n, the leg's
angular velocity is  w_leg = m + s n,  m = n x n',  s = (u1.n)(u1.m) / (1 - (u1.n)^2).

In task space (twist t = [v, w] of the platform origin, base frame) the equations of motion are

    M(X) t' + c(X, t) = J^T f + wrench,     c = Coriolis/centrifugal + gravity terms,

with J the inverse Jacobian (eq. 4), f the six leg forces (positive extends the leg) and
`wrench` [force, moment about the platform origin] applied on the platform, base frame.
(The paper's eq. 6 puts everything on one side, M q'' + C q' + G + w + f = 0, with its own
signs for w and f.) `mass_matrix` is M, `bias_forces` is c; `inverse_dynamics` gives f,
`forward_dynamics` gives t'.
Every function is vectorised over N samples: p (N, 3) m, R (N, 3, 3), twist and
twist_dot (N, 6) in m/s, rad/s, m/s^2, rad/s^2; forces in N, moments in N m.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .kinematics import cross, inverse_jacobian, skew
from .robot import Robot


@dataclass(frozen=True)
class LegMotion:
    """Motion of the six legs, each (N, 6) or (N, 6, 3), base frame.

    r: platform joint offsets R b_i; lengths, rates, accels: q, q', q'' (m, m/s, m/s^2);
    n, n_dot, n_ddot: unit leg vector and its derivatives; joint_acc: acceleration of the
    S-joint centre; omega, omega_dot: angular velocity and acceleration of cylinder and piston.
    """

    r: np.ndarray
    lengths: np.ndarray
    rates: np.ndarray
    accels: np.ndarray
    n: np.ndarray
    n_dot: np.ndarray
    n_ddot: np.ndarray
    joint_acc: np.ndarray
    omega: np.ndarray
    omega_dot: np.ndarray
    spin_gain: np.ndarray  # k = c / (1 - c^2), c = u1.n: how much the U-joint makes the leg spin


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Dot product over the last axis, kept as a trailing axis of 1 (broadcasting)."""
    return (a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2])[..., None]


def _as_arrays(p, R, *vectors):
    p = np.reshape(np.asarray(p, dtype=float), (-1, 3))
    R = np.reshape(np.asarray(R, dtype=float), (-1, 3, 3))
    out = [np.broadcast_to(np.reshape(np.asarray(v, dtype=float), (-1, 6)), (len(p), 6)) for v in vectors]
    return p, R, out


def leg_motion(robot: Robot, p: np.ndarray, R: np.ndarray, twist: np.ndarray, twist_dot: np.ndarray) -> LegMotion:
    """Positions, velocities and accelerations of the legs for N platform states."""
    p, R, (twist, twist_dot) = _as_arrays(p, R, twist, twist_dot)
    v, w = twist[:, None, :3], twist[:, None, 3:]
    vd, wd = twist_dot[:, None, :3], twist_dot[:, None, 3:]
    r = np.einsum("nij,kj->nki", R, robot.platform_points)
    legs = p[:, None, :] + r - robot.base_points
    q = np.linalg.norm(legs, axis=-1)[..., None]
    n = legs / q
    vs = v + cross(w, r)  # velocity of the S-joint centre
    qd = _dot(n, vs)
    nd = (vs - qd * n) / q
    acc = vd + cross(wd, r) + cross(w, cross(w, r))
    qdd = _dot(n, acc) + q * _dot(nd, nd)
    ndd = (acc - qdd * n - 2 * qd * nd) / q
    # The U-joint's spin about the leg axis (module docstring) and its rate.
    u1 = robot.base_joint_axes
    c = _dot(u1, n)
    k = c / (1 - c**2)
    m = cross(n, nd)
    md = cross(n, ndd)
    e, ed = _dot(u1, m), _dot(u1, md)
    kd = (1 + c**2) / (1 - c**2) ** 2 * _dot(u1, nd)
    omega = m + k * e * n
    omega_dot = md + (kd * e + k * ed) * n + k * e * nd
    return LegMotion(r=r, lengths=q[..., 0], rates=qd[..., 0], accels=qdd[..., 0], n=n, n_dot=nd, n_ddot=ndd,
                     joint_acc=acc, omega=omega, omega_dot=omega_dot, spin_gain=k[..., 0])


def _leg_inertia_times(robot: Robot, n: np.ndarray, x: np.ndarray) -> np.ndarray:
    """(cylinder + piston) inertia about their COMs, world frame, times x: both bodies of revolution."""
    perp = robot.cylinder_inertia[0] + robot.piston_inertia[0]
    axial = robot.cylinder_inertia[1] + robot.piston_inertia[1]
    return perp * x + (axial - perp) * _dot(n, x) * n


def _wrench_on_twist(r: np.ndarray, force: np.ndarray, moment: np.ndarray | None = None) -> np.ndarray:
    """Generalized force [F, r x F (+ M)] of forces F acting at offsets r from the platform origin."""
    torque = cross(r, force) if moment is None else cross(r, force) + moment
    return np.concatenate([force, torque], axis=-1)


def _generalized_forces(robot: Robot, p: np.ndarray, R: np.ndarray, twist: np.ndarray,
                        twist_dot: np.ndarray) -> tuple[np.ndarray, LegMotion]:
    """(N, 6) M t' + c: the virtual-work sum over all bodies of J_k^T (inertial minus gravity
    forces), i.e. the generalized force the legs and the wrench must supply together; with
    the leg motion it used. Arrays already shaped (_as_arrays)."""
    g = robot.gravity
    legs = leg_motion(robot, p, R, twist, twist_dot)
    n, q = legs.n, legs.lengths[..., None]
    c1, c2 = robot.cylinder_com, robot.piston_com
    # Newton-Euler inertial forces of each body (mass * (a - g), I w' + w x I w).
    f_cyl = robot.cylinder_mass * (c1 * legs.n_ddot - g)
    f_pis = robot.piston_mass * (legs.joint_acc - c2 * legs.n_ddot - g)
    torque = _leg_inertia_times(robot, n, legs.omega_dot) + cross(legs.omega, _leg_inertia_times(robot, n, legs.omega))
    # Their virtual work mapped to a force at each S-joint centre: transposes of the
    # COM velocity maps (c1/q P, I - c2/q P) and of the angular one (I + k n u1^T)[n]x / q.
    def perp(x):
        return x - _dot(n, x) * n

    torque_eff = torque + legs.spin_gain[..., None] * _dot(n, torque) * robot.base_joint_axes
    f_joint = (c1 / q) * perp(f_cyl) + f_pis - (c2 / q) * perp(f_pis) + cross(torque_eff, n) / q
    Q = _wrench_on_twist(legs.r, f_joint).sum(axis=1)
    # The platform.
    w, wd = twist[:, 3:], twist_dot[:, 3:]
    rc = R @ robot.platform_com
    a_com = twist_dot[:, :3] + cross(wd, rc) + cross(w, cross(w, rc))
    Iw = R @ robot.platform_inertia @ np.transpose(R, (0, 2, 1))
    t_plat = np.einsum("nij,nj->ni", Iw, wd) + cross(w, np.einsum("nij,nj->ni", Iw, w))
    return Q + _wrench_on_twist(rc, robot.platform_mass * (a_com - g), t_plat), legs


def mass_matrix(robot: Robot, p: np.ndarray, R: np.ndarray) -> np.ndarray:
    """(N, 6, 6) task-space inertia M(X) for the twist [v, w]: symmetric positive definite."""
    p, R, _ = _as_arrays(p, R)
    N = len(p)
    r = np.einsum("nij,kj->nki", R, robot.platform_points)
    legs = p[:, None, :] + r - robot.base_points
    q = np.linalg.norm(legs, axis=-1)[..., None, None]
    n = legs / q[..., 0]
    nn = n[..., :, None] * n[..., None, :]
    P = np.eye(3) - nn
    c1, c2 = robot.cylinder_com, robot.piston_com
    # Effective 3x3 mass of each leg seen at its S-joint: A = sum_k Jk^T m_k Jk in S-joint velocity.
    A = robot.cylinder_mass * (c1 / q) ** 2 * P
    A = A + robot.piston_mass * (np.eye(3) - (2 * c2 / q - (c2 / q) ** 2) * P)
    c = np.einsum("ki,nki->nk", robot.base_joint_axes, n)[..., None, None]
    k = c / (1 - c**2)
    G = (np.eye(3) + k * n[..., :, None] * robot.base_joint_axes[None, :, None, :]) @ skew(n) / q
    perp = robot.cylinder_inertia[0] + robot.piston_inertia[0]
    axial = robot.cylinder_inertia[1] + robot.piston_inertia[1]
    I_leg = perp * np.eye(3) + (axial - perp) * nn
    A = A + np.swapaxes(G, -1, -2) @ I_leg @ G
    S = np.concatenate([np.broadcast_to(np.eye(3), (N, 6, 3, 3)), -skew(r)], axis=-1)  # v_S = S t
    M = np.einsum("nkai,nkab,nkbj->nij", S, A, S)
    # The platform.
    rc = R @ robot.platform_com
    X = skew(rc)
    m = robot.platform_mass
    Ic = R @ robot.platform_inertia @ np.transpose(R, (0, 2, 1))
    M[:, :3, :3] += m * np.eye(3)
    M[:, :3, 3:] += -m * X
    M[:, 3:, :3] += m * X
    M[:, 3:, 3:] += Ic - m * X @ X
    return M


def bias_forces(robot: Robot, p: np.ndarray, R: np.ndarray, twist: np.ndarray) -> np.ndarray:
    """(N, 6) c(X, t): Coriolis, centrifugal and gravity terms of the task-space equations."""
    p, R, (twist,) = _as_arrays(p, R, twist)
    return _generalized_forces(robot, p, R, twist, np.zeros_like(twist))[0]


def inverse_dynamics(robot: Robot, p: np.ndarray, R: np.ndarray, twist: np.ndarray, twist_dot: np.ndarray,
                     wrench: np.ndarray | None = None) -> np.ndarray:
    """(N, 6) leg forces, N (positive extends the leg), that move the platform along
    (p, R, twist, twist_dot) against gravity and the external `wrench` (N, 6) on it."""
    p, R, (twist, twist_dot) = _as_arrays(p, R, twist, twist_dot)
    Q, legs = _generalized_forces(robot, p, R, twist, twist_dot)
    if wrench is not None:
        Q = Q - np.broadcast_to(np.reshape(wrench, (-1, 6)), Q.shape)
    Jt = np.swapaxes(np.concatenate([legs.n, cross(legs.r, legs.n)], axis=-1), -1, -2)
    return np.linalg.solve(Jt, Q[..., None])[..., 0]


def forward_dynamics(robot: Robot, p: np.ndarray, R: np.ndarray, twist: np.ndarray, leg_forces: np.ndarray,
                     wrench: np.ndarray | None = None) -> np.ndarray:
    """(N, 6) twist_dot [v', w'] of the platform under (N, 6) leg forces and the external wrench."""
    p, R, (twist, leg_forces) = _as_arrays(p, R, twist, leg_forces)
    # J^T f: the leg forces' generalized force on the platform (J the inverse Jacobian, eq. 4)
    rhs = np.einsum("nji,nj->ni", inverse_jacobian(robot, p, R), leg_forces) - bias_forces(robot, p, R, twist)
    if wrench is not None:
        rhs = rhs + np.broadcast_to(np.reshape(wrench, (-1, 6)), rhs.shape)
    return np.linalg.solve(mass_matrix(robot, p, R), rhs[..., None])[..., 0]
