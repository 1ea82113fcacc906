"""The closed loop (paper Figs. 3-5): robot dynamics, PID on the legs, impedance filter,
fuzzy-tuned gain, contact with the environment, safety layer.

Plant: the task-space equations of replay.dynamics, M(X) t' + c(X, t) = J^T f + w, with f
the PID leg forces (eq. 7) and w the contact wrench (eq. 9) on the platform.

Time step. The PID is stiff on this light platform: the derivative term alone puts an
eigenvalue of M^-1 J^T D J near -1100 1/s on the z axis (more on the rotations), so an
explicit step goes unstable near 1 ms (DESIGN.md). The step here is *linearly implicit*
in the P and D terms, the stiff part, and explicit in the rest (gravity, Coriolis, contact,
the integral term): with A = M^-1 J^T,

    (I + dt A (D + dt P) J) dV = dt (M^-1 (J^T f + w - c) - dt P A J V),   V += dV,

then p += dt v, R = exp(dt w) R (semi-implicit Euler). It is stable for any dt the rest
of the loop allows and first-order accurate. The PID is evaluated at the end of the step
against the reference for the end of the step (no one-step lag). M and c are the robot
model's own (replay.dynamics); they change slowly with the pose, so they (and the implicit
matrix W) are refreshed every `dynamics_update_steps` steps; J, the PID forces and the
contact are evaluated every step. The step, 2 ms, is the largest whose force trace stays
within 1 % of the reference force of explicit RK4 at 0.25 ms on the 10 N and the 5 N
scenarios; the measurements behind that choice are in data/control.toml ([simulation]) and
the test in tests/replay/test_simulate.py. Explicit stepping diverges at 2 ms, RK4 at 3 ms.

Two implementations of that step. The default steps each run on Python floats
(replay.loop.run_one: ~400 multiply-adds a step, M + dt (D + dt P) J^T J and c refreshed with
replay.dynamics' one-state functions), because with one run the cost of numpy is its ~50
calls on 6-element arrays per step, not arithmetic. `batched=True` runs `_run` below, the
same step vectorised over B runs in numpy (one call per operation for all runs); it is
kept as the independent check of the float path (the test compares them) and carries the
"rk4" and "explicit" integrators. Runs given together (variants of one scenario) share the
robot, the controller, the time step and the duration.

Safety layer (results say when it acted):
- contact force: from first contact the surface height is known and its stiffness is
  estimated as the secant F / penetration; the modified reference may not go deeper than
  where that estimate reaches guard_fraction * max_contact_force (controller.force_guard_depth),
  and the gain G may not grow while it is held there (anti-windup);
- strokes: reference leg lengths are clamped stroke_margin inside the stroke limits.
"""

from __future__ import annotations

import time as _time
from dataclasses import dataclass, field

import numpy as np

from jawcore.errors import InputError

from .control import ControlSettings, ForceLoop, pid_forces
from .dynamics import bias_forces, inverse_dynamics, mass_matrix
from .kinematics import matrix_to_pose, pose_rates_to_twist, pose_to_matrix, skew
from .limits import require_within_limits
from .loop import MAX_SPEED, SimulationDiverged, reference_leg_terms, rotation_step, run_one
from .robot import Robot
from .scenario import Scenario, contact_metrics, force_metrics, short_closings

__all__ = ["MAX_SPEED", "Reference", "RunResult", "SimulationDiverged", "motion_reference", "simulate",
           "trajectory_reference"]


@dataclass(frozen=True)
class Reference:
    """A sampled reference motion: time (S,) s, pose (S, 6) and twist (S, 6) (SI, base frame)."""

    time: np.ndarray
    pose: np.ndarray
    twist: np.ndarray


@dataclass
class RunResult:
    """One run, sampled every step (S samples; sample n is the state at time[n] and the
    control applied from it).

    pose, pose_ref, pose_mod: (S, 6) actual, reference and modified reference (after the
    impedance filter) platform poses; leg_lengths, leg_forces (S, 6) m, N; force,
    force_ref (S,) N; gain (S,) the filter gain G; offset (S,) m the filter output d.
    force_limited / stroke_limited: the safety layer held the force / clamped a stroke;
    force_limited_s, stroke_limited_s: for how long (s). metrics: force_metrics, contact_metrics, plus
    sim_seconds, wall_seconds (of the whole batch when runs share one loop), time_step_s,
    the limits and the extreme leg lengths.
    """

    scenario: str
    time: np.ndarray
    pose: np.ndarray
    pose_ref: np.ndarray
    pose_mod: np.ndarray
    leg_lengths: np.ndarray
    leg_forces: np.ndarray
    force: np.ndarray
    force_ref: np.ndarray
    gain: np.ndarray
    offset: np.ndarray
    force_limited: bool
    stroke_limited: bool
    force_limited_s: float
    stroke_limited_s: float
    force_limited_steps: np.ndarray  # (S,) bool: the force guard held the reference at this step
    stroke_limited_steps: np.ndarray  # (S,) bool: a reference stroke was clamped
    engaged: np.ndarray  # (S,) bool: the reference was closed onto the surface, the force controlled
    metrics: dict = field(default_factory=dict)


# --- setting a run up -------------------------------------------------------------------------

def motion_reference(robot: Robot, scenario: Scenario, dt: float) -> Reference:
    """The scenario's own reference motion sampled every dt over its duration; InputError if it
    leaves the robot's stroke or joint-angle limits anywhere."""
    if scenario.reference is None:
        raise InputError(f"{scenario.source}: no [reference] motion and no trajectory given")
    n = int(round(scenario.duration / dt)) + 1
    t = np.arange(n) * dt
    z, dz = scenario.reference.z(t)
    pose = np.zeros((n, 6))
    pose[:, :2] = robot.home_position[:2]
    pose[:, 2] = z
    twist = np.zeros((n, 6))
    twist[:, 2] = dz
    p, R = pose_to_matrix(pose)
    require_within_limits(robot, p, R, f"{scenario.source}: the [reference] motion (samples every {dt:g} s)")
    return Reference(t, pose, twist)


def trajectory_reference(robot: Robot, time_s: np.ndarray, pose: np.ndarray, dt: float,
                         source: str = "trajectory") -> Reference:
    """A jaw pose trajectory replayed around the robot's home pose, resampled every dt.

    time_s (N,) s increasing; pose (N, 6) [x, y, z, rx, ry, rz] m and rad relative to the
    rest pose (the robot's home). Interpolated by cubic spline (its derivative gives the
    twist). Raises InputError naming `source` if it is not finite, not increasing, or out
    of reach of the legs.
    """
    from scipy.interpolate import CubicSpline

    time_s = np.asarray(time_s, dtype=float)
    pose = np.asarray(pose, dtype=float)
    if len(time_s) < 4:
        raise InputError(f"{source}: needs at least 4 samples, got {len(time_s)}")
    if not (np.all(np.isfinite(time_s)) and np.all(np.isfinite(pose))):
        bad = np.flatnonzero(~(np.isfinite(time_s) & np.all(np.isfinite(pose), axis=1)))
        raise InputError(f"{source}: {bad.size} samples contain NaN or inf (first at row {bad[0]})")
    if np.any(np.diff(time_s) <= 0):
        raise InputError(f"{source}: time_s must be strictly increasing")
    rows = pose.copy()
    rows[:, :3] += robot.home_position
    p_rows, R_rows = pose_to_matrix(rows)
    require_within_limits(robot, p_rows, R_rows, f"{source} (samples are its rows)")
    t = time_s[0] + np.arange(int(np.floor((time_s[-1] - time_s[0]) / dt + 1e-9)) + 1) * dt
    spline = CubicSpline(time_s, pose, axis=0)
    sampled = spline(t)
    sampled[:, :3] += robot.home_position
    p, R = pose_to_matrix(sampled)
    require_within_limits(robot, p, R, f"{source} (between its rows, resampled every {dt:g} s)")
    twist, _ = pose_rates_to_twist(sampled, spline(t, 1))
    return Reference(t - t[0], sampled, twist)


@dataclass
class _Batch:
    """Per-run constants of a batch, arrays over runs (B,)."""

    fuzzy: np.ndarray
    side: np.ndarray
    surface_z: np.ndarray
    stiffness: np.ndarray
    point: np.ndarray  # (B, 3)
    force_ref: np.ndarray  # (B, S)


def _batch(scenarios: list[Scenario], time: np.ndarray) -> _Batch:
    for s in scenarios:
        if s.surface is None:
            raise InputError(f"{s.source}: contact.surface_z_m is missing (and no trajectory workspace gives it)")
    return _Batch(
        fuzzy=np.array([s.control == "fuzzy" for s in scenarios]),
        side=np.array([float(s.surface.side) for s in scenarios]),
        surface_z=np.array([s.surface.z for s in scenarios]),
        stiffness=np.array([s.surface.stiffness for s in scenarios]),
        point=np.array([s.surface.point for s in scenarios], dtype=float),
        force_ref=np.stack([s.force_reference(time) for s in scenarios]),
    )


def _check(settings: ControlSettings, scenarios: list[Scenario]) -> None:
    guard = settings.safety.guard_force
    for s in scenarios:
        if s.force_ref >= guard:
            raise InputError(f"{s.source}: force.reference_n {s.force_ref:g} N is not below the safety layer's "
                             f"guard ({settings.safety.guard_fraction:g} x {settings.safety.max_contact_force:g} N "
                             f"in {settings.source})")
    if settings.pid.p <= 0:
        raise InputError(f"{settings.source}: pid.p_n_per_m must be positive")


# --- the loop -----------------------------------------------------------------------------------

def simulate(robot: Robot, settings: ControlSettings, scenarios: Scenario | list[Scenario],
             references: Reference | list[Reference] | None = None, dt: float | None = None,
             dynamics_update_steps: int | None = None, integrator: str = "semi-implicit",
             batched: bool = False) -> list[RunResult]:
    """Run B scenarios (same duration and step) in the closed loop.

    references: one per scenario (default: each scenario's own motion); dt: the step (default
    the scenario's, else the controller file's); integrator: "semi-implicit" (the fast
    step, module docstring) or "rk4" (explicit RK4 with M and c at every stage: the
    fine-step reference) or "explicit" (the same step without the implicit terms, to show
    why they are there); batched: the semi-implicit step vectorised over the runs in numpy
    instead of each run on floats (replay.loop; the same step, kept as its check). Returns
    one RunResult per scenario; raises SimulationDiverged if the state blows up.
    """
    if isinstance(scenarios, Scenario):
        scenarios = [scenarios]
    if dt is None:
        dt = scenarios[0].time_step or settings.time_step
    if dynamics_update_steps is None:
        dynamics_update_steps = settings.dynamics_update_steps
    if references is None:
        references = [motion_reference(robot, s, dt) for s in scenarios]
    elif isinstance(references, Reference):
        references = [references]
    if len({len(r.time) for r in references}) != 1:
        raise ValueError("runs batched together must have the same number of steps")
    _check(settings, scenarios)
    wall0 = _time.perf_counter()
    time = references[0].time
    batch = _batch(scenarios, time)
    if integrator == "semi-implicit" and not batched:
        runs = [run_one(robot, settings, bool(batch.fuzzy[b]), float(batch.side[b]), float(batch.surface_z[b]),
                        float(batch.stiffness[b]), batch.point[b], batch.force_ref[b], references[b].pose,
                        references[b].twist, dt, dynamics_update_steps) for b in range(len(references))]
        rec = {k: np.stack([r[k] for r in runs]) for k in runs[0]}
    elif integrator == "semi-implicit":
        rec = _run(robot, settings, batch, references, dt, dynamics_update_steps, rk4=False)
    elif integrator == "rk4":
        rec = _run(robot, settings, batch, references, dt, 1, rk4=True)
    elif integrator == "explicit":
        rec = _run(robot, settings, batch, references, dt, dynamics_update_steps, rk4=False, explicit=True)
    else:
        raise ValueError(f"unknown integrator {integrator!r}")
    wall = _time.perf_counter() - wall0
    pose_mod = np.stack([r.pose for r in references])
    pose_mod[:, :, 2] += batch.side[:, None] * rec["offset"]  # the filter shifts z along the normal
    out = []
    for b, s in enumerate(scenarios):
        m = force_metrics(time, rec["force"][b], batch.force_ref[b], s.transient, s.final_window)
        m.update(contact_metrics(time, rec["force"][b], batch.force_ref[b], rec["engaged"][b], s.contact_transient,
                                 s.contact_band, settings.contact_threshold))
        gap = batch.side[b] * (batch.surface_z[b] - references[b].pose[:, 2])
        short = short_closings(gap, rec["engaged"][b], settings.force_control.release_distance)
        m.update({"engage_distance_m": settings.force_control.engage_distance, "short_closing_count": int(short.size),
                  "short_closing_min_gap_m": float(short.min()) if short.size else None})
        lengths = rec["lengths"][b]
        m.update({
            "sim_seconds": float(time[-1]),
            "wall_seconds": wall,
            "time_step_s": dt,
            "runs_in_batch": len(scenarios),
            "force_limited": bool(rec["force_limited"][b].any()),
            "stroke_limited": bool(rec["stroke_limited"][b].any()),
            "max_contact_force_n": settings.safety.max_contact_force,
            "min_leg_length_m": float(lengths.min()),
            "max_leg_length_m": float(lengths.max()),
        })
        out.append(RunResult(
            scenario=s.name, time=time, pose=matrix_to_pose(rec["p"][b], rec["R"][b]),
            pose_ref=references[b].pose, pose_mod=pose_mod[b], leg_lengths=lengths,
            leg_forces=rec["forces"][b], force=rec["force"][b], force_ref=batch.force_ref[b],
            gain=rec["gain"][b], offset=rec["offset"][b],
            force_limited=m["force_limited"], stroke_limited=m["stroke_limited"],
            force_limited_s=float(rec["force_limited"][b].sum() * dt),
            stroke_limited_s=float(rec["stroke_limited"][b].sum() * dt),
            force_limited_steps=rec["force_limited"][b], stroke_limited_steps=rec["stroke_limited"][b],
            engaged=rec["engaged"][b], metrics=m))
    return out


def _run(robot: Robot, settings: ControlSettings, batch: _Batch, references: list[Reference], dt: float,
         update_every: int, rk4: bool, explicit: bool = False) -> dict:
    B = len(references)
    S = len(references[0].time)
    pid, safety = settings.pid, settings.safety
    Pg, Ig, Dg = pid.p, pid.i, pid.d
    a_pts = robot.base_points  # (6, 3)
    b_pts = robot.platform_points
    b_skew = skew(b_pts)  # (6, 3, 3): b x w = b_skew @ w
    lo, hi = robot.stroke_min + safety.stroke_margin, robot.stroke_max - safety.stroke_margin
    side = batch.side
    loops = [ForceLoop(settings, bool(batch.fuzzy[b]), dt, batch.side[b] * batch.surface_z[b]) for b in range(B)]

    # The reference legs, precomputed over the run. The filter only shifts the reference
    # along z by s d, so with v0 the leg vectors and pv0 the platform points' velocities of
    # the unmodified reference, |v|^2 = |v0|^2 + 2 s d v0_z + d^2 and
    # v.pv = v0.pv0 + s d pv0_z + s d' v0_z + d d': per step, one (2, 5) @ (5, 6) product
    # with the rows of Q = [|v0|^2, v0_z, 1, v0.pv0, pv0_z].
    ref_pose = np.stack([r.pose for r in references])  # (B, S, 6)
    ref_twist = np.stack([r.twist for r in references])
    Q = np.stack([reference_leg_terms(robot, r.pose, r.twist) for r in references], axis=1)  # (S, B, 5, 6)
    zeta_ref = (side[:, None] * ref_pose[:, :, 2]).T.tolist()  # (S, B) reference height along the normal
    dzeta_ref = (side[:, None] * ref_twist[:, :, 2]).T.tolist()
    force_ref = batch.force_ref.T.tolist()
    side_l = side.tolist()
    zs_l = batch.surface_z.tolist()
    k_l = batch.stiffness.tolist()
    point = batch.point[..., None]  # (B, 3, 1)
    has_point = bool(np.any(batch.point != 0))
    mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    l0 = np.sqrt(Q[:, :, 0])  # (S, B, 6) unmodified reference legs
    l0_min, l0_max = l0.min(axis=(1, 2)).tolist(), l0.max(axis=(1, 2)).tolist()

    # Initial state: at rest on the reference's first pose, the PID integrators holding it.
    p, R = pose_to_matrix(ref_pose[:, 0])
    V = np.zeros((B, 6))
    sigma = inverse_dynamics(robot, p, R, V, V) / Ig if Ig > 0 else np.zeros((B, 6))

    # Each step's arrays are new objects, so the records keep references and stack at the end.
    rec_p, rec_R, rec_len, rec_pid, rec_F, rec_G, rec_d, rec_held, rec_eng = [], [], [], [], [], [], [], [], []
    stroke_limited = np.zeros((B, S), dtype=bool)
    K_step = c = None
    runs = list(zip(loops, side_l, zs_l, k_l))
    l_prev = np.sqrt(Q[0][:, 0])  # the reference legs at t_0 (no filter offset yet)
    ldot_prev = Q[0][:, 3] / l_prev
    d_now = [0.0] * B
    for n in range(S):
        # Actual legs (eqs. 2-4): r = R b, unit vectors u, J = [u, r x u], with
        # r x u = R (b x R^T u).
        Rt = np.swapaxes(R, 1, 2)
        r = b_pts @ Rt  # (B, 6, 3)
        legs = r + (p[:, None, :] - a_pts)
        length = np.sqrt((legs * legs).sum(-1))
        u = legs / length[..., None]
        ru = (b_skew @ (u @ R)[..., None])[..., 0] @ Rt
        J = np.concatenate([u, ru], axis=-1)  # (B, 6, 6)
        ldot = (J @ V[..., None])[..., 0]
        if has_point:
            offset_c = (R @ point)[..., 0]  # (B, 3) contact point offset, base frame
            zc = (p[:, 2] + offset_c[:, 2]).tolist()
        else:
            offset_c = None
            zc = p[:, 2].tolist()

        # Contact (eq. 9) from the actual pose, and the force side of the controller, which
        # sets the modified reference for the end of the step (m = n + 1).
        m = n + 1 if n + 1 < S else n
        coefs, Fs, helds, wz = [], [], [], []
        d_abs = 0.0
        zr, dzr, fr = zeta_ref[m], dzeta_ref[m], force_ref[n]
        for b, (loop, s_b, z_e, k_e) in enumerate(runs):
            Fb = k_e * max(s_b * (zc[b] - z_e), 0.0)
            d, dd, h = loop.step(Fb, s_b * zc[b], fr[b], zr[b], dzr[b])
            coefs.append(((1.0, 2.0 * s_b * d, d * d, 0.0, 0.0), (0.0, s_b * dd, d * dd, 1.0, s_b * d)))
            Fs.append(Fb)
            helds.append(h)
            wz.append(-s_b * Fb)
            d_abs = max(d_abs, abs(d))

        # Modified reference legs at the end of the step; strokes clamped inside their limits.
        lv = np.array(coefs) @ Q[m]  # (B, 2, 6): |v|^2 and v.pv
        l_ref = np.sqrt(lv[:, 0])
        ldot_ref = lv[:, 1] / l_ref
        # A filter offset d moves each reference leg by at most |d| (|dl/dd| <= 1), so the
        # precomputed extremes of the unmodified legs tell when the exact check is needed.
        if (l0_min[m] - d_abs < lo or l0_max[m] + d_abs > hi) and np.abs(l_ref - mid).max() > half:
            clamped = np.abs(l_ref - mid) > half
            l_ref = np.clip(l_ref, lo, hi)
            ldot_ref = np.where(clamped, 0.0, ldot_ref)
            stroke_limited[:, m] = clamped.any(axis=1)

        # The record of sample n: the state at t_n, and what the PID forces (eq. 7) there are
        # made of (computed for all samples at once after the loop).
        rec_p.append(p)
        rec_R.append(R)
        rec_len.append(length)
        rec_pid.append((l_prev, ldot_prev, ldot, sigma))
        rec_F.append(Fs)
        rec_G.append([loop.gain for loop in loops])
        rec_d.append(d_now)
        rec_held.append(helds)
        rec_eng.append([loop.engaged for loop in loops])
        d_now = [loop.delta for loop in loops]
        if n == S - 1:
            break

        if rk4:
            p, R, V, sigma = _rk4_step(robot, batch, p, R, V, sigma, (l_prev, ldot_prev), (l_ref, ldot_ref),
                                       dt, pid)
            l_prev, ldot_prev = l_ref, ldot_ref
            continue
        # The linearly implicit step (module docstring), the PID evaluated at the end of the
        # step: f = P (l_r(t+dt) - l - dt J V') + D (l_r'(t+dt) - J V') + I sigma. M, c and
        # W = I + dt M^-1 J^T (D + dt P) J are refreshed every `update_every` steps
        # (K_step = W^-1 M^-1); J, the forces and the contact every step.
        JT = np.swapaxes(J, 1, 2)
        if n % update_every == 0:
            if not (np.all(np.isfinite(V)) and np.abs(V).max() < MAX_SPEED):
                raise SimulationDiverged(f"the closed loop diverged at t = {n * dt:.4g} s (step {dt:g} s, "
                                         f"{'explicit' if explicit else 'semi-implicit'})")
            K_step = implicit_matrix(robot, p, R, J, dt, Dg + dt * Pg, explicit)
            c = bias_forces(robot, p, R, V)
        err = l_ref - length
        if explicit:
            f = pid_forces(pid, l_prev - length, ldot_prev - ldot, sigma)
        else:
            f = Pg * err + Dg * ldot_ref - (Dg + dt * Pg) * ldot + Ig * sigma
        g = (JT @ f[..., None])[..., 0] - c
        # The contact wrench on the platform: a force along z at the contact point.
        g[:, 2] += wz
        if has_point:
            fz = np.asarray(wz)
            g[:, 3] += offset_c[:, 1] * fz
            g[:, 4] -= offset_c[:, 0] * fz
        V = V + (K_step @ (dt * g)[..., None])[..., 0]
        sigma = sigma + dt * err
        p = p + dt * V[:, :3]
        R = _rotate(dt * V[:, 3:]) @ R
        l_prev, ldot_prev = l_ref, ldot_ref

    l_at, ldot_ref_at, ldot_at, sigma_at = (np.stack(x, axis=1) for x in zip(*rec_pid))
    lengths = np.stack(rec_len, axis=1)
    rec = {"p": np.stack(rec_p, axis=1), "R": np.stack(rec_R, axis=1), "lengths": lengths,
           "forces": pid_forces(pid, l_at - lengths, ldot_ref_at - ldot_at, sigma_at), "force": np.array(rec_F).T,
           "gain": np.array(rec_G).T,
           "offset": np.array(rec_d).T, "force_limited": np.array(rec_held).T, "stroke_limited": stroke_limited,
           "engaged": np.array(rec_eng).T}
    return rec


def implicit_matrix(robot: Robot, p: np.ndarray, R: np.ndarray, J: np.ndarray, dt: float, stiff: float,
                    explicit: bool = False) -> np.ndarray:
    """K = W^-1 M^-1, W = I + dt M^-1 J^T stiff J (stiff = D + dt P): (B, 6, 6) for states
    p (B, 3), R (B, 3, 3) and inverse Jacobians J (B, 6, 6); M^-1 alone if `explicit`."""
    Minv = np.linalg.inv(mass_matrix(robot, p, R))
    if explicit:
        return Minv
    JT = np.swapaxes(J, 1, 2)
    return np.linalg.inv(np.eye(6) + dt * (Minv @ JT @ (stiff * J))) @ Minv


def _rotate(theta: np.ndarray) -> np.ndarray:
    """(B, 3) rotation vectors -> (B, 3, 3) matrices (Rodrigues, replay.loop.rotation_step)."""
    return np.array([rotation_step(x, y, z) for x, y, z in theta.tolist()]).reshape(-1, 3, 3)


def _rk4_step(robot, batch, p, R, V, sigma, start, end, dt, pid):
    """One explicit RK4 step of the plant and the PID (continuous within the step: the reference
    legs (lengths, rates) go linearly from `start` to `end`), with M and c of the robot model
    at every stage. R is integrated as a matrix (R' = [w]x R) and re-orthonormalised after."""
    from .dynamics import forward_dynamics

    a_pts = robot.base_points
    b_pts_T = robot.platform_points.T
    side = batch.side

    def deriv(p, R, V, sigma, frac):
        l_ref = start[0] + frac * (end[0] - start[0])
        ldot_ref = start[1] + frac * (end[1] - start[1])
        r = (R @ b_pts_T).transpose(0, 2, 1)
        legs = p[:, None, :] + r - a_pts
        length = np.linalg.norm(legs, axis=-1)
        u = legs / length[..., None]
        J = np.concatenate([u, np.cross(r, u)], axis=-1)
        ldot = np.einsum("bij,bj->bi", J, V)
        err = l_ref - length
        f = pid_forces(pid, err, ldot_ref - ldot, sigma)
        offset_c = (R @ batch.point[..., None])[..., 0]
        F = batch.stiffness * np.maximum(side * (p[:, 2] + offset_c[:, 2] - batch.surface_z), 0.0)
        w = np.zeros((len(p), 6))
        w[:, 2] = -side * F
        w[:, 3:] = np.cross(offset_c, w[:, :3])
        Vd = forward_dynamics(robot, p, R, V, f, w)
        return V[:, :3], skew(V[:, 3:]) @ R, Vd, err

    k1 = deriv(p, R, V, sigma, 0.0)
    k2 = deriv(p + 0.5 * dt * k1[0], R + 0.5 * dt * k1[1], V + 0.5 * dt * k1[2], sigma + 0.5 * dt * k1[3], 0.5)
    k3 = deriv(p + 0.5 * dt * k2[0], R + 0.5 * dt * k2[1], V + 0.5 * dt * k2[2], sigma + 0.5 * dt * k2[3], 0.5)
    k4 = deriv(p + dt * k3[0], R + dt * k3[1], V + dt * k3[2], sigma + dt * k3[3], 1.0)
    out = [x + dt / 6.0 * (a + 2 * b + 2 * c + d) for x, a, b, c, d in zip((p, R, V, sigma), k1, k2, k3, k4)]
    if not (np.all(np.isfinite(out[2])) and np.abs(out[2]).max() < MAX_SPEED):
        raise SimulationDiverged(f"the closed loop diverged (explicit RK4, step {dt:g} s)")
    U, _, Vt = np.linalg.svd(out[1])
    out[1] = U @ Vt
    return tuple(out)
