"""The closed loop (paper Figs. 3-5): robot dynamics, PID on the legs, impedance filter,
fuzzy-tuned gain, contact with the environment, safety layer; B runs at once.

Each control step (time_step_s, 500 Hz): the actual legs and the contact force from the
actual pose (eq. 9, replay.contact); the state checked against the robot's limits (strokes,
joint angles, leg speeds: a run that leaves them is stopped, its legs held where they are, and
says so); the force side of the controller (replay.control.ForceLoop, with its guard); the
modified reference legs (the filter only shifts the reference along the normal, so they are
one small product with precomputed terms, reference_leg_terms), clamped stroke_margin inside
the strokes; then the plant (replay.plant) over the step.

Stiff contact: while any run of the batch is in or near contact, the plant takes sub-steps
within the control step, as many as make each one at most contact_substep_phase_rad of the
contact's natural frequency sqrt(k_e / m) (m the platform's effective mass along the normal,
plant.normal_mass); a surface that would need more than max_substeps is refused (InputError).
The controller still samples once per control step. The product's integrator is the semi-
implicit step (plant.semi_implicit_step); integrator="rk4" runs the same loop with explicit RK4
at a fine plant step as the reference it is tested against. M, c and the implicit matrix are
refreshed every dynamics_update_steps control steps (they change slowly with the pose).

The time step, 2 ms, is the largest whose force trace stays within 1 % of the reference force
of explicit RK4 at 0.25 ms on the 10 N and the 5 N scenarios (data/control.toml [simulation],
tests/replay/test_simulate.py). Runs given together (variants of one scenario, a sweep) share the
robot, the controller, the time step and the duration.
"""

from __future__ import annotations

import math
import time as _time
from dataclasses import dataclass, field

import numpy as np

from jawcore.errors import InputError

from .control import ControlSettings, ForceLoop, pid_forces
from .dynamics import bias_forces, inverse_dynamics
from .kinematics import matrix_to_pose, pose_rates_to_twist, pose_to_matrix
from .limits import joint_angles_of_legs, require_leg_speeds, require_within_limits
from .contact import contact_offset, contact_wrench
from .plant import (MAX_SPEED, SimulationDiverged, check_speed, implicit_matrix, leg_state, normal_mass, rk4_step,
                    semi_implicit_step)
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
    stopped_steps: np.ndarray  # (S,) bool: the robot was stopped (a limit was left), its legs held
    metrics: dict = field(default_factory=dict)


# --- setting a run up -------------------------------------------------------------------------

def motion_reference(robot: Robot, scenario: Scenario, dt: float) -> Reference:
    """The scenario's own reference motion sampled every dt over its duration; InputError if it
    leaves the robot's stroke or joint-angle limits anywhere or needs a leg faster than its top speed."""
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
    where = f"{scenario.source}: the [reference] motion (samples every {dt:g} s)"
    require_within_limits(robot, p, R, where)
    require_leg_speeds(robot, p, R, twist, where)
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
    require_leg_speeds(robot, p, R, twist, f"{source} (resampled every {dt:g} s)")
    return Reference(t - t[0], sampled, twist)


@dataclass
class _Batch:
    """The runs' own constants, arrays over runs (B,); duck-types replay.contact.Surface (side,
    z, stiffness, point) for the contact functions."""

    fuzzy: np.ndarray
    side: np.ndarray
    z: np.ndarray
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
        z=np.array([s.surface.z for s in scenarios]),
        stiffness=np.array([s.surface.stiffness for s in scenarios]),
        point=np.array([s.surface.point for s in scenarios], dtype=float),
        force_ref=np.stack([s.force_reference(time) for s in scenarios]),
    )


def _check(settings: ControlSettings, scenarios: list[Scenario]) -> None:
    cap = settings.safety.max_reference_force
    for s in scenarios:
        if s.force_ref > cap:
            raise InputError(f"{s.source}: force.reference_n {s.force_ref:g} N is above the largest reference "
                             f"force the safety settings allow ({cap:g} N, safety.max_reference_force_n in "
                             f"{settings.source})")


def contact_substeps(robot: Robot, settings: ControlSettings, batch: _Batch, p: np.ndarray, R: np.ndarray,
                     dt: float, sources: list[str]) -> np.ndarray:
    """(B,) plant sub-steps per control step for each run's surface (module docstring); InputError
    for a surface too stiff to simulate faithfully."""
    omega = np.sqrt(batch.stiffness / normal_mass(robot, batch, p, R))
    n = np.maximum(1, np.ceil(dt * omega / settings.contact_substep_phase - 1e-9)).astype(int)
    worst = int(np.argmax(n))
    if n[worst] > settings.max_substeps:
        raise InputError(f"{sources[worst]}: contact.stiffness_n_per_m {batch.stiffness[worst]:g} N/m is too stiff to "
                         f"simulate faithfully: it would need {n[worst]} sub-steps per {dt * 1e3:g} ms step (at most "
                         f"simulation.max_substeps = {settings.max_substeps} in {settings.source})")
    return n


def approach_limit(robot: Robot, settings: ControlSettings, batch: _Batch, p: np.ndarray, R: np.ndarray) -> np.ndarray:
    """(B,) m/s: how fast each run's modified reference may meet its surface: so the impact adds at
    most safety.impact_force_n, v (sqrt(k_e m) + k_e h) = F_impact (m the platform's effective mass
    along the normal, plant.normal_mass; h the guard's horizon), and so the force rises by at most
    F_ref per force_control.approach_time_s, v = F_ref / (k_e t), but that never below
    force_control.min_approach_speed_m_s (data/control.toml)."""
    k = batch.stiffness
    m = normal_mass(robot, batch, p, R)
    fc = settings.force_control
    impact = settings.safety.impact_force / (np.sqrt(k * m) + k * settings.safety.guard_horizon)
    gentle = batch.force_ref.max(axis=1) / (k * max(fc.approach_time, 1e-12))
    return np.minimum(impact, np.maximum(gentle, fc.min_approach_speed))


def filter_damping(robot: Robot, settings: ControlSettings, batch: _Batch, p: np.ndarray, R: np.ndarray,
                   dt: float) -> np.ndarray:
    """(B,) N s/m: the impedance filter's damping for each run's surface (data/control.toml
    [impedance]): Table I's B, raised to min_damping_ratio on M and K + k_s and to lag_damping
    k_s (dt + D/P), with k_s = k_e P_n / (k_e + P_n) the surface in series with the position loop's stiffness
    P_n = P sum_i (J_i s)^2 along the contact's unit wrench s."""
    imp = settings.impedance
    offset = contact_offset(batch, R)
    n = np.zeros_like(offset)
    n[:, 2] = 1.0
    s = np.concatenate([n, np.cross(offset, n)], axis=1)
    _, _, J, _ = leg_state(robot, p, R, np.zeros((len(p), 6)))
    P_n = settings.pid.p * np.einsum("bij,bj->bi", J, s).__pow__(2).sum(axis=1)
    k_s = batch.stiffness * P_n / (batch.stiffness + P_n)
    ratio = 2.0 * imp.min_damping_ratio * np.sqrt(imp.mass * (imp.stiffness + k_s))
    lag = dt + settings.pid.d / settings.pid.p  # the sampling and the position loop's slow pole
    return np.maximum.reduce([np.full(len(p), imp.damping), ratio, imp.lag_damping * k_s * lag])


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


def reference_legs(Q: np.ndarray, side: np.ndarray, d: np.ndarray, dd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The modified reference legs (B, 6), lengths m and rates m/s, from reference_leg_terms Q
    (B, 5, 6) and the filter offset d, d' (B,) along the normal `side` (B,)."""
    sd, sdd = (side * d)[:, None], (side * dd)[:, None]
    d_, dd_ = d[:, None], dd[:, None]
    l_ref = np.sqrt(Q[:, 0] + 2.0 * sd * Q[:, 1] + d_ * d_)
    return l_ref, (sdd * Q[:, 1] + d_ * dd_ + Q[:, 3] + sd * Q[:, 4]) / l_ref


def _limit_violation(robot: Robot, R: np.ndarray, length: np.ndarray, u: np.ndarray, ldot: np.ndarray,
                     check: np.ndarray) -> dict:
    """{run: what limit its actual state leaves (a short text)} for the runs `check` (B,) bool:
    strokes, joint angles, leg speeds."""
    cos_base = np.einsum("bki,ki->bk", u, robot.base_neutral_axes)
    u_platform = np.einsum("bji,bkj->bki", R, u)  # R^T u: the legs in {T}
    cos_platform = np.einsum("bki,ki->bk", u_platform, robot.platform_neutral_axes)
    bad = ((length < robot.stroke_min) | (length > robot.stroke_max) | (cos_base < math.cos(robot.base_joint_max_angle))
           | (cos_platform < math.cos(robot.platform_joint_max_angle)) | (np.abs(ldot) > robot.leg_max_speed)).any(axis=1)
    bad &= check
    if not bad.any():
        return {}
    base, platform = joint_angles_of_legs(robot, R, u)
    out = {}
    for b in np.flatnonzero(bad).tolist():
        why = None
        if length[b].min() < robot.stroke_min or length[b].max() > robot.stroke_max:
            leg = int(np.argmax(np.maximum(robot.stroke_min - length[b], length[b] - robot.stroke_max)))
            why = (f"leg {leg + 1} at {length[b, leg] * 1e3:.2f} mm, outside its stroke "
                   f"{robot.stroke_min * 1e3:g}-{robot.stroke_max * 1e3:g} mm")
        elif base[b].max() > robot.base_joint_max_angle:
            leg = int(np.argmax(base[b]))
            why = (f"base joint {leg + 1} at {np.degrees(base[b, leg]):.2f} deg, beyond its "
                   f"{np.degrees(robot.base_joint_max_angle):g} deg")
        elif platform[b].max() > robot.platform_joint_max_angle:
            leg = int(np.argmax(platform[b]))
            why = (f"platform joint {leg + 1} at {np.degrees(platform[b, leg]):.2f} deg, beyond its "
                   f"{np.degrees(robot.platform_joint_max_angle):g} deg")
        elif np.abs(ldot[b]).max() > robot.leg_max_speed:
            leg = int(np.argmax(np.abs(ldot[b])))
            why = (f"leg {leg + 1} moving at {abs(ldot[b, leg]) * 1e3:.0f} mm/s, beyond its "
                   f"{robot.leg_max_speed * 1e3:g} mm/s")
        out[b] = why
    return out


def _run(robot: Robot, settings: ControlSettings, batch: _Batch, references: list[Reference], dt: float,
         update_every: int, substeps: np.ndarray, integrator: str) -> dict:
    B, S = len(references), len(references[0].time)
    pid, safety = settings.pid, settings.safety
    stiff = lambda h: pid.d + h * pid.p  # noqa: E731 - the implicit PID terms for a step h
    lo, hi = robot.stroke_min + safety.stroke_margin, robot.stroke_max - safety.stroke_margin
    side = batch.side
    p, R = pose_to_matrix(np.stack([r.pose[0] for r in references]))
    loop = ForceLoop(settings, batch.fuzzy, dt, side * batch.z, runs=B,
                     approach_limit=approach_limit(robot, settings, batch, p, R),
                     damping=filter_damping(robot, settings, batch, p, R, dt))
    implicit = integrator != "explicit"

    ref_pose = np.stack([r.pose for r in references])  # (B, S, 6)
    ref_twist = np.stack([r.twist for r in references])
    terms = {}  # runs given the same Reference object (a sweep's) share its terms
    for r in references:
        if id(r) not in terms:
            terms[id(r)] = reference_leg_terms(robot, r.pose, r.twist)
    if len(terms) == 1:  # one motion for every run (a sweep of surfaces and forces): a view, not B copies
        Q = np.broadcast_to(next(iter(terms.values()))[:, None], (S, B, 5, 6))
    else:
        Q = np.stack([terms[id(r)] for r in references], axis=1)  # (S, B, 5, 6)
    zeta_ref = side[:, None] * ref_pose[:, :, 2]  # (B, S) the reference's height along the normal
    dzeta_ref = side[:, None] * ref_twist[:, :, 2]
    l0 = np.sqrt(Q[:, :, 0])  # (S, B, 6) the unmodified reference legs
    l0_min, l0_max = l0.min(axis=(1, 2)), l0.max(axis=(1, 2))

    # Initial state: at rest on the reference's first pose, the PID integrators holding it.
    p, R = pose_to_matrix(ref_pose[:, 0])
    V = np.zeros((B, 6))
    sigma = inverse_dynamics(robot, p, R, V, V) / pid.i if pid.i > 0 else np.zeros((B, 6))
    n_contact = int(substeps.max())
    # Records (each step's arrays are new objects, so the lists keep references).
    rec = {k: [] for k in ("p", "R", "lengths", "pid", "force", "gain", "offset", "held", "engaged", "bound")}
    stroke_limited = np.zeros((B, S), dtype=bool)
    stopped = np.zeros(B, dtype=bool)
    stopped_steps = np.zeros((B, S), dtype=bool)
    stop_reason: list[str | None] = [None] * B
    stop_time = [None] * B
    l_hold = np.zeros((B, 6))
    l_prev, ldot_prev = np.sqrt(Q[0][:, 0]), Q[0][:, 3] / np.sqrt(Q[0][:, 0])  # the reference legs at t_0
    d_now = np.zeros(B)
    K_cache: dict[int, np.ndarray] = {}
    c = None
    for n in range(S):
        length, u, J, ldot = leg_state(robot, p, R, V)
        # The actual state against the robot's limits: a run that leaves them is stopped.
        if not stopped.all():
            for b, w in _limit_violation(robot, R, length, u, ldot, ~stopped).items():
                stopped[b], stop_reason[b], stop_time[b] = True, w, n * dt
                l_hold[b] = np.clip(length[b], robot.stroke_min, robot.stroke_max)
        stopped_steps[:, n] = stopped
        offset = contact_offset(batch, R)
        contact = contact_wrench(batch, p, R, offset)
        F = contact[0]
        zc = p[:, 2] + offset[:, 2]
        rec["p"].append(p)
        rec["R"].append(R)
        rec["lengths"].append(length)
        rec["pid"].append((l_prev, ldot_prev, ldot, sigma))
        rec["force"].append(F)
        rec["offset"].append(d_now)
        if n == S - 1:
            rec["gain"].append(loop.gain)
            rec["held"].append(np.zeros(B, dtype=bool))
            rec["engaged"].append(loop.engaged)
            rec["bound"].append(loop.at_bound)
            break

        # The force side of the controller sets the modified reference for the end of the step.
        m = n + 1
        d, dd, held = loop.step(F, side * zc, batch.force_ref[:, n], zeta_ref[:, m], dzeta_ref[:, m])
        rec["gain"].append(loop.gain)
        rec["held"].append(held)
        rec["engaged"].append(loop.engaged)
        rec["bound"].append(loop.at_bound)
        d_now = d
        l_ref, ldot_ref = reference_legs(Q[m], side, d, dd)
        # A filter offset d moves each reference leg by at most |d| (|dl/dd| <= 1), so the
        # precomputed extremes of the unmodified legs tell when the exact check is needed.
        d_abs = float(np.abs(d).max())
        if l0_min[m] - d_abs < lo or l0_max[m] + d_abs > hi:
            clamped = (l_ref < lo) | (l_ref > hi)
            if clamped.any():
                runs = clamped.any(axis=1)
                d, dd = loop.hold(runs)  # the filter may not run away past what the legs can do
                d_now = d
                l_ref, ldot_ref = reference_legs(Q[m], side, d, dd)
                clamped = (l_ref < lo) | (l_ref > hi)
                l_ref = np.clip(l_ref, lo, hi)
                ldot_ref = np.where(clamped, 0.0, ldot_ref)
                stroke_limited[:, m] = runs
        if stopped.any():  # stopped: the legs held where they were
            l_ref = np.where(stopped[:, None], l_hold, l_ref)
            ldot_ref = np.where(stopped[:, None], 0.0, ldot_ref)

        # The plant over the step: sub-steps while any run is in or near contact.
        if integrator == "rk4":
            k = substeps[0]
        else:
            reach = np.abs(V[:, 2]) * dt * 2.0 + 1e-4
            k = n_contact if n_contact > 1 and (side * (zc - batch.z) > -reach).any() else 1
        h = dt / k
        if integrator != "rk4" and (n % update_every == 0 or k not in K_cache):
            if n % update_every == 0:
                check_speed(V, n * dt, dt, integrator)
                K_cache.clear()
                c = bias_forces(robot, p, R, V)
            K_cache[k] = implicit_matrix(robot, p, R, J, h, stiff(h), implicit)
        for j in range(k):
            a0, a1 = j / k, (j + 1) / k
            end = (l_prev + a1 * (l_ref - l_prev), ldot_prev + a1 * (ldot_ref - ldot_prev))
            if integrator == "rk4":
                start = (l_prev + a0 * (l_ref - l_prev), ldot_prev + a0 * (ldot_ref - ldot_prev))
                p, R, V, sigma = rk4_step(robot, batch, pid, p, R, V, sigma, start, end, h)
            else:
                p, R, V, sigma = semi_implicit_step(robot, batch, pid, K_cache[k], c, p, R, V, sigma, end[0], end[1],
                                                    h, implicit, ((length, u, J, ldot), contact) if j == 0 else None)
        if integrator == "rk4":
            check_speed(V, n * dt, h, integrator)
        l_prev, ldot_prev = l_ref, ldot_ref

    l_at, ldot_ref_at, ldot_at, sigma_at = (np.stack(x, axis=1) for x in zip(*rec["pid"]))
    lengths = np.stack(rec["lengths"], axis=1)
    return {"p": np.stack(rec["p"], axis=1), "R": np.stack(rec["R"], axis=1), "lengths": lengths,
            "forces": pid_forces(pid, l_at - lengths, ldot_ref_at - ldot_at, sigma_at),
            "force": np.stack(rec["force"], axis=1), "gain": np.stack(rec["gain"], axis=1),
            "offset": np.stack(rec["offset"], axis=1), "force_limited": np.stack(rec["held"], axis=1),
            "stroke_limited": stroke_limited, "engaged": np.stack(rec["engaged"], axis=1),
            "stopped": stopped_steps, "stop_reason": stop_reason, "stop_time": stop_time,
            "at_bound": np.stack(rec["bound"], axis=1)}


def simulate(robot: Robot, settings: ControlSettings, scenarios: Scenario | list[Scenario],
             references: Reference | list[Reference] | None = None, dt: float | None = None,
             dynamics_update_steps: int | None = None, integrator: str = "semi-implicit",
             plant_step: float | None = None) -> list[RunResult]:
    """Run the closed loop for one scenario or several at once (module docstring).

    references: the reference motion of each scenario (default: each scenario's own motion); dt:
    the control step (default the scenario's, else the controller file's); integrator:
    "semi-implicit" (the product's plant step, sub-stepped on stiff contact), "rk4" (explicit RK4
    at `plant_step`, default the controller file's reference_time_step_s: the fine-step reference)
    or "explicit" (the semi-implicit step without its implicit terms, to show why they are there).
    Returns one RunResult per scenario; raises SimulationDiverged if the state blows up, InputError
    for a scenario the controller or the simulation cannot take.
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
    if integrator not in ("semi-implicit", "rk4", "explicit"):
        raise ValueError(f"unknown integrator {integrator!r}")
    _check(settings, scenarios)
    wall0 = _time.perf_counter()
    time = references[0].time
    batch = _batch(scenarios, time)
    p0, R0 = pose_to_matrix(np.stack([r.pose[0] for r in references]))
    if integrator == "rk4":
        h = settings.reference_time_step if plant_step is None else plant_step
        substeps = np.full(len(scenarios), max(1, int(round(dt / h))))
    else:
        substeps = contact_substeps(robot, settings, batch, p0, R0, dt, [s.source for s in scenarios])
    rec = _run(robot, settings, batch, references, dt, dynamics_update_steps, substeps, integrator)
    wall = _time.perf_counter() - wall0
    pose_mod = np.stack([r.pose for r in references])
    pose_mod[:, :, 2] += batch.side[:, None] * rec["offset"]  # the filter shifts z along the normal
    out = []
    for b, s in enumerate(scenarios):
        force, force_ref = rec["force"][b], batch.force_ref[b]
        m = force_metrics(time, force, force_ref, s.transient, s.final_window)
        m.update(contact_metrics(time, force, force_ref, rec["engaged"][b], s.contact_transient,
                                 s.contact_band, settings.contact_threshold))
        gap = batch.side[b] * (batch.z[b] - references[b].pose[:, 2])
        short = short_closings(gap, rec["engaged"][b], settings.force_control.release_distance)
        m.update({"engage_distance_m": settings.force_control.engage_distance, "short_closing_count": int(short.size),
                  "short_closing_min_gap_m": float(short.min()) if short.size else None})
        lengths = rec["lengths"][b]
        held, clamped, stopped = rec["force_limited"][b], rec["stroke_limited"][b], rec["stopped"][b]
        m.update({
            "sim_seconds": float(time[-1]),
            "wall_seconds": wall,
            "time_step_s": dt,
            "contact_substeps": int(substeps[b]),
            "runs_in_batch": len(scenarios),
            "force_limited": bool(held.any()),
            "stroke_limited": bool(clamped.any()),
            "stopped": bool(stopped.any()),
            "stop_reason": rec["stop_reason"][b],
            "stopped_at_s": rec["stop_time"][b],
            "max_contact_force_n": settings.safety.max_contact_force,
            "min_leg_length_m": float(lengths.min()),
            "max_leg_length_m": float(lengths.max()),
        })
        m.update(reached(m, s, held, clamped, rec["at_bound"][b], settings))
        out.append(RunResult(
            scenario=s.name, time=time, pose=matrix_to_pose(rec["p"][b], rec["R"][b]),
            pose_ref=references[b].pose, pose_mod=pose_mod[b], leg_lengths=lengths,
            leg_forces=rec["forces"][b], force=force, force_ref=force_ref,
            gain=rec["gain"][b], offset=rec["offset"][b],
            force_limited=m["force_limited"], stroke_limited=m["stroke_limited"],
            force_limited_s=float(held.sum() * dt), stroke_limited_s=float(clamped.sum() * dt),
            force_limited_steps=held, stroke_limited_steps=clamped, engaged=rec["engaged"][b],
            stopped_steps=stopped, metrics=m))
    return out


def reached(metrics: dict, scenario: Scenario, held: np.ndarray, clamped: np.ndarray, at_bound: np.ndarray,
            settings: ControlSettings) -> dict:
    """{"reached": bool, "not_reached_reason": str or None}: did the run's force end within the
    2 % band of the reference force (the settling band), and if not, why (from what the run
    recorded: stopped, strokes clamped, the force loop at its offset bound, the force guard holding,
    no contact, pure impedance)."""
    ref = metrics["reference_force_n"]
    final = metrics["final_force_n"]
    if scenario.reference is None:  # a replayed trajectory: its contact phases (contact_metrics)
        n, got = metrics["contact_count"], metrics["contacts_reaching_band"]
        closed, touched = metrics["closed_phase_count"], metrics["closed_phases_with_contact"]
        if metrics["stopped"]:
            why = f"the robot was stopped at {metrics['stopped_at_s']:.3f} s: {metrics['stop_reason']}"
        elif touched < closed:
            why = f"{closed - touched} of {closed} closed phases made no contact"
        elif got < n:
            why = f"{n - got} of {n} contacts never came within +-{metrics['contact_band_pct']:g} % of the reference"
        else:
            return {"reached": True, "not_reached_reason": None}
        return {"reached": False, "not_reached_reason": why}
    ok = ref > 0 and abs(final - ref) <= 0.02 * ref and not metrics["stopped"]
    if ok:
        return {"reached": True, "not_reached_reason": None}
    late = slice(-max(1, int(round(scenario.final_window / metrics["time_step_s"]))), None)
    if metrics["stopped"]:
        why = f"the robot was stopped at {metrics['stopped_at_s']:.3f} s: {metrics['stop_reason']}"
    elif metrics["first_contact_s"] is None:
        why = "the platform never touched the surface"
    elif clamped[late].any():
        why = (f"the reference legs were held at their stroke limits over the final {scenario.final_window:g} s "
               f"(the platform cannot go deeper)")
    elif at_bound[late].any():
        why = (f"the force loop's modified reference is at its bound, {settings.force_control.max_offset * 1e3:g} mm "
               f"past where the phase closed (force_control.max_offset_m): the surface is too soft for this force")
    elif held[late].any():
        why = f"the force guard held the reference over the final {scenario.final_window:g} s"
    elif scenario.control == "impedance":
        why = ("pure impedance settles at k_e K / (K + k_e) (z_r - z_e), not at the reference force "
               "(paper Fig. 12)")
    elif metrics["settling_time_s"] is None:
        why = f"the force had not settled by the end of the run ({metrics['sim_seconds']:g} s)"
    else:
        why = f"the force settled at {final:.4g} N"
    return {"reached": False, "not_reached_reason": f"final force {final:.4g} N vs reference {ref:.4g} N: {why}"}
