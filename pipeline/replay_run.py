"""`jawlab replay SCENARIO.toml [--trajectory jaw_pose.parquet] [--out DIR]`.

Runs a scenario (data/scenarios/) on the simulated robot with its force control and writes
DIR/replay.parquet (one row per time step: time_s; the actual, reference and modified
reference platform poses x_mm ... rz_deg, ref_x_mm ..., mod_x_mm ...; leg_length_1_mm ...
leg_length_6_mm, leg_force_1_n ... leg_force_6_n; force_n, force_ref_n; gain, the
fuzzy-tuned filter gain; filter_offset_mm; engaged: the reference was closed onto the
surface, so the force was controlled; force_limited, stroke_limited: the safety layer
acted at that step) and DIR/metrics.json, then prints the metrics.

Which figures apply: a scenario's own motion presses on to the end of the run (a force
step, Figs. 12-13, or a moving reference, Fig. 14), so its step-response figures do; a
replayed trajectory closes onto the surface and opens again, so only its contact-phase
figures (replay.scenario.contact_metrics) describe it. The report says which, and
metrics.json has both (figures_apply).

With --trajectory (a jaw pose table, the columns of jaw_pose.parquet) the platform replays
that motion about its home pose instead of the scenario's [reference] motion, for as long
as the trajectory lasts. The contact surface: --surface (a height in mm about home, or a
workspace.csv whose z limit it is), else the scenario's contact.surface_z_m, else home + the
allowable workspace in z from the workspace.csv beside the trajectory (its max z for a
surface above, its min z for one below).

Every input and the output folder are checked before the simulation starts; the three files
appear together or not at all (jawcore.atomic.ResultSet).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from jawcore import provenance
from jawcore.atomic import ResultSet
from jawcore.errors import InputError
from jawcore.settings import read_toml
from replay.control import load_control
from replay.robot import load_robot
from replay.scenario import Scenario, finite_or_none, load_scenario
from replay.simulate import RunResult, motion_reference, simulate, trajectory_reference

from . import forked
from .files import write_json, write_parquet
from .tables import pose_to_columns

#: The metrics DESIGN.md lists for metrics.json, in its order, then the run's own.
DESIGN_METRICS = ("steady_state_error_n", "overshoot_pct", "settling_time_s", "rms_error_n", "peak_force_n",
                  "sim_seconds", "wall_seconds")


def replay_table(result: RunResult) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """replay.parquet's table, columns by name (mm, degrees, N), and the unit of each column."""
    cols: dict[str, np.ndarray] = {"time_s": result.time}
    cols.update(pose_to_columns(result.pose))
    cols.update(pose_to_columns(result.pose_ref, "ref_"))
    cols.update(pose_to_columns(result.pose_mod, "mod_"))
    for i in range(6):
        cols[f"leg_length_{i + 1}_mm"] = result.leg_lengths[:, i] * 1e3
    for i in range(6):
        cols[f"leg_force_{i + 1}_n"] = result.leg_forces[:, i]
    cols["force_n"] = result.force
    cols["force_ref_n"] = result.force_ref
    cols["gain"] = result.gain
    cols["filter_offset_mm"] = result.offset * 1e3
    cols["engaged"] = result.engaged
    cols["force_limited"] = result.force_limited_steps
    cols["stroke_limited"] = result.stroke_limited_steps
    units = {}
    for name in cols:
        units[name] = ("s" if name == "time_s" else "mm" if name.endswith("_mm") else "deg" if name.endswith("_deg")
                       else "N" if name.endswith("_n") else "1")
    return cols, units


def surface_from_workspace(scenario: Scenario, csv: Path, home_z: float, option: str = "") -> Scenario:
    """The scenario with its surface at home + the allowable workspace limit in z of the workspace
    table `csv` (its max z for a surface above, its min z for one below)."""
    from .tables import read_workspace_csv
    if not csv.is_file():
        raise InputError(f"{option + ' ' if option else ''}{csv}: no such file (a workspace.csv gives the "
                         f"contact surface: its z limit)")
    row = "max" if scenario.surface_side > 0 else "min"
    z_mm = float(read_workspace_csv(csv).loc[row, "z_mm"])
    if not math.isfinite(z_mm):
        raise InputError(f"{csv}: z_mm {row} is not a number")
    return scenario.with_surface(z=home_z + z_mm * 1e-3)


def surface_option(scenario: Scenario, surface: str | Path | float, home_z: float) -> Scenario:
    """`--surface`: a number is the surface height in mm about the home pose; anything else names a
    workspace table whose z limit sets it."""
    try:
        z_mm = float(surface)
    except (TypeError, ValueError):
        return surface_from_workspace(scenario, Path(surface), home_z, "--surface")
    if not math.isfinite(z_mm):
        raise InputError(f"--surface {surface}: must be a finite height in mm (about home) or a workspace.csv")
    return scenario.with_surface(z=home_z + z_mm * 1e-3)


def prepare(scenario_path: str | Path, trajectory: Path | None, surface: str | Path | float | None = None):
    """Load and check everything a run needs: (scenario, robot, settings, reference or None).

    The contact surface: `surface` if given (surface_option), else the scenario's
    contact.surface_z_m, else (with a trajectory) the workspace.csv beside the trajectory."""
    scenario = load_scenario(scenario_path)
    robot = load_robot(scenario.robot_file)
    settings = load_control(scenario.control_file)
    dt = scenario.time_step or settings.time_step
    home_z = float(robot.home_position[2])
    if surface is not None:
        scenario = surface_option(scenario, surface, home_z)
    reference = None
    if trajectory is not None:
        from .tables import read_jaw_pose

        trajectory = Path(trajectory)
        time_s, pose = read_jaw_pose(trajectory)
        reference = trajectory_reference(robot, time_s, pose, dt, str(trajectory))
        if scenario.surface is None:
            csv = trajectory.parent / "workspace.csv"
            if not csv.is_file():
                raise InputError(f"{scenario.source}: contact.surface_z_m is not set, no --surface was given and "
                                 f"there is no workspace.csv beside {trajectory} to take the allowable workspace "
                                 f"in z from")
            scenario = surface_from_workspace(scenario, csv, home_z)
        duration = float(reference.time[-1])
        if scenario.final_window > duration:
            raise InputError(f"{trajectory}: lasts {duration:g} s, shorter than metrics.final_window_s "
                             f"({scenario.final_window:g} s) of {scenario.source}")
        scenario = dataclasses.replace(scenario, duration=duration)
    elif scenario.reference is None:
        raise InputError(f"{scenario.source}: has no [reference] motion: give it a trajectory to replay "
                         f"(--trajectory jaw_pose.parquet)")
    elif scenario.surface is None:
        raise InputError(f"{scenario.source}: missing value 'contact.surface_z_m' (needed without --trajectory "
                         f"or --surface)")
    if reference is None:
        reference = motion_reference(robot, scenario, dt)  # checked against the robot's limits
    return scenario, robot, settings, reference


def metrics_json(result: RunResult, scenario: Scenario, trajectory: bool = False) -> dict:
    """metrics.json: DESIGN.md's metrics first, then the run's own (contact phases, limits,
    surface, step); `trajectory`: the run replayed a trajectory (which figures apply)."""
    m = dict(result.metrics)
    out = {k: finite_or_none(m.pop(k)) for k in DESIGN_METRICS}
    contacts = m.pop("contacts")
    out.update({k: finite_or_none(v) for k, v in m.items()})
    out["contacts"] = [{k: finite_or_none(v) for k, v in c.items()} for c in contacts]
    out.update({"scenario": scenario.name, "control": scenario.control, "transient_s": scenario.transient,
                "figures_apply": "contact phases" if trajectory else "step response",
                "surface_z_m": scenario.surface.z,
                "surface_side": "above" if scenario.surface.side > 0 else "below",
                "surface_stiffness_n_per_m": scenario.surface.stiffness,
                "force_limited_s": result.force_limited_s, "stroke_limited_s": result.stroke_limited_s})
    return out


def _show(value, unit=""):
    if value is None:
        return "never" if unit == " s" else "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    return f"{value:.4g}{unit}"


def _step_lines(metrics: dict) -> list[str]:
    return [
        f"  final force            {_show(metrics['final_force_n'], ' N')}",
        f"  steady-state error     {_show(metrics['steady_state_error_n'], ' N')}",
        f"  overshoot              {_show(metrics['overshoot_pct'], ' %')}",
        f"  settling time (2 %)    {_show(metrics['settling_time_s'], ' s')} after first contact at "
        f"{_show(metrics['first_contact_s'], ' s')}",
        f"  RMS error after {metrics.get('transient_s', 0):g} s   {_show(metrics['rms_error_n'], ' N')}",
    ]


def _contact_lines(metrics: dict) -> list[str]:
    band = metrics["contact_band_pct"]
    lines = [
        f"  closed phases          {metrics['closed_phase_count']} (reference within "
        f"{metrics['engage_distance_m'] * 1e3:g} mm of the surface), contact in {metrics['closed_phases_with_contact']}",
        f"  contacts               {metrics['contact_count']}, {100 * metrics['contact_fraction']:.0f} % of the time",
        f"  time to +-{band:g} % of F_ref  median {_show(metrics['contact_time_to_band_s'], ' s')}, max "
        f"{_show(metrics['contact_time_to_band_max_s'], ' s')} ({metrics['contacts_reaching_band']} of "
        f"{metrics['contact_count']} contacts get there)",
        f"  RMS error in contact   {_show(metrics['contact_rms_error_n'], ' N')}, within +-{band:g} %: "
        f"{_show(metrics['contact_in_band_pct'], ' %')} (closed, from {metrics['contact_transient_s']:g} s "
        f"after each contact's start)",
    ]
    if metrics["short_closing_count"]:
        lines.append(f"  short closings         {metrics['short_closing_count']}: the reference closed and opened "
                     f"again without coming within {metrics['engage_distance_m'] * 1e3:g} mm of the surface "
                     f"(closest {metrics['short_closing_min_gap_m'] * 1e3:.2f} mm short); no contact there "
                     f"(a smoothing that flattened the chewing?)")
    return lines


def format_metrics(metrics: dict) -> str:
    trajectory = metrics.get("figures_apply") == "contact phases"
    lines = [
        f"scenario {metrics['scenario']} ({metrics['control']}), surface at z = {metrics['surface_z_m'] * 1e3:.2f} mm "
        f"({metrics['surface_side']}), k_ez = {metrics['surface_stiffness_n_per_m']:g} N/m",
        f"  reference force        {_show(metrics['reference_force_n'], ' N')}"
        + (" while the jaw is closed onto the surface" if trajectory else ""),
    ]
    if trajectory:
        lines.append("  figures that apply: the contact phases (the trajectory closes onto the surface and opens "
                     "again; the step-response figures of Figs. 12-14 in metrics.json do not describe it)")
    else:
        lines += _step_lines(metrics)
    lines += _contact_lines(metrics)
    lines += [
        f"  peak force             {_show(metrics['peak_force_n'], ' N')} (safety maximum "
        f"{metrics['max_contact_force_n']:g} N; held there: {_show(metrics['force_limited'])})",
        f"  strokes clamped        {_show(metrics['stroke_limited'])} (legs "
        f"{metrics['min_leg_length_m'] * 1e3:.1f}-{metrics['max_leg_length_m'] * 1e3:.1f} mm)",
        f"  simulated {metrics['sim_seconds']:.3g} s in {metrics['wall_seconds']:.3g} s "
        f"(real-time factor {metrics['sim_seconds'] / max(metrics['wall_seconds'], 1e-9):.3g}, "
        f"step {metrics['time_step_s'] * 1e3:g} ms)",
    ]
    return "\n".join(lines)


def metrics_markdown(metrics: dict) -> str:
    """The run's metrics as replay.rrd shows them: what `jawlab replay` prints (format_metrics)."""
    return "#### metrics.json\n\n```\n" + format_metrics(metrics) + "\n```\n"


#: What `jawlab replay` writes, one set (jawcore.atomic.ResultSet).
OUTPUTS = ("replay.parquet", "metrics.json", "replay.rrd")


#: What writing replay.parquet and replay.rrd imports (pipeline.forked.Helper: pandas because pyarrow
#: imports it to convert any numpy array).
WRITER_MODULES = ("pandas", "pyarrow.parquet", "pipeline.rerun_log.robot")


def write_table_and_recording(parquet: Path, table: dict, units: dict, meta: dict, rrd: Path, result: RunResult,
                              scenario: Scenario, robot, metrics: dict) -> None:
    """replay.parquet and replay.rrd of a run (metrics.json's content `metrics`, shown in the recording)."""
    from .rerun_log.robot import robot_run, write_replay_recording

    write_parquet(parquet, table, units, meta)
    write_replay_recording(rrd, robot_run(result, scenario.surface), robot.base_points, robot.platform_points,
                           scenario.name, notes=metrics_markdown(metrics))


@dataclass(frozen=True)
class ReplayResult:
    """What `replay` did: the run (replay.simulate.RunResult), its scenario (with the surface it
    used), robot and controller, metrics.json's content, the report text and the files written."""

    run: RunResult
    scenario: Scenario
    robot: object
    settings: object
    metrics: dict
    report: str
    files: list[Path]


def simulate_or_refuse(robot, settings, scenarios: list, **options) -> list[RunResult]:
    """`replay.simulate.simulate`, with a closed loop that blows up turned into an InputError naming
    the scenario and the controller: the gains, step and surface a user set are what make it
    unstable (the shipped ones are tested stable), so it is their input to change, not a bug."""
    from replay.plant import SimulationDiverged

    try:
        return simulate(robot, settings, scenarios, **options)
    except SimulationDiverged as exc:
        raise InputError(f"{scenarios[0].source}: {exc}: the controller's gains ({settings.source}: [pid], "
                         f"[impedance]) or its [simulation] time_step_s make the loop unstable; "
                         f"lower them") from None


def replay(scenario: str | Path, trajectory: str | Path | None = None, out: str | Path | None = None,
           surface: str | Path | float | None = None, overwrite: bool = False) -> ReplayResult:
    """Run a scenario (a file, or a shipped scenario's name) on the simulated robot and write
    replay.parquet, metrics.json and replay.rrd into `out` (default out/replay/<scenario>) as one set.

    trajectory: a jaw pose table to replay instead of the scenario's own motion; surface: the contact
    surface (surface_option), over the scenario's; overwrite: replace files in `out` that jawlab did not
    write there. Every input and the output folder are checked before the simulation starts;
    InputError names what is wrong."""
    trajectory = Path(trajectory) if trajectory is not None else None
    scenario_, robot, settings, reference = prepare(scenario, trajectory, surface)
    dest = Path(out) if out is not None else Path("out") / "replay" / scenario_.name
    # Every output records the files that set the run up, in full, and the inputs' content.
    recorded = {"scenario": read_toml(scenario_.source, "scenario TOML file"),
                "robot": read_toml(robot.source, "robot TOML file"),
                "control": read_toml(settings.source, "controller TOML file")}
    inputs = [scenario_.source, robot.source, settings.source] + ([trajectory] if trajectory else [])
    with ResultSet(dest, "replay", overwrite=overwrite, expected=OUTPUTS) as rs, \
            provenance.scope(settings=recorded, inputs=provenance.inputs(*inputs)), \
            forked.helper(WRITER_MODULES) as writer:  # imports them on the other core while this one simulates
        result = simulate_or_refuse(robot, settings, [scenario_], references=reference)[0]
        metrics = metrics_json(result, scenario_, trajectory=trajectory is not None)
        table, units = replay_table(result)
        meta = {"scenario": scenario_.source, "control": scenario_.control, "robot": robot.source,
                "controller": settings.source, "trajectory": str(trajectory or ""),
                "surface_z_m": repr(scenario_.surface.z), "surface_side": metrics["surface_side"],
                "surface_stiffness_n_per_m": repr(scenario_.surface.stiffness),
                "time_step_s": repr(result.metrics["time_step_s"]),
                "conventions": "platform poses in the base frame {B}: x y z of the platform origin (mm), "
                               "rx ry rz extrinsic x-y-z Euler angles (deg); leg forces positive extend the leg; "
                               "force_n the normal contact force the platform's sensor reads"}
        write_json(rs.path("metrics.json"), metrics)
        writer.run(write_table_and_recording, rs.path("replay.parquet"), table, units, meta, rs.path("replay.rrd"),
                   result, scenario_, robot, metrics)
    return ReplayResult(run=result, scenario=scenario_, robot=robot, settings=settings, metrics=metrics,
                        report=format_metrics(metrics), files=[rs.dest / name for name in OUTPUTS])


def run(args) -> int:
    from .rerun_log.recording import open_hint

    result = replay(args.scenario, getattr(args, "trajectory", None), getattr(args, "out", None),
                    getattr(args, "surface", None), overwrite=getattr(args, "overwrite", False))
    print(result.report)
    import sys

    m = result.metrics
    if m.get("stopped"):
        print(f"jawlab replay: warning: the robot was stopped at {m['stopped_at_s']:.3f} s: {m['stop_reason']}",
              file=sys.stderr)
    if m.get("reached") is False:
        print(f"jawlab replay: warning: reached: false: {m['not_reached_reason']}", file=sys.stderr)
    parquet, metrics, rrd = result.files
    print(f"written: {parquet}, {metrics}, {rrd}")
    print(open_hint(rrd))
    return 0
