"""The plant of the closed loop: the robot's task-space dynamics (replay.dynamics) driven by the
PID leg forces (eq. 7) and the contact wrench (eq. 9, replay.contact), advanced over one step.

Two integrators of the same equations, for B runs at once (p (B, 3) m, R (B, 3, 3), twist V
(B, 6), PID integrals sigma (B, 6) m s):

- `semi_implicit_step`, the product's: linearly implicit in the PID's P and D terms (the stiff
  part: the derivative term alone puts an eigenvalue near -1100 1/s on z), explicit in the
  rest (gravity, Coriolis, contact, the integral term), semi-implicit Euler on the pose. With
  A = M^-1 J^T: (I + dt A (D + dt P) J) dV = dt M^-1 (J^T f + w - c), f the PID at the end of
  the step. M, c and the implicit matrix K = W^-1 M^-1 are the caller's (refreshed every few
  steps: they change slowly with the pose); J, the PID and the contact are evaluated here.
- `rk4_step`, the fine-step reference: explicit RK4 with M and c of the robot model at every
  stage and the contact evaluated continuously.

Both take the reference legs (lengths, rates) at the start and end of the step and interpolate
linearly within it (the position servo is continuous; the controller above it samples).
"""

from __future__ import annotations

import numpy as np

from .contact import contact_wrench
from .control import PidGains, pid_forces
from .dynamics import forward_dynamics, mass_matrix
from .kinematics import cross, rotation_exp, skew
from .robot import Robot

#: A platform speed (m/s or rad/s) beyond this means the integration blew up.
MAX_SPEED = 100.0


class SimulationDiverged(RuntimeError):
    """The closed loop's state blew up (the step is too large for the integrator)."""


def leg_state(robot: Robot, p: np.ndarray, R: np.ndarray, V: np.ndarray):
    """The actual legs (eqs. 2-4) of B poses: lengths (B, 6) m, unit vectors u (B, 6, 3), the
    inverse Jacobian J (B, 6, 6) (rows [u, r x u], r = R b) and the leg rates J V (B, 6) m/s."""
    r = np.einsum("bij,kj->bki", R, robot.platform_points)
    legs = r + (p[:, None, :] - robot.base_points)
    length = np.sqrt(np.einsum("bki,bki->bk", legs, legs))
    u = legs / length[..., None]
    J = np.concatenate([u, cross(r, u)], axis=-1)
    return length, u, J, np.einsum("bij,bj->bi", J, V)


def implicit_matrix(robot: Robot, p: np.ndarray, R: np.ndarray, J: np.ndarray, dt: float, stiff: float,
                    implicit: bool = True) -> np.ndarray:
    """K = W^-1 M^-1 = (M + dt J^T stiff J)^-1, stiff = D + dt P: (B, 6, 6) for states p (B, 3),
    R (B, 3, 3) and inverse Jacobians J (B, 6, 6); M^-1 alone if not `implicit` (the explicit
    step, kept to show why the implicit terms are there)."""
    M = mass_matrix(robot, p, R)
    if implicit:
        M = M + dt * stiff * np.einsum("bki,bkj->bij", J, J)
    return np.linalg.inv(M)


def semi_implicit_step(robot: Robot, surface, pid: PidGains, K: np.ndarray, c: np.ndarray, p, R, V, sigma,
                       l_ref: np.ndarray, ldot_ref: np.ndarray, dt: float, implicit: bool = True, at_start=None):
    """One step of dt s towards the reference legs l_ref, ldot_ref (B, 6) at its end; K, c the
    implicit matrix (implicit_matrix, same dt) and bias forces (B, 6) held over it. `surface` is
    the contact surface of every run (replay.contact); `at_start`: (leg_state, contact_wrench) of
    this state if the caller has them. Returns (p, R, V, sigma)."""
    if at_start is None:
        at_start = leg_state(robot, p, R, V), contact_wrench(surface, p, R)
    (length, _, J, ldot), (F, w) = at_start
    err = l_ref - length
    if implicit:
        f = pid.p * err + pid.d * ldot_ref - (pid.d + dt * pid.p) * ldot + pid.i * sigma
    else:
        f = pid_forces(pid, err, ldot_ref - ldot, sigma)
    g = np.einsum("bki,bk->bi", J, f) - c + w
    V = V + np.einsum("bij,bj->bi", K, dt * g)
    return p + dt * V[:, :3], rotation_exp(dt * V[:, 3:]) @ R, V, sigma + dt * err


def rk4_step(robot: Robot, surface, pid: PidGains, p, R, V, sigma, start: tuple, end: tuple, dt: float):
    """One explicit RK4 step of the plant and the PID (the reference legs (lengths, rates) going
    linearly from `start` to `end` within it), M and c at every stage, the contact continuous. R
    is integrated as a matrix (R' = [w]x R) and re-orthonormalised after. Returns (p, R, V, sigma)."""

    def deriv(p, R, V, sigma, frac):
        l_ref = start[0] + frac * (end[0] - start[0])
        ldot_ref = start[1] + frac * (end[1] - start[1])
        length, _, J, ldot = leg_state(robot, p, R, V)
        err = l_ref - length
        _, w = contact_wrench(surface, p, R)
        Vd = forward_dynamics(robot, p, R, V, pid_forces(pid, err, ldot_ref - ldot, sigma), w)
        return V[:, :3], skew(V[:, 3:]) @ R, Vd, err

    k1 = deriv(p, R, V, sigma, 0.0)
    k2 = deriv(p + 0.5 * dt * k1[0], R + 0.5 * dt * k1[1], V + 0.5 * dt * k1[2], sigma + 0.5 * dt * k1[3], 0.5)
    k3 = deriv(p + 0.5 * dt * k2[0], R + 0.5 * dt * k2[1], V + 0.5 * dt * k2[2], sigma + 0.5 * dt * k2[3], 0.5)
    k4 = deriv(p + dt * k3[0], R + dt * k3[1], V + dt * k3[2], sigma + dt * k3[3], 1.0)
    out = [x + dt / 6.0 * (a + 2 * b + 2 * c + d) for x, a, b, c, d in zip((p, R, V, sigma), k1, k2, k3, k4)]
    U, _, Vt = np.linalg.svd(out[1])
    return out[0], U @ Vt, out[2], out[3]


def check_speed(V: np.ndarray, t: float, dt: float, how: str) -> None:
    """Raise SimulationDiverged if the twists (B, 6) are not finite or beyond MAX_SPEED."""
    if not (np.all(np.isfinite(V)) and np.abs(V).max() < MAX_SPEED):
        raise SimulationDiverged(f"the closed loop diverged at t = {t:.4g} s (step {dt:g} s, {how})")


def normal_mass(robot: Robot, surface, p: np.ndarray, R: np.ndarray) -> np.ndarray:
    """(B,) the platform's effective mass (kg) along the surface normal at its contact point:
    1 / (s^T M^-1 s), s = [n, offset x n] the contact's unit wrench."""
    offset = np.einsum("bij,bj->bi", R, np.broadcast_to(surface.point, (len(R), 3)))
    n = np.zeros((len(R), 3))
    n[:, 2] = 1.0
    s = np.concatenate([n, cross(offset, n)], axis=1)
    Minv = np.linalg.inv(mass_matrix(robot, p, R))
    return 1.0 / np.einsum("bi,bij,bj->b", s, Minv, s)
