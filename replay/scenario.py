"""Scenarios (data/scenarios/*.toml): what the robot is asked to do, and the metrics of a run.

A scenario names the control mode (pure impedance, Fig. 12, or fuzzy-tuned impedance,
Figs. 13-14), the reference force, the contact surface (eq. 9) and the platform's
reference motion: it starts at rest at `start_z_m` (x, y and rotations at home), moves
smoothly to `target_z_m` over `ramp_s`, with an optional sinusoid in z that fades in over
the same ramp. With a jaw trajectory (`jawlab replay --trajectory`) that motion replaces
the [reference] table. Every file is read strictly (config.Section): unknown keys and
missing values are InputErrors naming the file and the key.

Metrics (DESIGN.md, metrics.json). The step-response figures (Figs. 12-14: a force step, or
a moving reference, pressed on to the end of the run), with F the contact force, F_ref the
reference and "final" the mean force over the last `final_window_s` of the run:
- steady_state_error_n: F_ref - final (signed: positive means the force stays short);
- overshoot_pct: (max F - final) / final * 100, after first contact (0 if none);
- settling_time_s: from first contact until F stays within +-2 % of final, for at least the
  final window before the end (None if it never does);
- overshoot_vs_reference_pct, settling_time_vs_reference_s: the same against F_ref (a run that
  settles short of its reference has no settling time against it);
- rms_error_n: RMS of F_ref - F from `transient_s` after the start to the end;
- peak_force_n: max F.
A replayed chewing trajectory leaves the surface every time the jaw opens, so those describe
nothing there; `contact_metrics` describes the contact phases instead (a contact phase is a
run of samples with F > 0; "tracked" samples are those of a contact, at least
`contact_transient_s` after its start, while the reference is closed onto the surface, i.e.
while the reference force is asked for):
- contact_count, contact_fraction (of the run's samples), closed_phase_count (runs of the
  closed reference) and closed_phases_with_contact;
- contact_rms_error_n: RMS of F_ref - F over the tracked samples of all contacts;
  contact_in_band_pct: how many of them are within +-contact_band_pct of F_ref;
- contact_time_to_band_s (median) and contact_time_to_band_max_s: from a contact's start to
  its first sample within the band, over the contacts that got there
  (contacts_reaching_band of contact_count);
- contacts: per contact, start_s, duration_s, peak_force_n, time_to_band_s, rms_error_n.
`short_closings` says why a trajectory makes fewer contacts than it has cycles: the closings
of the reference (its approaches to the surface, each between openings of at least the
release distance, the closing detector's own notion of an opening) that did not close onto
it, short of the engage distance (a smoothing that flattens the chewing leaves those).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from jawcore.errors import InputError
from jawcore.paths import data_file
from jawcore.runs import runs as phase_runs
from jawcore.settings import Section, read_toml, suggestion

from .contact import Surface

CONTROL_MODES = ("fuzzy", "impedance")
SIDES = {"above": 1, "below": -1}


@dataclass(frozen=True)
class ReferenceMotion:
    """The platform's reference z motion (m, s, Hz); x, y and rotations stay at home."""

    start_z: float
    target_z: float
    ramp: float
    sine_amplitude: float
    sine_frequency: float

    def z(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """z (N,) m and dz/dt (N,) m/s at times t (N,) s."""
        t = np.asarray(t, dtype=float)
        if self.ramp > 0:
            u = np.clip(t / self.ramp, 0.0, 1.0)
            s = 0.5 - 0.5 * np.cos(np.pi * u)
            ds = np.where((t > 0) & (t < self.ramp), 0.5 * np.pi / self.ramp * np.sin(np.pi * u), 0.0)
        else:
            s, ds = np.ones_like(t), np.zeros_like(t)
        w = 2.0 * np.pi * self.sine_frequency
        sine, dsine = self.sine_amplitude * np.sin(w * t), self.sine_amplitude * w * np.cos(w * t)
        z = self.start_z + (self.target_z - self.start_z) * s + s * sine
        dz = (self.target_z - self.start_z) * ds + ds * sine + s * dsine
        return z, dz


@dataclass(frozen=True)
class Scenario:
    """A scenario file, validated; SI units.

    control: "fuzzy" or "impedance"; duration: s (None: set by the trajectory replayed);
    force_ref: N (a step at force_step_time, s);
    surface: the contact surface, or None to take it from a trajectory's workspace;
    reference: the platform motion; transient, final_window: s, for the step-response metrics;
    contact_transient: s, contact_band: fraction of F_ref, for the contact-phase metrics;
    time_step: s or None (the controller file's); control_file, robot_file: None for the defaults.
    """

    name: str
    source: str
    description: str
    control: str
    duration: float | None
    force_ref: float
    force_step_time: float
    surface: Surface | None
    surface_side: int
    surface_stiffness: float
    reference: ReferenceMotion | None
    transient: float
    final_window: float
    contact_transient: float
    contact_band: float
    time_step: float | None = None
    control_file: Path | None = None
    robot_file: Path | None = None
    contact_point: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def with_surface(self, z: float | None = None, stiffness: float | None = None) -> Scenario:
        """The same scenario with the surface at `z` (m) and/or of `stiffness` (N/m)."""
        k = self.surface_stiffness if stiffness is None else stiffness
        if z is None:
            if self.surface is None:
                raise InputError(f"{self.source}: the scenario has no contact surface height to keep")
            z = self.surface.z
        surface = Surface(z=float(z), side=self.surface_side, stiffness=float(k), point=self.contact_point)
        return replace(self, surface=surface, surface_stiffness=float(k))

    def force_reference(self, t: np.ndarray) -> np.ndarray:
        """(N,) reference force, N, at times t (N,)."""
        return np.where(np.asarray(t) >= self.force_step_time, self.force_ref, 0.0)


#: The values a scenario takes for the optional keys it does not give.
SCENARIO_DEFAULTS = data_file("scenario.toml")
#: The shipped scenarios, found by name (`jawlab replay fuzzy-10N`).
SCENARIO_DIR = data_file("scenarios")


def _defaults() -> dict:
    doc = Section(SCENARIO_DEFAULTS, read_toml(SCENARIO_DEFAULTS, "scenario defaults file"))
    out = {"description": doc.string("description"),
           "step_time_s": doc.section("force").number("step_time_s", low=0.0),
           "point_m": doc.section("contact").numbers("point_m", 3)}
    ref = doc.section("reference")
    out.update(sine_amplitude_m=ref.number("sine_amplitude_m", low=0.0),
               sine_frequency_hz=ref.number("sine_frequency_hz", low=0.0))
    doc.finish()
    return out


def scenario_names() -> list[str]:
    """The names of the shipped scenarios (data/scenarios/*.toml)."""
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))


def find_scenario(name_or_path: str | Path) -> Path:
    """A scenario file: the path itself if it exists, else the shipped scenario of that name
    (`fuzzy-10N` is data/scenarios/fuzzy-10N.toml); InputError naming the close names otherwise."""
    path = Path(name_or_path)
    if path.exists() or path.suffix == ".toml" or len(path.parts) > 1:
        return path
    shipped = SCENARIO_DIR / f"{path.name}.toml"
    if shipped.is_file():
        return shipped
    raise InputError(f"{name_or_path}: no such scenario file, nor a shipped scenario of that name"
                     f"{suggestion(path.name, scenario_names())} (shipped: {', '.join(scenario_names())})")


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario TOML file (or a shipped scenario's name, find_scenario)."""
    path = find_scenario(path)
    defaults = _defaults()
    doc = Section(path, read_toml(path, "scenario TOML file"))
    name = doc.string("name") if doc.has("name") else path.stem
    description = doc.string("description", defaults["description"])
    control = doc.string("control", choices=CONTROL_MODES)
    # Without a [reference] motion the scenario is for replaying a trajectory, which sets the duration.
    duration = (doc.number("duration_s", low=0.0, low_open=True)
                if doc.has("duration_s") or doc.has("reference") else doc.raw("duration_s", None))
    time_step = doc.number("time_step_s", None, low=0.0, low_open=True) if doc.has("time_step_s") else None
    here = path.resolve().parent

    def file_key(key: str) -> Path | None:
        if not doc.has(key):
            doc.raw(key, None)
            return None
        f = here / doc.string(key)
        if not f.is_file():
            raise doc.fail(key, f"no such file {f}")
        return f

    control_file = file_key("control_file")
    robot_file = file_key("robot_file")

    force = doc.section("force")
    force_ref = force.number("reference_n", low=0.0, low_open=True)
    step_time = force.number("step_time_s", defaults["step_time_s"], low=0.0)

    contact = doc.section("contact")
    side = SIDES[contact.string("side", choices=tuple(SIDES))]
    stiffness = contact.number("stiffness_n_per_m", low=0.0, low_open=True)
    point = np.array(contact.numbers("point_m", 3, defaults["point_m"]))
    surface = None
    if contact.has("surface_z_m"):
        surface = Surface(z=contact.number("surface_z_m"), side=side, stiffness=stiffness, point=point)
    else:
        contact.raw("surface_z_m", None)

    reference = None
    ref = doc.section("reference", optional=True)
    if ref is not None:
        reference = ReferenceMotion(
            start_z=ref.number("start_z_m", low=0.0, low_open=True),
            target_z=ref.number("target_z_m", low=0.0, low_open=True),
            ramp=ref.number("ramp_s", low=0.0),
            sine_amplitude=ref.number("sine_amplitude_m", defaults["sine_amplitude_m"], low=0.0),
            sine_frequency=ref.number("sine_frequency_hz", defaults["sine_frequency_hz"], low=0.0))

    met = doc.section("metrics")
    transient = met.number("transient_s", low=0.0)
    final_window = met.number("final_window_s", low=0.0, low_open=True)
    contact_transient = met.number("contact_transient_s", low=0.0)
    contact_band = met.number("contact_band_pct", low=0.0, low_open=True) / 100.0
    doc.finish()

    if duration is not None and final_window > duration:
        raise met.fail("final_window_s", f"is longer than the run ({duration:g} s)")
    if duration is not None and step_time >= duration:
        raise force.fail("step_time_s", f"is not before the end of the run ({duration:g} s)")
    if reference is not None and surface is not None:
        if surface.side * (reference.start_z - surface.z) > 0:
            raise contact.fail("surface_z_m", f"the platform would start in contact (start_z_m {reference.start_z:g} m "
                                              f"is past the surface at {surface.z:g} m); scenarios start out of contact")
    return Scenario(name=name, source=str(path), description=description, control=control, duration=duration,
                    force_ref=force_ref, force_step_time=step_time, surface=surface, surface_side=side,
                    surface_stiffness=stiffness, reference=reference, transient=transient,
                    final_window=final_window, contact_transient=contact_transient, contact_band=contact_band,
                    time_step=time_step, control_file=control_file,
                    robot_file=robot_file, contact_point=point)


# --- metrics ------------------------------------------------------------------------------------

def first_contact_index(force: np.ndarray, threshold: float = 0.0) -> int | None:
    """Index of the first sample whose force exceeds `threshold` (N), or None."""
    idx = np.flatnonzero(np.asarray(force) > threshold)
    return int(idx[0]) if idx.size else None


def force_metrics(time: np.ndarray, force: np.ndarray, force_ref: np.ndarray, transient: float,
                  final_window: float, band: float = 0.02) -> dict:
    """The force metrics of a run (module docstring): time (N,) s, force and force_ref (N,) N."""
    time = np.asarray(time, dtype=float)
    force = np.asarray(force, dtype=float)
    force_ref = np.asarray(force_ref, dtype=float)
    end = time[-1]
    final_mask = time >= end - final_window
    final = float(np.mean(force[final_mask]))
    i0 = first_contact_index(force)
    out = {
        "steady_state_error_n": float(force_ref[-1] - final),
        "overshoot_pct": 0.0,
        "settling_time_s": None,
        "rms_error_n": None,
        "peak_force_n": float(np.max(force)),
        "final_force_n": final,
        "reference_force_n": float(force_ref[-1]),
        "first_contact_s": None if i0 is None else float(time[i0]),
    }
    after = time >= transient
    if np.any(after):
        out["rms_error_n"] = float(np.sqrt(np.mean((force_ref[after] - force[after]) ** 2)))
    out["overshoot_vs_reference_pct"] = 0.0
    out["settling_time_vs_reference_s"] = None
    if i0 is not None:
        for suffix, target in (("", final), ("_vs_reference", out["reference_force_n"])):
            if target <= 0:
                continue
            out[f"overshoot{suffix}_pct"] = max(0.0, float((np.max(force[i0:]) - target) / target * 100.0))
            out[f"settling_time{suffix}_s"] = settling_time(time, force, i0, target, band, final_window)
    return out


def settling_time(time: np.ndarray, force: np.ndarray, i0: int, target: float, band: float,
                  final_window: float) -> float | None:
    """s from sample i0 (first contact) until the force (N,) stays within +-band of `target` (N),
    or None if it does not stay there for at least the final window before the end (a record
    that ends while an oscillation happens to be inside the band has not settled)."""
    outside = np.flatnonzero(np.abs(force[i0:] - target) > band * abs(target))
    settled = i0 if outside.size == 0 else i0 + outside[-1] + 1
    if settled < len(time) and time[-1] - time[settled] >= final_window:
        return float(time[settled] - time[i0])
    return None


def contact_metrics(time: np.ndarray, force: np.ndarray, force_ref: np.ndarray, closed: np.ndarray,
                    transient: float, band: float, threshold: float = 0.0) -> dict:
    """The contact-phase metrics of a run (module docstring): time (N,) s uniformly sampled,
    force and force_ref (N,) N, closed (N,) bool (the reference closed onto the surface);
    transient s after each contact's start; band: fraction of F_ref; threshold: N, the force
    above which the sensor reports contact."""
    time = np.asarray(time, dtype=float)
    force = np.asarray(force, dtype=float)
    force_ref = np.asarray(force_ref, dtype=float)
    closed = np.asarray(closed, dtype=bool)
    dt = float(time[1] - time[0]) if time.size > 1 else 0.0
    in_band = np.abs(force - force_ref) <= band * force_ref
    contact = force > threshold
    tracked = np.zeros(time.size, dtype=bool)
    contacts = []
    for a, b in phase_runs(contact):
        hit = np.flatnonzero(in_band[a:b])
        mine = np.zeros(time.size, dtype=bool)
        mine[a:b] = (time[a:b] >= time[a] + transient) & closed[a:b]
        tracked |= mine
        err = force_ref[mine] - force[mine]
        contacts.append({"start_s": float(time[a]), "duration_s": (b - a) * dt,
                         "peak_force_n": float(force[a:b].max()),
                         "time_to_band_s": float(time[a + hit[0]] - time[a]) if hit.size else None,
                         "rms_error_n": float(np.sqrt(np.mean(err ** 2))) if err.size else None})
    closed_runs = phase_runs(closed)
    to_band = [c["time_to_band_s"] for c in contacts if c["time_to_band_s"] is not None]
    err = force_ref[tracked] - force[tracked]
    return {
        "contact_count": len(contacts),
        "contact_fraction": float(contact.mean()) if time.size else 0.0,
        "closed_phase_count": len(closed_runs),
        "closed_phases_with_contact": sum(bool(contact[a:b].any()) for a, b in closed_runs),
        "contact_rms_error_n": float(np.sqrt(np.mean(err ** 2))) if err.size else None,
        "contact_in_band_pct": float(100.0 * in_band[tracked].mean()) if err.size else None,
        "contact_time_to_band_s": float(np.median(to_band)) if to_band else None,
        "contact_time_to_band_max_s": float(max(to_band)) if to_band else None,
        "contacts_reaching_band": len(to_band),
        "contact_transient_s": transient,
        "contact_band_pct": 100.0 * band,
        "contacts": contacts,
    }


def short_closings(gap: np.ndarray, closed: np.ndarray, opening: float) -> np.ndarray:
    """Gaps (m) at the closings of a reference that stayed short of the surface (module docstring).

    gap (N,): the reference's distance from the surface along its normal, m (<= 0 past it);
    closed (N,) bool. A closing is a local minimum of the gap with a prominence of at least
    `opening` (m); it is short if it lies outside the closed phases.
    """
    gap = np.asarray(gap, dtype=float)
    if gap.size < 3 or opening <= 0 or not _falls_then_rises(gap):
        return np.zeros(0)
    from scipy.signal import find_peaks  # here: its import is ~0.6 s of a 4 s step's replay, which has no closing

    peaks, _ = find_peaks(-gap, prominence=opening)
    peaks = peaks[~np.asarray(closed, dtype=bool)[peaks]]
    return gap[peaks]


def _falls_then_rises(x: np.ndarray) -> bool:
    """Whether x (N,) falls somewhere and rises somewhere after that: without it x has no local minimum."""
    d = np.diff(x)
    falls = np.flatnonzero(d < 0)
    return bool(falls.size) and bool((d[falls[0]:] > 0).any())


def finite_or_none(value):
    """JSON-safe value: NaN/inf become None; anything but a number is kept."""
    if value is None or isinstance(value, bool) or not isinstance(value, (int, float)):
        return value
    return value if math.isfinite(value) else None
