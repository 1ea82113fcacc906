"""One run of the closed loop, stepped on plain Python floats (replay.simulate's default path).

The step is replay.simulate's linearly implicit step (its module docstring): the same
equations in the same order, written for one run. With one run the cost of the vectorised
step (simulate._run) is its ~50 numpy calls on 6-element arrays per step (~1 us each), not
arithmetic; the same step on floats is ~400 multiply-adds. Every `update_every` steps the
implicit matrix K = W^-1 M^-1 = (M + dt (D + dt P) J^T J)^-1 and c are refreshed on floats
too (replay.dynamics.mass_matrix_one, bias_forces_one, spd_inverse here): no BLAS call in
the loop, whose threads would spin on the shared machine's second core. The reference legs
and PID forces of the record are computed for all samples at once after the loop, from the
recorded filter offset. simulate(..., batched=True) runs the vectorised step instead;
tests/replay/test_simulate.py checks that both give the same run.

Inputs are those of replay.simulate._run for one run; returns the same record, one run:
p (S, 3), R (S, 3, 3), lengths, forces (S, 6), force, gain, offset (S,), force_limited,
stroke_limited, engaged (S,) bool.
"""

from __future__ import annotations

import math

import numpy as np

from .control import ControlSettings, ForceLoop, pid_forces
from .dynamics import bias_forces_one, inverse_dynamics, leg_vector_one, mass_matrix_one
from .kinematics import pose_to_matrix
from .robot import Robot

#: A platform speed (m/s or rad/s) beyond this means the integration blew up.
MAX_SPEED = 100.0


class SimulationDiverged(RuntimeError):
    """The closed loop's state blew up (the step is too large for the integrator)."""


def reference_leg_terms(robot: Robot, ref_pose: np.ndarray, ref_twist: np.ndarray) -> np.ndarray:
    """(S, 5, 6) the terms the modified reference legs are made of, for a reference (S, 6) pose
    and twist: the filter only shifts the reference along z by s d, so with v0 the leg vectors
    and pv0 the platform points' velocities of the unmodified reference,
    |v|^2 = |v0|^2 + 2 s d v0_z + d^2 and v.pv = v0.pv0 + s d pv0_z + s d' v0_z + d d'.
    Rows: |v0|^2, v0_z, 1, v0.pv0, pv0_z."""
    p_ref, R_ref = pose_to_matrix(ref_pose)
    r_ref = robot.platform_points @ np.swapaxes(R_ref, 1, 2)  # (S, 6, 3)
    v0 = p_ref[:, None, :] + r_ref - robot.base_points
    pv0 = ref_twist[:, None, :3] + np.cross(ref_twist[:, None, 3:], r_ref)
    return np.stack([np.sum(v0 * v0, axis=-1), v0[..., 2], np.ones(v0.shape[:2]), np.sum(v0 * pv0, axis=-1),
                     pv0[..., 2]], axis=1)


def reference_legs(Q: np.ndarray, sd: np.ndarray, sdd: np.ndarray, d: np.ndarray, dd: np.ndarray, lo: float,
                   hi: float) -> tuple[np.ndarray, np.ndarray]:
    """The modified reference legs (S, 6) lengths and rates, from reference_leg_terms Q (S, 5, 6)
    and the filter offset along the normal s d, s d' and d, d' (S,) (the loop's own arithmetic,
    so the same floats); lengths beyond [lo, hi] are clamped there with rate 0 (the safety layer)."""
    sd2, dd2, ddd = (2.0 * sd)[:, None], (d * d)[:, None], (d * dd)[:, None]
    l_ref = np.sqrt(Q[:, 0] + sd2 * Q[:, 1] + dd2)
    ldot_ref = (sdd[:, None] * Q[:, 1] + ddd + Q[:, 3] + 0.5 * sd2 * Q[:, 4]) / l_ref
    mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    out = np.abs(l_ref - mid) > half
    return np.where(out, np.clip(l_ref, lo, hi), l_ref), np.where(out, 0.0, ldot_ref)


def rotation_step(x: float, y: float, z: float) -> tuple[float, ...]:
    """The rotation matrix (9 floats, row-major) of the rotation vector (x, y, z), Rodrigues."""
    angle2 = x * x + y * y + z * z
    if angle2 < 1e-12:  # series of sin(a)/a and (1 - cos a)/a^2, exact to rounding here
        ka, kb = 1.0 - angle2 / 6.0, 0.5 - angle2 / 24.0
    else:
        angle = math.sqrt(angle2)
        ka, kb = math.sin(angle) / angle, (1.0 - math.cos(angle)) / angle2
    return (1.0 - kb * (y * y + z * z), kb * x * y - ka * z, kb * x * z + ka * y,
            kb * x * y + ka * z, 1.0 - kb * (x * x + z * z), kb * y * z - ka * x,
            kb * x * z - ka * y, kb * y * z + ka * x, 1.0 - kb * (x * x + y * y))


def spd_inverse(A: list[list[float]]) -> list[list[float]]:
    """The inverse of a symmetric positive definite matrix (nested lists), by Gauss-Jordan
    elimination without pivoting (the pivots of an SPD matrix are positive)."""
    n = len(A)
    M = [list(row) + [1.0 if i == j else 0.0 for j in range(n)] for i, row in enumerate(A)]
    for k in range(n):
        pivot = M[k]
        inv = 1.0 / pivot[k]
        pivot = M[k] = [x * inv for x in pivot]
        for i in range(n):
            if i != k:
                row = M[i]
                f = row[k]
                if f != 0.0:
                    M[i] = [x - f * y for x, y in zip(row, pivot)]
    return [row[n:] for row in M]


def run_one(robot: Robot, settings: ControlSettings, fuzzy: bool, side: float, surface_z: float,
            stiffness: float, point: np.ndarray, force_ref: np.ndarray, ref_pose: np.ndarray,
            ref_twist: np.ndarray, dt: float, update_every: int) -> dict:
    """One run: the contact surface (side, surface_z m, stiffness N/m, contact point (3,) m in the
    platform frame), the reference force (S,) N and motion (S, 6) pose and twist, step dt s."""
    S = len(ref_pose)
    pid, safety = settings.pid, settings.safety
    Pg, Ig, Dg = pid.p, pid.i, pid.d
    stiff = Dg + dt * Pg
    lo, hi = robot.stroke_min + safety.stroke_margin, robot.stroke_max - safety.stroke_margin
    mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    loop = ForceLoop(settings, fuzzy, dt, side * surface_z)
    legs_ab = [tuple(a) + tuple(b) for a, b in zip(robot.base_points.tolist(), robot.platform_points.tolist())]

    Q = reference_leg_terms(robot, ref_pose, ref_twist)  # (S, 5, 6)
    l0 = np.sqrt(Q[:, 0])
    l0_min, l0_max = l0.min(axis=1).tolist(), l0.max(axis=1).tolist()
    Q_rows = Q.reshape(S, 30).tolist()  # per step, the rows |v0|^2, v0_z, 1, v0.pv0, pv0_z of 6 legs each
    zeta_ref = (side * ref_pose[:, 2]).tolist()
    dzeta_ref = (side * ref_twist[:, 2]).tolist()
    fref = np.asarray(force_ref, dtype=float).tolist()
    cx, cy, cz = (float(v) for v in point)
    has_point = bool(cx or cy or cz)

    # Initial state: at rest on the reference's first pose, the PID integrators holding it.
    p0, R0 = pose_to_matrix(ref_pose[0])
    px, py, pz = p0[0].tolist()
    R = tuple(R0[0].ravel().tolist())
    V = [0.0] * 6
    sigma = ((inverse_dynamics(robot, p0, R0, np.zeros(6), np.zeros(6))[0] / Ig) if Ig > 0 else np.zeros(6)).tolist()
    d_now = dd_now = 0.0
    K = None  # the implicit matrix; c0..c5 the bias forces (refreshed on the first step)

    # Records, flat (one float list per quantity: cheap to append, cheap to turn into arrays).
    rec_p, rec_R, rec_len, rec_rate, rec_sigma = [], [], [], [], []
    rec_F, rec_G, rec_d, rec_dd, rec_held, rec_eng = [], [], [], [], [], []
    stroke_limited = [False] * S
    for n in range(S):
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = R
        vx, vy, vz, wx, wy, wz = V
        # Actual legs (eqs. 2-4): r = R b, u the unit leg vector, J row = [u, r x u]; with each
        # row its leg's length and rate.
        J = []
        for ax, ay, az, bx, by, bz in legs_ab:
            rx, ry, rz, L, ux, uy, uz = leg_vector_one(R, px, py, pz, ax, ay, az, bx, by, bz)
            qx, qy, qz = ry * uz - rz * uy, rz * ux - rx * uz, rx * uy - ry * ux
            J.append((ux, uy, uz, qx, qy, qz, L, ux * vx + uy * vy + uz * vz + qx * wx + qy * wy + qz * wz))
        rec_len.extend([row[6] for row in J])
        rec_rate.extend([row[7] for row in J])
        if has_point:
            ox = r00 * cx + r01 * cy + r02 * cz
            oy = r10 * cx + r11 * cy + r12 * cz
            zc = pz + r20 * cx + r21 * cy + r22 * cz
        else:
            zc = pz

        # Contact (eq. 9) and the force side of the controller, which sets the modified
        # reference for the end of the step (m = n + 1).
        m = n + 1 if n + 1 < S else n
        F = stiffness * max(side * (zc - surface_z), 0.0)
        d, dd, held = loop.step(F, side * zc, fref[n], zeta_ref[m], dzeta_ref[m])
        sd2, sdd, dd2, ddd = 2.0 * side * d, side * dd, d * d, d * dd
        Qm = Q_rows[m]
        refs = [(lr := math.sqrt(q0 + sd2 * q1 + dd2), (sdd * q1 + ddd + q3 + 0.5 * sd2 * q4) / lr)
                for q0, q1, q3, q4 in zip(Qm[0:6], Qm[6:12], Qm[18:24], Qm[24:30])]
        # A filter offset d moves each reference leg by at most |d| (|dl/dd| <= 1), so the
        # precomputed extremes of the unmodified legs tell when the exact check is needed.
        if l0_min[m] - abs(d) < lo or l0_max[m] + abs(d) > hi:
            if any(abs(lr - mid) > half for lr, _ in refs):
                refs = [(min(max(lr, lo), hi), 0.0) if abs(lr - mid) > half else (lr, ldr) for lr, ldr in refs]
                stroke_limited[m] = True

        # The record of sample n: the state at t_n and what the PID forces there are made of.
        # (The reference legs of sample n are recomputed after the loop from its d and d'.)
        rec_p.extend((px, py, pz))
        rec_R.extend(R)
        rec_sigma.extend(sigma)
        rec_F.append(F)
        rec_G.append(loop.gain)
        rec_d.append(d_now)
        rec_dd.append(dd_now)
        rec_held.append(held)
        rec_eng.append(loop.engaged)
        d_now, dd_now = loop.delta, loop.ddelta
        if n == S - 1:
            break

        # The linearly implicit step, the PID at the end of the step (replay.simulate).
        if n % update_every == 0:
            if not all(math.isfinite(x) and abs(x) < MAX_SPEED for x in V):
                raise SimulationDiverged(f"the closed loop diverged at t = {n * dt:.4g} s (step {dt:g} s, "
                                         f"semi-implicit)")
            # K = W^-1 M^-1 = (M + dt (D + dt P) J^T J)^-1 (simulate.implicit_matrix), on floats
            K = spd_inverse(mass_matrix_one(robot, (px, py, pz), R, dt * stiff))
            c0, c1, c2, c3, c4, c5 = bias_forces_one(robot, (px, py, pz), R, V).tolist()
        g0, g1, g2, g3, g4, g5 = -c0, -c1, -c2, -c3, -c4, -c5
        new_sigma = []
        for (ux, uy, uz, qx, qy, qz, L, ld), (lr, ldr), si in zip(J, refs, sigma):
            e = lr - L
            f = Pg * e + Dg * ldr - stiff * ld + Ig * si
            new_sigma.append(si + dt * e)
            g0 += ux * f
            g1 += uy * f
            g2 += uz * f
            g3 += qx * f
            g4 += qy * f
            g5 += qz * f
        sigma = new_sigma
        # The contact wrench on the platform: a force along z at the contact point.
        fz = -side * F
        g2 += fz
        if has_point:
            g3 += oy * fz
            g4 -= ox * fz
        g0, g1, g2, g3, g4, g5 = dt * g0, dt * g1, dt * g2, dt * g3, dt * g4, dt * g5
        V = [v + k0 * g0 + k1 * g1 + k2 * g2 + k3 * g3 + k4 * g4 + k5 * g5
             for v, (k0, k1, k2, k3, k4, k5) in zip(V, K)]
        px, py, pz = px + dt * V[0], py + dt * V[1], pz + dt * V[2]
        a00, a01, a02, a10, a11, a12, a20, a21, a22 = rotation_step(dt * V[3], dt * V[4], dt * V[5])
        R = (a00 * r00 + a01 * r10 + a02 * r20, a00 * r01 + a01 * r11 + a02 * r21, a00 * r02 + a01 * r12 + a02 * r22,
             a10 * r00 + a11 * r10 + a12 * r20, a10 * r01 + a11 * r11 + a12 * r21, a10 * r02 + a11 * r12 + a12 * r22,
             a20 * r00 + a21 * r10 + a22 * r20, a20 * r01 + a21 * r11 + a22 * r21, a20 * r02 + a21 * r12 + a22 * r22)

    lengths = np.array(rec_len).reshape(S, 6)
    offset, rate = np.array(rec_d), np.array(rec_dd)
    l_ref, ldot_ref = reference_legs(Q, side * offset, side * rate, offset, rate, lo, hi)
    forces = pid_forces(pid, l_ref - lengths, ldot_ref - np.array(rec_rate).reshape(S, 6),
                        np.array(rec_sigma).reshape(S, 6))
    return {"p": np.array(rec_p).reshape(S, 3), "R": np.array(rec_R).reshape(S, 3, 3), "lengths": lengths,
            "forces": forces, "force": np.array(rec_F), "gain": np.array(rec_G), "offset": offset,
            "force_limited": np.array(rec_held), "stroke_limited": np.array(stroke_limited),
            "engaged": np.array(rec_eng)}
