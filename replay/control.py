"""The controller (paper Sec. III, Figs. 3-5): PID per actuator, impedance filter, fuzzy-tuned gain.

Signal flow each control step (one time step dt):

  force sensor F  ──▶ rate of force dF/dt (filtered difference)
  (F_ref - F, dF/dt) ──▶ fuzzy block ──▶ dG/dt ──▶ integrator ──▶ filter gain G      [fuzzy mode only]
  G F_ref - F ──▶ impedance filter (eq. 8, z only) ──▶ offset d of the z reference
  safety: d pulled back when the force predicted from F and dF/dt passes the guard (ForceLoop)
  modified reference pose (z_r + s d, other axes as referenced) ──▶ IK ──▶ PID (eq. 7) ──▶ leg forces

The impedance filter is eq. 8 along the surface normal s (+1 when the surface bounds z
from above, -1 from below): M d'' + B d' + K d = G F_ref - F, with d the displacement of
the modified reference *into* the surface. Pure impedance (Fig. 12) is G = 0: the
reference yields to the contact force and the force settles at k_e K/(K + k_e)(z_r - z_e),
whatever the reference force. With G the steady state needs K d = G F_ref - F for any d,
so the filter alone cannot fix F; the fuzzy block therefore drives the *rate* of G (its
output is dG/dt) and the integrator accumulates it. The integrator stops only when the
fuzzy output is zero, which by the rule base's antisymmetry happens at zero force error
and zero rate: the steady-state force error is zero whatever k_e, z_e and z_r are.
Near the origin the rules act like e - dF/dt, so the loop is an incremental fuzzy PI on
the force: integral action on the error, damping from the rate of force; far from it
the rules saturate dG/dt, which bounds how fast the force can be driven.

Inputs are normalised by the reference force (error / (s_e F_ref), rate / (s_r F_ref)),
so one tuning serves every reference force; the scale factors are in data/control.toml
with the reasoning behind their values.

When the force is controlled (ForceLoop): the reference force is the bite force asked for
while the jaw is *closed* onto the surface, and nothing while it is open. `closure_step`
decides which: the reference closes when it comes within engage_distance of the surface
(the tolerance that lets a recorded pose whose closings vary, or never quite return to
the workspace limit, still count as closed), and opens when it moves release_distance
away from its closest approach of that phase (a reference past the surface presses on it
by itself, so it stays closed until it is back out). While closed, the filter input is
G F_ref - F: in contact the fuzzy block drives G; not yet in contact G also grows at
K approach_speed / F_ref, so a reference that only just reaches the surface still makes
contact (a guarded approach). While open, the filter input is -F (pure impedance: the
platform yields to any force and follows its trajectory away from the surface, a jaw that
opens lets go) and G is *held*: out of contact the force error says nothing about the
surface, so integrating it would wind G up, and resetting it would throw away what the
last contact found. Holding it is conditional integration, the usual anti-windup of an
integrator whose loop opens; the next closing on the same surface starts with the gain
that held the reference force there, so it reaches the force within a few tens of ms
instead of the integrator's ~0.4 s from zero (measured in tests/replay/test_chewing.py).
A run that stays closed from its start (the paper's force steps, Figs. 12-14) never opens,
so this changes nothing there.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from jawcore.paths import data_file
from jawcore.settings import Section, layer, read_toml

from .fuzzy import FuzzySystem, FuzzyVariable, check_variable, evaluate, evaluate_batch, snap_to_grid

#: The controller settings shipped with jawlab.
DEFAULT_CONTROL = data_file("control.toml")


@dataclass(frozen=True)
class PidGains:
    """Eq. 7, per actuator on leg length: p N/m, i N/(m s), d N s/m."""

    p: float
    i: float
    d: float


@dataclass(frozen=True)
class ImpedanceParams:
    """Eq. 8 / Table I along z: mass N s^2/m, damping N s/m, stiffness N/m; on stiff surfaces the
    damping is raised to min_damping_ratio and to lag_damping times k dt (replay.simulate.filter_damping)."""

    mass: float
    damping: float
    stiffness: float
    min_damping_ratio: float = 0.0
    lag_damping: float = 0.0


@dataclass(frozen=True)
class Safety:
    """The safety layer.

    max_contact_force: N, the contact force is held below it. max_reference_force: N, the
    largest reference force a scenario may ask for. impact_force: N, what meeting the surface may
    add to the force before the guard acts (it paces the approach). guard_fraction: the guard acts when the
    force predicted guard_horizon s ahead passes this fraction of the maximum (the rest is
    margin for the position loop's lag). stroke_margin: m, the reference leg lengths stay this
    far inside the stroke limits.
    """

    max_contact_force: float
    max_reference_force: float
    impact_force: float
    guard_fraction: float
    guard_horizon: float
    stroke_margin: float

    @property
    def guard_force(self) -> float:
        return self.guard_fraction * self.max_contact_force


@dataclass(frozen=True)
class ForceControl:
    """When the force is controlled (ForceLoop, closure_step): engage_distance m, approach_speed
    m/s, release_distance m; the filter gain G stays within [gain_min, gain_max]; under force
    control the filter's output stays within max_offset m of its anchor and moves at most
    max_offset_speed m/s; the approach raises the force by at most F_ref per approach_time s, but
    is never paced below min_approach_speed m/s (replay.simulate.approach_limit)."""

    engage_distance: float
    approach_speed: float
    release_distance: float
    gain_min: float
    gain_max: float
    max_offset: float
    max_offset_speed: float
    approach_time: float
    min_approach_speed: float


@dataclass(frozen=True)
class ControlSettings:
    """Everything in data/control.toml.

    rate_time_constant: s, first-order low-pass on the differentiated force signal.
    contact_threshold: N, the force above which the sensor reports contact.
    time_step: s, the closed loop's step; dynamics_update_steps: how many steps M and c of
    the robot model are held (replay.simulate); reference_time_step: s, the fine explicit
    RK4 step the test compares it with.
    """

    source: str
    pid: PidGains
    impedance: ImpedanceParams
    fuzzy: FuzzySystem
    force_control: ForceControl
    rate_time_constant: float
    contact_threshold: float
    safety: Safety
    time_step: float
    dynamics_update_steps: int
    reference_time_step: float
    contact_substep_phase: float
    max_substeps: int


# --- eq. 7: PID on leg length -------------------------------------------------------------------

def pid_forces(gains: PidGains, length_error: np.ndarray, rate_error: np.ndarray,
               integral: np.ndarray) -> np.ndarray:
    """Leg forces (..., 6) N, positive extending, from l_r - l_a (m), l_r' - l_a' (m/s)
    and the integral of l_r - l_a (m s), all (..., 6) (eq. 7)."""
    return gains.p * length_error + gains.d * rate_error + gains.i * integral


# --- eq. 8: the impedance filter ----------------------------------------------------------------

def impedance_discretisation(params: ImpedanceParams, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation of M d'' + B d' + K d = F over a step dt (s).

    Returns Phi (2, 2) and Gamma (2,) with [d, d']_{n+1} = Phi [d, d']_n + Gamma F_n.
    Exact for a force held over the step, so the filter is stable and accurate at any dt.
    """
    A = np.array([[0.0, 1.0], [-params.stiffness / params.mass, -params.damping / params.mass]])
    Bv = np.array([0.0, 1.0 / params.mass])
    aug = np.zeros((3, 3))
    aug[:2, :2] = A
    aug[:2, 2] = Bv
    E = _expm_small(aug * dt)
    return E[:2, :2].copy(), E[:2, 2].copy()


def _expm_small(A: np.ndarray) -> np.ndarray:
    """exp(A) of a small square matrix: scaling and squaring of the Taylor series (degree 18 on a
    norm <= 1/2: truncation below 1e-22). Not scipy.linalg.expm: its BLAS call leaves scipy's
    OpenBLAS worker thread spinning for ~0.1 s, a second core busy behind every run."""
    norm = float(np.abs(A).sum(axis=1).max())
    s = max(0, math.ceil(math.log2(norm)) + 1) if norm > 0 else 0
    X = A / 2.0 ** s
    E = term = np.eye(len(A))
    for k in range(1, 19):
        term = term @ X / k
        E = E + term
    for _ in range(s):
        E = E @ E
    return E


def impedance_response(params: ImpedanceParams, force: np.ndarray, dt: float) -> np.ndarray:
    """(N,) filter displacement d (m) for a force series (N,) N sampled every dt, from rest."""
    Phi, Gam = impedance_discretisation(params, dt)
    state = np.zeros(2)
    out = np.empty(len(force))
    for n, f in enumerate(np.asarray(force, dtype=float)):
        out[n] = state[0]
        state = Phi @ state + Gam * f
    return out


def filter_input(gain: float | np.ndarray, force_ref: float | np.ndarray,
                 force: float | np.ndarray) -> float | np.ndarray:
    """The impedance filter's input force G F_ref - F (N); G = 0 is pure impedance."""
    return gain * force_ref - force


# --- the fuzzy-tuned gain -----------------------------------------------------------------------

def gain_rate(system: FuzzySystem, force_ref: float, error: float, rate: float) -> float:
    """dG/dt (1/s) for one sample: the fuzzy block on the force error F_ref - F (N) and the
    rate of force dF/dt (N/s), both normalised by the reference force."""
    e = error / (system.error.scale * force_ref)
    r = rate / (system.rate.scale * force_ref)
    return system.gain.scale * evaluate(system, e, r)


def rate_filter_step(rate: float | np.ndarray, force: float | np.ndarray, force_prev: float | np.ndarray,
                     dt: float, time_constant: float) -> float | np.ndarray:
    """Next estimate of dF/dt (N/s): the backward difference, low-passed (first order,
    time constant s, backward Euler so any dt is stable)."""
    alpha = dt / (time_constant + dt)
    return rate + alpha * ((force - force_prev) / dt - rate)


# --- when the jaw is closed -----------------------------------------------------------------------

def closure_step(closed, gap, extreme, engage_distance: float, hysteresis: float):
    """One step of the closing detector: is the reference "closed" onto the surface? (B,) runs
    at once, or one as floats.

    gap: how far the reference is from the surface along its normal (m; <= 0 at or past it).
    extreme: the detector's memory (m; math.inf at the start): while closed, the closest
    approach of this closed phase; while open, the farthest retreat since the last one.
    Closes when the gap is within engage_distance and the reference has come back at least
    `hysteresis` from its farthest retreat (at once at the start); opens when the reference
    has moved `hysteresis` away from its closest approach (taken as the surface itself when
    it went past it, so a reference held past the surface stays closed). Returns the new
    (closed, extreme). The hysteresis keeps noise on a recorded pose from toggling it.
    """
    ext_closed = np.minimum(extreme, gap)
    opens = gap > np.maximum(ext_closed, 0.0) + hysteresis
    ext_open = np.maximum(extreme, gap)
    closes = (gap <= engage_distance) & (gap < ext_open - hysteresis)
    new_closed = np.where(closed, ~opens, closes)
    new_extreme = np.where(closed, np.where(opens, gap, ext_closed), np.where(closes, gap, ext_open))
    return new_closed, new_extreme


# --- the safety layer -----------------------------------------------------------------------------

def predicted_force(force: np.ndarray, rate: np.ndarray, horizon: float) -> np.ndarray:
    """(B,) the contact force (N) expected `horizon` s ahead from the force F and its rate dF/dt (B,)
    N/s (rising only: a falling force is predicted to stay where it is)."""
    return force + horizon * np.maximum(rate, 0.0)


def guard_retreat(zeta: np.ndarray, force: np.ndarray, predicted: np.ndarray, zeta_free: np.ndarray,
                  guard_force: float) -> np.ndarray:
    """(B,) how deep (m, along the normal) the modified reference may be so the force falls back to
    `guard_force` (N) when the predicted force passes it: the contact point's depth zeta less the
    excess over the surface's secant stiffness F / (zeta - zeta_free), zeta_free the last height seen
    out of contact. That secant underestimates the stiffness (the surface lies beyond zeta_free), so
    the retreat is at least what is needed."""
    depth = np.maximum(zeta - zeta_free, 1e-9)
    stiffness = np.maximum(force, 1e-9) / depth
    return zeta - np.maximum(predicted - guard_force, 0.0) / stiffness


def _clip(x, low, high):
    """np.clip(x, low, high), the same values, without np.clip's Python-level dispatch (~2 us a call, the
    closed loop's step makes several)."""
    return np.minimum(np.maximum(x, low), high)


#: Below this many runs the fuzzy block is evaluated one run at a time on floats (fuzzy.evaluate),
#: above it in one numpy call (fuzzy.evaluate_batch): the same inference either way (both equal
#: scikit-fuzzy's to 1e-9, tests/replay/test_fuzzy.py); numpy's per-call cost decides.
FUZZY_BATCH_FROM = 16


def fuzzy_block(system: FuzzySystem, where: np.ndarray, error: np.ndarray, rate: np.ndarray) -> np.ndarray:
    """(B,) the fuzzy block's crisp output for the normalised (error, rate) of the runs `where`
    is True (0 elsewhere)."""
    if where.size < FUZZY_BATCH_FROM:
        return np.array([evaluate(system, e, r) if w else 0.0 for w, e, r in
                         zip(where.tolist(), error.tolist(), rate.tolist())])
    return np.where(where, evaluate_batch(system, np.where(where, error, 0.0), np.where(where, rate, 0.0)), 0.0)


class ForceLoop:
    """The force side of the controller for B runs at once, one control step per `step` (arrays (B,);
    floats are taken as B = 1).

    Each `step` takes the sensed normal force F (N), the contact point's height along the surface
    normal zeta = side * z (m), the reference force and the reference height and rate along the
    normal at the end of the step, and returns the filter offset d (m, into the surface), its rate
    d' (m/s) and whether the safety guard held the reference this step. State: rate of force, G,
    the filter, the closing detector, the guard.

    Closed phases (module docstring): `closure_step` on the reference's distance from the surface
    `zeta_surface` (= side * z_e). Open: the filter yields to any force (input -F, d relative to
    the moving reference: the platform follows it) and G is held. Closed (F_ref > 0): the filter's
    output is relative to an anchor a instead of the reference, x = a + e, M e'' + B e' + K e =
    G F_ref - F; a is the reference followed towards the surface never faster than
    `approach_limit` (m/s, per run: how fast the surface may be met, replay.simulate.approach_limit);
    pure impedance (G = 0) follows it past the surface and back at once (its steady state is still
    k_e K / (K + k_e) (z_r - z_e)); under fuzzy control a stops at the surface and never goes back. So the reference's motion past the surface does not move the
    force (Fig. 14's sinusoid), a reference that asks more or less than F_ref by itself changes
    nothing, and a reference that closes onto the surface still brings the platform there at its
    own pace; out of contact G grows
    at K v_approach / F_ref (the guarded approach: x moves onto the surface at about v_approach),
    in contact the fuzzy block drives it. G stays within [gain_min, gain_max]. Pure impedance
    (fuzzy=False) keeps G = 0 and the filter relative to the reference (Fig. 12).

    The guard: once the force predicted `guard_horizon` ahead (predicted_force) passes the guard
    force, the modified reference retreats to where the force falls back to it (guard_retreat), may
    not move deeper, and G may not grow.
    """

    def __init__(self, settings: ControlSettings, fuzzy, dt: float, zeta_surface=math.inf, runs: int | None = None,
                 approach_limit=math.inf, damping=None):
        fuzzy = np.asarray(fuzzy, dtype=bool)
        zeta_surface = np.asarray(zeta_surface, dtype=float)
        B = runs if runs is not None else max(fuzzy.size, zeta_surface.size)
        self.system = settings.fuzzy
        self.fuzzy = np.broadcast_to(fuzzy, (B,)).copy()
        self.dt = dt
        self.zeta_surface = np.broadcast_to(zeta_surface, (B,)).copy()
        fc = settings.force_control
        self.engage_distance = fc.engage_distance
        # how fast the modified reference may meet the surface (approach_speed, m/s)
        self.approach_limit = np.broadcast_to(np.asarray(approach_limit, dtype=float), (B,)).copy()
        speed = np.minimum(fc.approach_speed, self.approach_limit)
        self.approach_rate = settings.impedance.stiffness * speed  # x 1/F_ref: dG/dt, 1/s
        self.gain_min, self.gain_max = fc.gain_min, fc.gain_max
        self.max_offset, self.offset_speed = fc.max_offset, fc.max_offset_speed
        self.hysteresis = fc.release_distance
        self.stiffness = settings.impedance.stiffness
        # The filter per run: Table I's, or with the damping `damping` (B,) N s/m of stiff surfaces
        # (replay.simulate.filter_damping).
        imp = settings.impedance
        dampings = np.broadcast_to(np.asarray(imp.damping if damping is None else damping, dtype=float), (B,))
        pairs = {b: impedance_discretisation(ImpedanceParams(imp.mass, b, imp.stiffness), dt)
                 for b in set(dampings.tolist())}
        Phi = np.stack([pairs[b][0] for b in dampings.tolist()], axis=-1)  # (2, 2, B)
        Gam = np.stack([pairs[b][1] for b in dampings.tolist()], axis=-1)  # (2, B)
        self.phi, self.gam = Phi, Gam
        self.time_constant = settings.rate_time_constant
        self.threshold = settings.contact_threshold
        self.guard = settings.safety.guard_force
        self.horizon = settings.safety.guard_horizon
        z = np.zeros(B)
        self.rate, self.force_prev, self.gain, self.delta, self.ddelta = z.copy(), z.copy(), z.copy(), z.copy(), z.copy()
        self.e, self.de = z.copy(), z.copy()  # the filter's state, relative to its base
        self.anchor, self.danchor = z.copy(), z.copy()
        self.anchored = np.zeros(B, dtype=bool)
        self.paced = np.zeros(B, dtype=bool)  # the anchor moved at the approach limit in the last step
        self.zeta_ref_prev = self.dzeta_ref_prev = self.base = self.dbase = None
        self.zeta_free = np.full(B, -math.inf)  # the last contact-point height seen out of contact
        self.touched = np.zeros(B, dtype=bool)
        self.closed = np.zeros(B, dtype=bool)  # the closing detector's state (closure_step)
        self.gap_extreme = np.full(B, math.inf)
        self.engaged = np.zeros(B, dtype=bool)  # the last step controlled the force (closed, F_ref > 0)
        self.at_bound = np.zeros(B, dtype=bool)  # the filter's output at force_control.max_offset_m

    def step(self, force, zeta, force_ref, zeta_ref, dzeta_ref):
        dt = self.dt
        shape = self.gain.shape
        force, zeta, force_ref, zeta_ref, dzeta_ref = (v if isinstance(v, np.ndarray) and v.shape == shape
                                                       else np.broadcast_to(np.asarray(v, dtype=float), shape)
                                                       for v in (force, zeta, force_ref, zeta_ref, dzeta_ref))
        if self.zeta_ref_prev is None:
            self.zeta_ref_prev, self.dzeta_ref_prev = zeta_ref.copy(), dzeta_ref.copy()
            self.base, self.dbase = zeta_ref.copy(), dzeta_ref.copy()
        self.rate = rate_filter_step(self.rate, force, self.force_prev, dt, self.time_constant)
        self.force_prev = force
        contact = force > self.threshold
        self.zeta_free = np.where(contact, self.zeta_free, zeta)
        self.touched |= contact
        gain_before = self.gain
        self._before = (self.gain, self.e, self.de, self.delta, self.ddelta, self.base, self.dbase)
        self.closed, self.gap_extreme = closure_step(self.closed, self.zeta_surface - zeta_ref, self.gap_extreme,
                                                      self.engage_distance, self.hysteresis)
        closed = self.engaged = self.closed & (force_ref > 0)
        control = self.fuzzy & closed
        safe_ref = np.where(force_ref > 0, force_ref, 1.0)
        gain = self.gain
        if control.any():
            pushing = control & contact
            # Out of contact G grows only where the anchor is not itself paced at the approach limit:
            # both at once met the surface about twice as fast as paced (1 N on 1.5-2.3 kN/m: ~19
            # mm/s instead of 11, overshooting 3-8.5 %).
            rate_g = np.where(pushing | self.paced, 0.0, self.approach_rate / safe_ref)
            if pushing.any():
                e = (force_ref - force) / (self.system.error.scale * safe_ref)
                r = self.rate / (self.system.rate.scale * safe_ref)
                rate_g = np.where(pushing, self.system.gain.scale * fuzzy_block(self.system, pushing, e, r), rate_g)
            gain = np.where(control, _clip(gain + dt * rate_g, self.gain_min, self.gain_max), gain)
        f_in = np.where(closed, filter_input(gain, force_ref, force), -force)
        # The filter's output e is relative to a base: the reference while open (e = d), an anchor
        # while the force is controlled (closed: fuzzy or pure impedance). Re-based where the mode
        # changes, so the modified reference is continuous.
        zr_prev, dzr_prev = self.zeta_ref_prev, self.dzeta_ref_prev
        start = closed & ~self.anchored
        anchor = np.where(start, np.where(self.fuzzy, np.minimum(zr_prev, self.zeta_surface), zr_prev), self.anchor)
        base = np.where(closed, anchor, zr_prev)
        dbase = np.where(closed, self.danchor, dzr_prev)
        e = self.e + self.base - base
        de = self.de + self.dbase - dbase
        (p00, p01), (p10, p11) = self.phi
        g0, g1 = self.gam
        e_next, de = p00 * e + p01 * de + g0 * f_in, p10 * e + p11 * de + g1 * f_in
        # Under force control the filter's output moves at most offset_speed and stays within
        # max_offset of the anchor; where it is held there, G may not grow (anti-windup).
        step = self.offset_speed * dt
        bounded = _clip(_clip(e_next, e - step, e + step), -self.max_offset, self.max_offset)
        limited = control & (bounded != e_next)
        e = np.where(control, bounded, e_next)
        de = np.where(limited, _clip(de, -self.offset_speed, self.offset_speed) * (np.abs(bounded) < self.max_offset),
                      de)
        gain = np.where(limited, np.minimum(gain, gain_before), gain)
        self.at_bound = control & (np.abs(e) >= self.max_offset)
        # The anchor follows the reference towards the surface never faster than the approach
        # limit; under fuzzy control never past the surface and never back (pure impedance follows
        # the reference past it, and back at once).
        reach = anchor + self.approach_limit * dt
        target = np.where(self.fuzzy, np.minimum(zeta_ref, self.zeta_surface), zeta_ref)
        new = np.minimum(target, reach)
        new = np.where(self.fuzzy, np.maximum(anchor, new), new)
        danchor = np.where(new == zeta_ref, dzeta_ref, np.where(new == reach, self.approach_limit, 0.0))
        self.paced = closed & (new == reach) & (new != zeta_ref) & (new > anchor)
        anchor = np.where(closed, new, anchor)
        danchor = np.where(closed, danchor, 0.0)
        base = np.where(closed, anchor, zeta_ref)
        dbase = np.where(closed, danchor, dzeta_ref)
        d, dd = base + e - zeta_ref, dbase + de - dzeta_ref
        # The guard.
        predicted = predicted_force(force, self.rate, self.horizon)
        held = self.touched & contact & (predicted > self.guard)
        if held.any():
            d_max = guard_retreat(zeta, force, predicted, self.zeta_free, self.guard) - zeta_ref
            held &= d > d_max
            d = np.where(held, np.minimum(d, d_max), d)
            dd = np.where(held, np.minimum(dd, -dzeta_ref), dd)
            gain = np.where(held, np.minimum(gain, gain_before), gain)
        self.gain = gain
        self.delta, self.ddelta = d, dd
        self.e, self.de = d + zeta_ref - base, dd + dzeta_ref - dbase
        self.anchor, self.danchor, self.anchored = anchor, danchor, closed
        self.base, self.dbase = base, dbase
        self.zeta_ref_prev, self.dzeta_ref_prev = zeta_ref, dzeta_ref
        return d, dd, held

    def hold(self, runs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Undo the last step's filter and gain for the runs `runs` (B,) bool, whose modified reference
        the strokes could not follow (anti-windup: the filter may not run away past what the legs can
        do); returns the (d, d') they keep, relative to the new reference."""
        gain, e, de, _, _, base, dbase = self._before
        self.gain = np.where(runs, np.minimum(self.gain, gain), self.gain)
        # keep the modified reference where it was: x = base + e of the step before
        x_prev, xd_prev = base + e, dbase + de
        self.e = np.where(runs, x_prev - self.base, self.e)
        self.de = np.where(runs, np.minimum(xd_prev - self.dbase, self.de), self.de)
        self.delta = np.where(runs, self.base + self.e - self.zeta_ref_prev, self.delta)
        self.ddelta = np.where(runs, self.dbase + self.de - self.dzeta_ref_prev, self.ddelta)
        return self.delta, self.ddelta


# --- data/control.toml --------------------------------------------------------------------------

def _fuzzy_variable(sec: Section, name: str, n_terms: int) -> FuzzyVariable:
    var = FuzzyVariable(name=name, peaks=tuple(sec.numbers("peaks")), resolution=sec.integer("resolution", low=3),
                        scale=sec.number("scale", low=0.0, low_open=True))
    problem = check_variable(var, n_terms)
    if problem:
        raise sec.fail("resolution" if "grid" in problem or "resolution" in problem else
                       "scale" if "scale" in problem else "peaks", problem)
    return snap_to_grid(var)


def load_control(path: str | Path | None = None) -> ControlSettings:
    """The controller settings: data/control.toml, with the file `path` (a user's settings, any
    subset of its keys) layered over it (jawcore.settings.layer).

    Unknown keys (with a suggestion), wrong types or non-physical values raise InputError
    naming the file and the key. Every default is the shipped file's.
    """
    doc = read_toml(DEFAULT_CONTROL, "controller TOML file")
    path = Path(path) if path is not None else DEFAULT_CONTROL
    if path.resolve() != DEFAULT_CONTROL.resolve():
        doc = layer(doc, read_toml(path, "controller TOML file"), str(path))
    doc = Section(path, doc)
    pid_s = doc.section("pid")
    pid = PidGains(p=pid_s.number("p_n_per_m", low=0.0, low_open=True),
                   i=pid_s.number("i_n_per_m_s", low=0.0),
                   d=pid_s.number("d_n_s_per_m", low=0.0))
    imp_s = doc.section("impedance")
    imp = ImpedanceParams(mass=imp_s.number("mass_n_s2_per_m", low=0.0, low_open=True),
                          damping=imp_s.number("damping_n_s_per_m", low=0.0),
                          stiffness=imp_s.number("stiffness_n_per_m", low=0.0, low_open=True),
                          min_damping_ratio=imp_s.number("min_damping_ratio", low=0.0),
                          lag_damping=imp_s.number("lag_damping", low=0.0))

    fz = doc.section("fuzzy")
    terms = fz.strings("terms")
    if len(terms) < 2 or len(set(terms)) != len(terms):
        raise fz.fail("terms", "must be at least two distinct names")
    rules_raw = fz.raw("rules")
    if (not isinstance(rules_raw, list) or len(rules_raw) != len(terms)
            or any(not isinstance(row, list) or len(row) != len(terms) for row in rules_raw)):
        raise fz.fail("rules", f"must be {len(terms)} rows of {len(terms)} term names")
    rules = []
    for i, row in enumerate(rules_raw):
        bad = [c for c in row if c not in terms]
        if bad:
            raise fz.fail("rules", f"row {i + 1} ({terms[i]}): unknown term {bad[0]!r}")
        rules.append(tuple(terms.index(c) for c in row))
    system = FuzzySystem(terms=tuple(terms),
                         error=_fuzzy_variable(fz.section("force_error"), "force_error", len(terms)),
                         rate=_fuzzy_variable(fz.section("rate_of_force"), "rate_of_force", len(terms)),
                         gain=_fuzzy_variable(fz.section("gain_rate"), "gain_rate", len(terms)),
                         rules=tuple(rules))

    fc = doc.section("force_control")
    gain_min = fc.number("gain_min", low=0.0)
    force_control = ForceControl(engage_distance=fc.number("engage_distance_m", low=0.0),
                                 approach_speed=fc.number("approach_speed_m_s", low=0.0),
                                 release_distance=fc.number("release_distance_m", low=0.0),
                                 gain_min=gain_min, gain_max=fc.number("gain_max", low=gain_min, low_open=True),
                                 max_offset=fc.number("max_offset_m", low=0.0, low_open=True),
                                 max_offset_speed=fc.number("max_offset_speed_m_s", low=0.0, low_open=True),
                                 approach_time=fc.number("approach_time_s", low=0.0),
                                 min_approach_speed=fc.number("min_approach_speed_m_s", low=0.0, low_open=True))

    sensor = doc.section("force_sensor")
    tau = sensor.number("rate_time_constant_s", low=0.0)
    threshold = sensor.number("contact_threshold_n", low=0.0)

    saf = doc.section("safety")
    max_force = saf.number("max_contact_force_n", low=0.0, low_open=True)
    guard_fraction = saf.number("guard_fraction", low=0.0, high=1.0, low_open=True)
    safety = Safety(max_contact_force=max_force, guard_fraction=guard_fraction,
                    max_reference_force=saf.number("max_reference_force_n", low=0.0, high=guard_fraction * max_force,
                                                   low_open=True, high_open=True),
                    impact_force=saf.number("impact_force_n", low=0.0, low_open=True),
                    guard_horizon=saf.number("guard_horizon_s", low=0.0),
                    stroke_margin=saf.number("stroke_margin_m", low=0.0))

    sim = doc.section("simulation")
    dt = sim.number("time_step_s", low=0.0, high=0.05, low_open=True)
    every = sim.integer("dynamics_update_steps", low=1)
    dt_ref = sim.number("reference_time_step_s", low=0.0, high=dt, low_open=True)
    phase = sim.number("contact_substep_phase_rad", low=0.0, high=1.0, low_open=True)
    max_sub = sim.integer("max_substeps", low=1)
    doc.finish()
    if not math.isfinite(tau):
        raise sensor.fail("rate_time_constant_s", "must be finite")
    return ControlSettings(source=str(path), pid=pid, impedance=imp, fuzzy=system, force_control=force_control,
                           rate_time_constant=tau,
                           contact_threshold=threshold, safety=safety, time_step=dt,
                           dynamics_update_steps=every, reference_time_step=dt_ref,
                           contact_substep_phase=phase, max_substeps=max_sub)
