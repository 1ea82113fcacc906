"""The controller (paper Sec. III, Figs. 3-5): PID per actuator, impedance filter, fuzzy-tuned gain.

Signal flow each control step (one time step dt):

  force sensor F  ──▶ rate of force dF/dt (filtered difference)
  (F_ref - F, dF/dt) ──▶ fuzzy block ──▶ dG/dt ──▶ integrator ──▶ filter gain G      [fuzzy mode only]
  G F_ref - F ──▶ impedance filter (eq. 8, z only) ──▶ offset d of the z reference
  safety: d capped where the estimated force reaches the guard (force_guard_depth)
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

from .fuzzy import FuzzySystem, FuzzyVariable, check_variable, evaluate, snap_to_grid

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
    """Eq. 8 / Table I along z: mass N s^2/m, damping N s/m, stiffness N/m."""

    mass: float
    damping: float
    stiffness: float


@dataclass(frozen=True)
class Safety:
    """The safety layer.

    max_contact_force: N, the contact force is held below it. guard_fraction: the
    modified reference is capped where the estimated force reaches this fraction of the
    maximum (the rest is margin for the position loop's lag). stroke_margin: m, the
    reference leg lengths stay this far inside the stroke limits.
    """

    max_contact_force: float
    guard_fraction: float
    stroke_margin: float

    @property
    def guard_force(self) -> float:
        return self.guard_fraction * self.max_contact_force


@dataclass(frozen=True)
class ForceControl:
    """When the force is controlled (ForceLoop, closure_step): engage_distance m, approach_speed
    m/s, release_distance m."""

    engage_distance: float
    approach_speed: float
    release_distance: float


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

def closure_step(closed: bool, gap: float, extreme: float, engage_distance: float,
                 hysteresis: float) -> tuple[bool, float]:
    """One step of the closing detector: is the reference "closed" onto the surface?

    gap: how far the reference is from the surface along its normal (m; <= 0 at or past it).
    extreme: the detector's memory (m; math.inf at the start): while closed, the closest
    approach of this closed phase; while open, the farthest retreat since the last one.
    Closes when the gap is within engage_distance and the reference has come back at least
    `hysteresis` from its farthest retreat (at once at the start); opens when the reference
    has moved `hysteresis` away from its closest approach (taken as the surface itself when
    it went past it, so a reference held past the surface stays closed). Returns the new
    (closed, extreme). The hysteresis keeps noise on a recorded pose from toggling it.
    """
    if closed:
        if gap < extreme:
            extreme = gap
        if gap > max(extreme, 0.0) + hysteresis:
            return False, gap
        return True, extreme
    if gap > extreme:
        extreme = gap
    if gap <= engage_distance and gap < extreme - hysteresis:
        return True, gap
    return False, extreme


# --- the safety layer -----------------------------------------------------------------------------

#: Below this penetration (m) the force guard's stiffness estimate is not trusted.
GUARD_MIN_PENETRATION = 2e-4


def force_guard_depth(force: float, penetration: float, guard_force: float, min_penetration: float) -> float:
    """How deep (m, along the surface normal, from where contact began) the modified reference
    may go so the force stays at or below `guard_force`: the surface stiffness is estimated as
    the secant F / penetration. Infinite while the penetration is below `min_penetration` (m),
    where the estimate is not yet reliable and the force is small anyway."""
    if penetration > min_penetration and force > 0:
        return guard_force * penetration / force
    return math.inf


class ForceLoop:
    """The force side of the controller for one run, one sample per step, in plain floats.

    Each `step` takes the sensed normal force F (N), the contact point's height along the
    surface normal zeta = side * z (m), the reference force and the reference height and
    rate along the normal, and returns the filter offset d (m, into the surface), its rate
    d' (m/s) and whether the safety layer held the reference this step. Pure impedance
    (fuzzy=False) keeps G = 0. The state (rate of force, G, filter, guard) lives here.

    Closed phases (module docstring): `closure_step` on the reference's distance from the
    surface `zeta_surface` (= side * z_e). Closed (and F_ref > 0): the filter input is
    G F_ref - F; in contact the fuzzy block drives G, out of contact G grows at
    K v_approach / F_ref (the guarded approach). Open: the filter input is -F and G is held
    for the next closing. `engaged` says whether the last step controlled the force.
    """

    def __init__(self, settings: ControlSettings, fuzzy: bool, dt: float, zeta_surface: float = math.inf):
        self.system = settings.fuzzy
        self.fuzzy = fuzzy
        self.dt = dt
        self.zeta_surface = zeta_surface
        fc = settings.force_control
        self.engage_distance = fc.engage_distance
        self.approach_rate = settings.impedance.stiffness * fc.approach_speed  # x 1/F_ref: dG/dt, 1/s
        self.hysteresis = fc.release_distance
        Phi, Gam = impedance_discretisation(settings.impedance, dt)
        self.phi = Phi.tolist()
        self.gam = Gam.tolist()
        self.time_constant = settings.rate_time_constant
        self.threshold = settings.contact_threshold
        self.guard = settings.safety.guard_force
        self.rate = 0.0
        self.force_prev = 0.0
        self.gain = 0.0
        self.delta = 0.0
        self.ddelta = 0.0
        self.touched = False
        self.zeta_touch = 0.0
        self.depth_cap = math.inf
        self.closed = False  # the closing detector's state (closure_step)
        self.gap_extreme = math.inf
        self.engaged = False  # the last step controlled the force (closed, F_ref > 0)

    def step(self, force: float, zeta: float, force_ref: float, zeta_ref: float,
             dzeta_ref: float) -> tuple[float, float, bool]:
        dt = self.dt
        self.rate = rate_filter_step(self.rate, force, self.force_prev, dt, self.time_constant)
        self.force_prev = force
        contact = force > self.threshold
        if contact and not self.touched:
            self.touched = True
            self.zeta_touch = zeta  # where the surface was found (conservative by < one step)
        gain_before = self.gain
        self.closed, self.gap_extreme = closure_step(self.closed, self.zeta_surface - zeta_ref, self.gap_extreme,
                                                     self.engage_distance, self.hysteresis)
        closed = self.engaged = self.closed and force_ref > 0
        if self.fuzzy and closed:
            if contact:
                self.gain += dt * gain_rate(self.system, force_ref, force_ref - force, self.rate)
            else:
                self.gain += dt * self.approach_rate / force_ref
        f_in = filter_input(self.gain, force_ref, force) if closed else -force
        (p00, p01), (p10, p11) = self.phi
        g0, g1 = self.gam
        d, dd = self.delta, self.ddelta
        d, dd = p00 * d + p01 * dd + g0 * f_in, p10 * d + p11 * dd + g1 * f_in
        held = False
        if self.touched:
            depth = force_guard_depth(force, zeta - self.zeta_touch, self.guard, GUARD_MIN_PENETRATION)
            if depth < math.inf:
                self.depth_cap = depth
            d_max = self.zeta_touch + self.depth_cap - zeta_ref
            if d > d_max:
                held = True
                d = d_max
                dd = min(dd, -dzeta_ref)
                self.gain = min(self.gain, gain_before)  # anti-windup: G may not grow while held
        self.delta, self.ddelta = d, dd
        return d, dd, held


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
                          stiffness=imp_s.number("stiffness_n_per_m", low=0.0, low_open=True))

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
    force_control = ForceControl(engage_distance=fc.number("engage_distance_m", low=0.0),
                                 approach_speed=fc.number("approach_speed_m_s", low=0.0),
                                 release_distance=fc.number("release_distance_m", low=0.0))

    sensor = doc.section("force_sensor")
    tau = sensor.number("rate_time_constant_s", low=0.0)
    threshold = sensor.number("contact_threshold_n", low=0.0)

    saf = doc.section("safety")
    safety = Safety(max_contact_force=saf.number("max_contact_force_n", low=0.0, low_open=True),
                    guard_fraction=saf.number("guard_fraction", low=0.0, high=1.0, low_open=True),
                    stroke_margin=saf.number("stroke_margin_m", low=0.0))

    sim = doc.section("simulation")
    dt = sim.number("time_step_s", low=0.0, high=0.05, low_open=True)
    every = sim.integer("dynamics_update_steps", low=1)
    dt_ref = sim.number("reference_time_step_s", low=0.0, high=dt, low_open=True)
    doc.finish()
    if not math.isfinite(tau):
        raise sensor.fail("rate_time_constant_s", "must be finite")
    return ControlSettings(source=str(path), pid=pid, impedance=imp, fuzzy=system, force_control=force_control,
                           rate_time_constant=tau,
                           contact_threshold=threshold, safety=safety, time_step=dt,
                           dynamics_update_steps=every, reference_time_step=dt_ref)
