"""Kinematics of the 6-UPS robot: inverse kinematics (paper eqs. 1-3), the inverse
Jacobian (eq. 4) and its inverse (eq. 5), conditioning, forward kinematics.

Conventions (TEAM.md): a pose is (N, 6) [x, y, z, rx, ry, rz] in m and rad with
R = Rz(rz) Ry(ry) Rx(rx) (extrinsic x-y-z, scipy's Rotation.from_euler("xyz", ...)), mapping
platform-frame vectors into the base frame. A twist is (N, 6) [v, w]: velocity of the
platform origin and angular velocity, both in the base frame. The paper writes eq. 1
with R^T b_i for its own R; here R b_i is the platform point in base axes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from jawcore.errors import InputError
from jawcore.rigid import rotation_exp, skew  # noqa: F401 (re-exported: replay's modules take them from here)

from .robot import Robot


class ForwardKinematicsError(InputError):
    """Forward kinematics found no valid pose for the given leg lengths."""


# --- poses -------------------------------------------------------------------------------

def euler_to_matrix(angles: np.ndarray) -> np.ndarray:
    """(N, 3) extrinsic x-y-z angles [rx, ry, rz] (rad) -> (N, 3, 3) R = Rz(rz) Ry(ry) Rx(rx).

    scipy's Rotation.from_euler("xyz") (tests/replay/test_kinematics.py compares them), written out
    because importing scipy.spatial costs ~0.3 s of a `jawlab replay` meant to take under 1 s."""
    a, b, c = np.moveaxis(np.asarray(angles, dtype=float), -1, 0)
    ca, sa, cb, sb, cc, sc = np.cos(a), np.sin(a), np.cos(b), np.sin(b), np.cos(c), np.sin(c)
    return np.stack([np.stack([cb * cc, sa * sb * cc - ca * sc, ca * sb * cc + sa * sc], -1),
                     np.stack([cb * sc, sa * sb * sc + ca * cc, ca * sb * sc - sa * cc], -1),
                     np.stack([-sb, sa * cb, ca * cb], -1)], -2)


def matrix_to_euler(R: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotation matrices -> (N, 3) extrinsic x-y-z angles [rx, ry, rz] (rad), the inverse of
    euler_to_matrix with ry in [-90, 90] deg and rx, rz in (-180, 180] deg (scipy's as_euler("xyz")).
    At ry = +-90 deg (gimbal lock, far outside the robot's joint limits) rz is taken as 0."""
    R = np.asarray(R, dtype=float)
    cos_b = np.hypot(R[..., 0, 0], R[..., 1, 0])
    locked = cos_b < 1e-9
    b = np.arctan2(-R[..., 2, 0], cos_b)
    a = np.where(locked, np.arctan2(-R[..., 1, 2], R[..., 1, 1]), np.arctan2(R[..., 2, 1], R[..., 2, 2]))
    c = np.where(locked, 0.0, np.arctan2(R[..., 1, 0], R[..., 0, 0]))
    return np.stack([a, b, c], -1)


def euler_to_quaternion(angles: np.ndarray) -> np.ndarray:
    """(N, 3) extrinsic x-y-z angles (rad) -> (N, 4) unit quaternions [x, y, z, w] of the same rotation
    (q = q_z(rz) q_y(ry) q_x(rx); scipy's from_euler("xyz").as_quat() up to sign)."""
    half = 0.5 * np.asarray(angles, dtype=float)
    cr, sr = np.cos(half[..., 0]), np.sin(half[..., 0])
    cp, sp = np.cos(half[..., 1]), np.sin(half[..., 1])
    cy, sy = np.cos(half[..., 2]), np.sin(half[..., 2])
    return np.stack([sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy,
                     cr * cp * cy + sr * sp * sy], -1)


def pose_to_matrix(pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, 6) or (6,) pose vectors -> p (N, 3) m, R (N, 3, 3)."""
    pose = np.atleast_2d(np.asarray(pose, dtype=float))
    if pose.shape[-1] != 6:
        raise InputError(f"pose must have 6 columns [x, y, z, rx, ry, rz], got shape {pose.shape}")
    return pose[:, :3].copy(), euler_to_matrix(pose[:, 3:]).reshape(-1, 3, 3)


def matrix_to_pose(p: np.ndarray, R: np.ndarray) -> np.ndarray:
    """p (N, 3), R (N, 3, 3) -> (N, 6) pose vectors [x, y, z, rx, ry, rz]."""
    p = np.atleast_2d(p)
    return np.hstack([p, matrix_to_euler(np.reshape(R, (-1, 3, 3)))])


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b over the last axis (broadcasting); cheaper than np.cross for small arrays."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def euler_rate_matrix(angles: np.ndarray) -> np.ndarray:
    """(N, 3) extrinsic x-y-z angles -> (N, 3, 3) E with w = E @ [rx', ry', rz'] (base frame)."""
    b, c = angles[:, 1], angles[:, 2]
    # R = Rz(c) Ry(b) Rx(a): w = c' z + b' Rz(c) y + a' Rz(c) Ry(b) x
    ex = np.stack([np.cos(c) * np.cos(b), np.sin(c) * np.cos(b), -np.sin(b)], -1)
    ey = np.stack([-np.sin(c), np.cos(c), np.zeros_like(c)], -1)
    ez = np.broadcast_to([0.0, 0.0, 1.0], ex.shape)
    return np.stack([ex, ey, ez], -1)


def pose_rates_to_twist(pose: np.ndarray, pose_dot: np.ndarray,
                        pose_ddot: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray | None]:
    """Time derivatives of (N, 6) pose vectors -> twist (N, 6) and, with pose_ddot, twist_dot (N, 6).

    w = E(angles) angle_rates; w' = E angle_accel + E' angle_rates (base frame).
    """
    pose, pose_dot = np.atleast_2d(pose), np.atleast_2d(pose_dot)
    E = euler_rate_matrix(pose[:, 3:])
    rates = pose_dot[:, 3:]
    twist = np.hstack([pose_dot[:, :3], np.einsum("nij,nj->ni", E, rates)])
    if pose_ddot is None:
        return twist, None
    pose_ddot = np.atleast_2d(pose_ddot)
    b, c = pose[:, 4], pose[:, 5]
    bd, cd = rates[:, 1], rates[:, 2]
    # dE/dt column by column (ez is constant).
    dex = np.stack([-np.sin(c) * np.cos(b) * cd - np.cos(c) * np.sin(b) * bd,
                    np.cos(c) * np.cos(b) * cd - np.sin(c) * np.sin(b) * bd,
                    -np.cos(b) * bd], -1)
    dey = np.stack([-np.cos(c) * cd, -np.sin(c) * cd, np.zeros_like(c)], -1)
    dE = np.stack([dex, dey, np.zeros_like(dex)], -1)
    wdot = np.einsum("nij,nj->ni", E, pose_ddot[:, 3:]) + np.einsum("nij,nj->ni", dE, rates)
    return twist, np.hstack([pose_ddot[:, :3], wdot])


# --- inverse kinematics (eqs. 1-3) ------------------------------------------------------------

def leg_vectors(base_points: np.ndarray, platform_points: np.ndarray, p: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Vectors from K base points to K platform points for N poses (eq. 1): p + R b_k - a_k.

    base_points (K, 3) in the base frame, platform_points (K, 3) in the platform frame,
    p (N, 3), R (N, 3, 3) -> (N, K, 3), same units as the inputs (m). Muscles reuse this
    with origins on the skull and insertions on the mandible.
    """
    p = np.reshape(p, (-1, 3))
    R = np.reshape(R, (-1, 3, 3))
    return p[:, None, :] + np.einsum("nij,kj->nki", R, platform_points) - base_points[None]


def leg_lengths(base_points: np.ndarray, platform_points: np.ndarray, p: np.ndarray, R: np.ndarray) -> np.ndarray:
    """(N, K) distances between K base and K platform points for N poses (eq. 2), m."""
    return np.linalg.norm(leg_vectors(base_points, platform_points, p, R), axis=-1)


def inverse_kinematics(robot: Robot, p: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Actuator lengths (N, 6) m and unit vectors along the legs, base to platform, (N, 6, 3) (eqs. 2-3)."""
    legs = leg_vectors(robot.base_points, robot.platform_points, p, R)
    lengths = np.linalg.norm(legs, axis=-1)
    return lengths, legs / lengths[..., None]


# --- velocities (eqs. 4-5) --------------------------------------------------------------------

def inverse_jacobian(robot: Robot, p: np.ndarray, R: np.ndarray) -> np.ndarray:
    """(N, 6, 6) J with leg rates = J @ twist (eq. 4); row i is [u_i, (R b_i) x u_i].

    The first three columns are dimensionless, the last three in m/rad.
    """
    _, u = inverse_kinematics(robot, p, R)
    r = np.einsum("nij,kj->nki", np.reshape(R, (-1, 3, 3)), robot.platform_points)
    return np.concatenate([u, cross(r, u)], axis=-1)


def leg_rates(robot: Robot, p: np.ndarray, R: np.ndarray, twist: np.ndarray) -> np.ndarray:
    """(N, 6) actuator rates, m/s, from the (N, 6) platform twist (eq. 4)."""
    return np.einsum("nij,nj->ni", inverse_jacobian(robot, p, R), np.reshape(twist, (-1, 6)))


def platform_twist(robot: Robot, p: np.ndarray, R: np.ndarray, rates: np.ndarray) -> np.ndarray:
    """(N, 6) platform twist from (N, 6) actuator rates, m/s (eq. 5: J^-1 q')."""
    J = inverse_jacobian(robot, p, R)
    return np.linalg.solve(J, np.reshape(rates, (-1, 6))[..., None])[..., 0]


def condition_number(robot: Robot, p: np.ndarray, R: np.ndarray) -> np.ndarray:
    """(N,) 2-norm condition number of J with its rotational columns divided by the
    robot's characteristic length (so all columns are m/m); inf at a singularity."""
    J = inverse_jacobian(robot, p, R)
    J[..., 3:] /= robot.characteristic_length
    s = np.linalg.svd(J, compute_uv=False)
    with np.errstate(divide="ignore"):
        return np.where(s[..., -1] > 0, s[..., 0] / s[..., -1], np.inf)


# --- forward kinematics -------------------------------------------------------------------------

@dataclass(frozen=True)
class ForwardKinematics:
    """The solution of forward kinematics: p (N, 3), R (N, 3, 3), pose (N, 6),
    iterations (N,) Newton steps taken, residual (N,) max |leg length error|, m."""

    p: np.ndarray
    R: np.ndarray
    iterations: np.ndarray
    residual: np.ndarray

    @property
    def pose(self) -> np.ndarray:
        return matrix_to_pose(self.p, self.R)


def forward_kinematics(robot: Robot, lengths: np.ndarray, guess: np.ndarray | None = None,
                       tol: float = 1e-12, max_iter: int = 25) -> ForwardKinematics:
    """Platform poses from (N, 6) actuator lengths (m) by Newton's method on SE(3).

    Each step solves J dx = L - q(pose) for a twist-like increment dx = [dp, dtheta]
    (base frame) and updates p += dp, R = exp(dtheta) R. `guess` is an (N, 6) or (6,)
    pose vector to start from (default: home); Newton converges quadratically from a
    nearby pose. Stops when every max |leg length error| <= tol (m).

    Raises ForwardKinematicsError (an InputError) naming the sample if the lengths are
    not finite and positive, if Newton does not converge within max_iter steps, or if
    it converges to the other assembly mode (platform at or below the base plane, or
    upside down): it never returns a pose whose leg lengths do not match.
    """
    L = np.atleast_2d(np.asarray(lengths, dtype=float))
    if L.shape[-1] != 6:
        raise InputError(f"forward kinematics needs 6 leg lengths per sample, got shape {L.shape}")
    n = L.shape[0]
    bad = np.flatnonzero(~np.all(np.isfinite(L) & (L > 0), axis=1))
    if bad.size:
        raise ForwardKinematicsError(f"leg lengths of sample {bad[0]} are not finite positive numbers: {L[bad[0]]}"
                                     + (f" (and {bad.size - 1} more samples)" if bad.size > 1 else ""))
    if guess is None:
        p = np.tile(robot.home_position, (n, 1))
        R = np.tile(np.eye(3), (n, 1, 1))
    else:
        p, R = pose_to_matrix(np.broadcast_to(guess, (n, 6)))
    iterations = np.zeros(n, dtype=int)
    residual = np.full(n, np.inf)
    # Work on the unconverged samples only (compacted), writing each back when it converges.
    active, pa, Ra, La = np.arange(n), p.copy(), R.copy(), L
    for step in range(max_iter + 1):
        r = np.einsum("nij,kj->nki", Ra, robot.platform_points)
        legs = pa[:, None, :] + r - robot.base_points
        q = np.sqrt(np.einsum("nki,nki->nk", legs, legs))
        err = La - q
        res = np.max(np.abs(err), axis=1)
        residual[active] = res
        done = res <= tol
        if done.any():
            p[active[done]], R[active[done]], iterations[active[done]] = pa[done], Ra[done], step
            keep = ~done
            active, pa, Ra, La, err, r, legs, q = (a[keep] for a in (active, pa, Ra, La, err, r, legs, q))
        if active.size == 0 or step == max_iter:
            break
        u = legs / q[..., None]
        J = np.concatenate([u, cross(r, u)], axis=-1)
        with np.errstate(all="ignore"):
            try:
                dx = np.linalg.solve(J, err[..., None])[..., 0]
            except np.linalg.LinAlgError:
                dx = np.full_like(err, np.nan)
        # A step of more than a leg length is divergence, not convergence from nearby.
        sane = np.all(np.isfinite(dx), axis=1) & (np.linalg.norm(dx[:, :3], axis=1) < 1.0)
        if not np.all(sane):
            i = active[np.flatnonzero(~sane)[0]]
            raise ForwardKinematicsError(
                f"forward kinematics diverged at sample {i} (singular Jacobian or lengths {L[i]} m "
                f"out of reach of this robot)")
        pa = pa + dx[:, :3]
        Ra = rotation_exp(dx[:, 3:]) @ Ra
    if active.size:
        i = active[0]
        raise ForwardKinematicsError(
            f"forward kinematics did not converge for {active.size} of {n} samples within {max_iter} "
            f"iterations (sample {i}: residual {residual[i]:.3g} m, lengths {np.round(L[i], 6)} m); "
            f"the lengths are infeasible or the guess too far")
    flipped = np.flatnonzero((p[:, 2] <= 0) | (R[:, 2, 2] <= 0))
    if flipped.size:
        i = flipped[0]
        raise ForwardKinematicsError(
            f"forward kinematics reached the wrong assembly mode at sample {i} (platform height "
            f"{p[i, 2]:.4f} m, platform z-axis z-component {R[i, 2, 2]:.3f}); the lengths are not "
            f"reachable in the working mode")
    return ForwardKinematics(p=p, R=R, iterations=iterations, residual=residual)
