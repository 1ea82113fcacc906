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
twist_dot (N, 6) in m/s, rad/s, m/s^2, rad/s^2; forces in N, moments in N m. The
`_one` functions at the end are one leg vector, M and c for one state on Python floats, for
the closed loop (replay.loop), where numpy's per-call cost on 6-element arrays dominates.
"""

from __future__ import annotations

import math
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


# --- one state in plain floats (the closed loop's legs and its refresh of M and c) ---------

def _leg_constants(robot: Robot) -> tuple:
    """The per-leg and platform constants bias_forces_one and mass_matrix_one need, as Python
    floats (cached on the robot object, which is frozen: its arrays do not change)."""
    cached = robot.__dict__.get("_bias_constants")
    if cached is None:
        legs = tuple(tuple(a) + tuple(b) + tuple(u) for a, b, u in zip(
            robot.base_points.tolist(), robot.platform_points.tolist(), robot.base_joint_axes.tolist()))
        cached = (legs, float(robot.cylinder_mass), float(robot.piston_mass), float(robot.cylinder_com),
                  float(robot.piston_com), float(robot.cylinder_inertia[0] + robot.piston_inertia[0]),
                  float(robot.cylinder_inertia[1] + robot.piston_inertia[1]), float(robot.platform_mass),
                  tuple(robot.platform_com.tolist()), tuple(np.asarray(robot.platform_inertia).ravel().tolist()),
                  tuple(robot.gravity.tolist()))
        object.__setattr__(robot, "_bias_constants", cached)
    return cached


def leg_vector_one(R: tuple, px: float, py: float, pz: float, ax: float, ay: float, az: float,
                   bx: float, by: float, bz: float) -> tuple[float, ...]:
    """One leg of one pose on floats (eq. 2): R the platform rotation, 9 floats row by row,
    p its position, a the leg's base joint, b its platform joint in the platform frame (m).
    Returns r = R b (3), the leg length q = |p + r - a| (m) and its unit vector n (3)."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = R
    rx = r00 * bx + r01 * by + r02 * bz
    ry = r10 * bx + r11 * by + r12 * bz
    rz = r20 * bx + r21 * by + r22 * bz
    lx, ly, lz = px + rx - ax, py + ry - ay, pz + rz - az
    q = math.sqrt(lx * lx + ly * ly + lz * lz)
    return rx, ry, rz, q, lx / q, ly / q, lz / q


def bias_forces_one(robot: Robot, p: np.ndarray, R: np.ndarray, twist: np.ndarray) -> np.ndarray:
    """(6,) c(X, t) for ONE state, p (3,), R (3, 3), twist (6,): `bias_forces` (the same
    virtual-work sum with t' = 0, term by term) on Python floats. bias_forces spends ~0.25 ms
    on ~100 numpy calls on 6-element arrays for one state; this does the ~700 multiply-adds
    directly, ~5 times faster (tests/replay/test_dynamics.py checks it against bias_forces)."""
    legs, m_c, m_p, c1, c2, i_perp, i_axial, m_t, com, inertia, (gx, gy, gz) = _leg_constants(robot)
    px, py, pz = (float(x) for x in np.ravel(p))
    R9 = tuple(float(x) for x in np.ravel(R))
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = R9
    vx, vy, vz, wx, wy, wz = (float(x) for x in np.ravel(twist))
    d_axial = i_axial - i_perp
    Q = [0.0] * 6
    for ax, ay, az, bx, by, bz, ux, uy, uz in legs:
        rx, ry, rz, q, nx, ny, nz = leg_vector_one(R9, px, py, pz, ax, ay, az, bx, by, bz)
        # velocity of the S-joint centre, leg rate, n'
        sx, sy, sz = vx + wy * rz - wz * ry, vy + wz * rx - wx * rz, vz + wx * ry - wy * rx
        qd = nx * sx + ny * sy + nz * sz
        ndx, ndy, ndz = (sx - qd * nx) / q, (sy - qd * ny) / q, (sz - qd * nz) / q
        # acceleration of the S-joint centre with t' = 0: w x (w x r)
        tx, ty, tz = wy * rz - wz * ry, wz * rx - wx * rz, wx * ry - wy * rx
        cx, cy, cz = wy * tz - wz * ty, wz * tx - wx * tz, wx * ty - wy * tx
        qdd = nx * cx + ny * cy + nz * cz + q * (ndx * ndx + ndy * ndy + ndz * ndz)
        nddx = (cx - qdd * nx - 2 * qd * ndx) / q
        nddy = (cy - qdd * ny - 2 * qd * ndy) / q
        nddz = (cz - qdd * nz - 2 * qd * ndz) / q
        # the U-joint's spin about the leg axis (leg_motion)
        c = ux * nx + uy * ny + uz * nz
        k = c / (1 - c * c)
        mx, my, mz = ny * ndz - nz * ndy, nz * ndx - nx * ndz, nx * ndy - ny * ndx
        mdx, mdy, mdz = ny * nddz - nz * nddy, nz * nddx - nx * nddz, nx * nddy - ny * nddx
        e, ed = ux * mx + uy * my + uz * mz, ux * mdx + uy * mdy + uz * mdz
        kd = (1 + c * c) / (1 - c * c) ** 2 * (ux * ndx + uy * ndy + uz * ndz)
        ke = k * e
        ox, oy, oz = mx + ke * nx, my + ke * ny, mz + ke * nz
        s = kd * e + k * ed
        odx, ody, odz = mdx + s * nx + ke * ndx, mdy + s * ny + ke * ndy, mdz + s * nz + ke * ndz
        # Newton-Euler inertial forces (mass (a - g), I w' + w x I w) of cylinder and piston
        fcx, fcy, fcz = m_c * (c1 * nddx - gx), m_c * (c1 * nddy - gy), m_c * (c1 * nddz - gz)
        fpx, fpy, fpz = (m_p * (cx - c2 * nddx - gx), m_p * (cy - c2 * nddy - gy), m_p * (cz - c2 * nddz - gz))
        h = d_axial * (nx * odx + ny * ody + nz * odz)
        Iax, Iay, Iaz = i_perp * odx + h * nx, i_perp * ody + h * ny, i_perp * odz + h * nz
        h = d_axial * (nx * ox + ny * oy + nz * oz)
        Iox, Ioy, Ioz = i_perp * ox + h * nx, i_perp * oy + h * ny, i_perp * oz + h * nz
        Tx, Ty, Tz = Iax + oy * Ioz - oz * Ioy, Iay + oz * Iox - ox * Ioz, Iaz + ox * Ioy - oy * Iox
        h = k * (nx * Tx + ny * Ty + nz * Tz)
        Tx, Ty, Tz = Tx + h * ux, Ty + h * uy, Tz + h * uz
        # mapped to a force at the S-joint centre (the transposed velocity maps)
        hc = nx * fcx + ny * fcy + nz * fcz
        hp = nx * fpx + ny * fpy + nz * fpz
        a, b = c1 / q, c2 / q
        fx = a * (fcx - hc * nx) + fpx - b * (fpx - hp * nx) + (Ty * nz - Tz * ny) / q
        fy = a * (fcy - hc * ny) + fpy - b * (fpy - hp * ny) + (Tz * nx - Tx * nz) / q
        fz = a * (fcz - hc * nz) + fpz - b * (fpz - hp * nz) + (Tx * ny - Ty * nx) / q
        Q[0] += fx
        Q[1] += fy
        Q[2] += fz
        Q[3] += ry * fz - rz * fy
        Q[4] += rz * fx - rx * fz
        Q[5] += rx * fy - ry * fx
    # the platform: m (a_com - g) at the COM, and w x (I w)
    bx, by, bz = com
    rcx = r00 * bx + r01 * by + r02 * bz
    rcy = r10 * bx + r11 * by + r12 * bz
    rcz = r20 * bx + r21 * by + r22 * bz
    tx, ty, tz = wy * rcz - wz * rcy, wz * rcx - wx * rcz, wx * rcy - wy * rcx
    fx = m_t * (wy * tz - wz * ty - gx)
    fy = m_t * (wz * tx - wx * tz - gy)
    fz = m_t * (wx * ty - wy * tx - gz)
    # I w in base axes: R I R^T w
    i00, i01, i02, i10, i11, i12, i20, i21, i22 = inertia
    bwx = r00 * wx + r10 * wy + r20 * wz
    bwy = r01 * wx + r11 * wy + r21 * wz
    bwz = r02 * wx + r12 * wy + r22 * wz
    jx, jy, jz = i00 * bwx + i01 * bwy + i02 * bwz, i10 * bwx + i11 * bwy + i12 * bwz, i20 * bwx + i21 * bwy + i22 * bwz
    Iwx = r00 * jx + r01 * jy + r02 * jz
    Iwy = r10 * jx + r11 * jy + r12 * jz
    Iwz = r20 * jx + r21 * jy + r22 * jz
    Q[0] += fx
    Q[1] += fy
    Q[2] += fz
    Q[3] += rcy * fz - rcz * fy + wy * Iwz - wz * Iwy
    Q[4] += rcz * fx - rcx * fz + wz * Iwx - wx * Iwz
    Q[5] += rcx * fy - rcy * fx + wx * Iwy - wy * Iwx
    return np.array(Q)


def mass_matrix_one(robot: Robot, p: np.ndarray, R: np.ndarray, jtj_weight: float = 0.0) -> list[list[float]]:
    """M(X) + jtj_weight J^T J (6 x 6, nested lists; J the inverse Jacobian, eq. 4) for ONE
    state, p (3,), R (3, 3): `mass_matrix` on floats (jtj_weight = 0), or, for the closed
    loop's implicit step, M + dt (D + dt P) J^T J at no extra cost (below: J's rows are s_n).

    With the leg's effective mass at its S-joint in mass_matrix's form,
    A = m_c (c1/q)^2 P + m_p (I - (2 c2/q - (c2/q)^2) P) + G^T I_leg G, P = I - n n^T and
    G = (I + k n u1^T)[n]x / q, the products simplify ([n]x n = 0, [n]x^T [n]x = P) to
    G^T I_leg G = (I_perp P + I_axial k^2 t t^T) / q^2 with t = u1 x n, so
    A = a0 I - alpha n n^T + beta t t^T, and S^T A S (S = [I, -[r]x]) is
    a0 S^T S - alpha s_n s_n^T + beta s_t s_t^T with s_v = [v, r x v]: three rank-one
    and one fixed-form update per leg instead of 3 x 3 and 6 x 6 matrix products
    (tests/replay/test_dynamics.py checks it against mass_matrix)."""
    legs, m_c, m_p, c1, c2, i_perp, i_axial, m_t, com, inertia, _ = _leg_constants(robot)
    px, py, pz = (float(x) for x in np.ravel(p))
    R9 = tuple(float(x) for x in np.ravel(R))
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = R9
    U = [0.0] * 21  # the upper triangle, row by row
    for ax, ay, az, bx, by, bz, ux, uy, uz in legs:
        rx, ry, rz, q, nx, ny, nz = leg_vector_one(R9, px, py, pz, ax, ay, az, bx, by, bz)
        c = ux * nx + uy * ny + uz * nz
        k = c / (1 - c * c)
        tx, ty, tz = uy * nz - uz * ny, uz * nx - ux * nz, ux * ny - uy * nx
        a, b = c1 / q, c2 / q
        alpha = m_c * a * a - m_p * (2 * b - b * b) + i_perp / (q * q)
        _add_leg(U, m_p + alpha, jtj_weight - alpha, i_axial * k * k / (q * q), (rx, ry, rz), (nx, ny, nz),
                 (tx, ty, tz))
    # the platform: m S_c^T S_c (S_c = [I, -[rc]x]) + the rotated inertia R I R^T
    bx, by, bz = com
    rc = (r00 * bx + r01 * by + r02 * bz, r10 * bx + r11 * by + r12 * bz, r20 * bx + r21 * by + r22 * bz)
    _add_leg(U, m_t, 0.0, 0.0, rc, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    Rm = ((r00, r01, r02), (r10, r11, r12), (r20, r21, r22))
    In = (inertia[0:3], inertia[3:6], inertia[6:9])
    RI = [[Rm[i][0] * In[0][j] + Rm[i][1] * In[1][j] + Rm[i][2] * In[2][j] for j in range(3)] for i in range(3)]
    for i, j, u in _ROT_BLOCK:
        U[u] += RI[i][0] * Rm[j][0] + RI[i][1] * Rm[j][1] + RI[i][2] * Rm[j][2]
    M = [[0.0] * 6 for _ in range(6)]
    for u, (i, j) in enumerate(_UPPER):
        M[i][j] = M[j][i] = U[u]
    return M


#: (i, j) of the upper triangle of a 6 x 6 matrix, row by row; the rotational block's entries.
_UPPER = tuple((i, j) for i in range(6) for j in range(i, 6))
_ROT_BLOCK = tuple((i - 3, j - 3, u) for u, (i, j) in enumerate(_UPPER) if i >= 3)


def _add_leg(U: list[float], a0: float, gn: float, gt: float, r: tuple, n: tuple, t: tuple) -> None:
    """U (upper triangle) += a0 S^T S + gn s_n s_n^T + gt s_t s_t^T, S = [I, -[r]x], s_v = [v, r x v]."""
    rx, ry, rz = r
    nx, ny, nz = n
    tx, ty, tz = t
    sn = (nx, ny, nz, ry * nz - rz * ny, rz * nx - rx * nz, rx * ny - ry * nx)
    st = (tx, ty, tz, ry * tz - rz * ty, rz * tx - rx * tz, rx * ty - ry * tx)
    # a0 S^T S = a0 [[I, -[r]x], [[r]x, |r|^2 I - r r^T]], upper triangle
    rr = rx * rx + ry * ry + rz * rz
    base = (1.0, 0.0, 0.0, 0.0, rz, -ry,
            1.0, 0.0, -rz, 0.0, rx,
            1.0, ry, -rx, 0.0,
            rr - rx * rx, -rx * ry, -rx * rz,
            rr - ry * ry, -ry * rz,
            rr - rz * rz)
    for u, (i, j) in enumerate(_UPPER):
        U[u] += a0 * base[u] + gn * sn[i] * sn[j] + gt * st[i] * st[j]
