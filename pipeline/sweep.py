"""`jawlab sweep SCENARIO --grid KEY=START:STOP:N[:log] ... [--out DIR]`: one scenario over a grid.

Each grid key sets one value of the scenario (GRID_KEYS: the surface's stiffness and height, the
reference force, the sinusoid's frequency and amplitude); the grid is their product, and every
point runs twice, fuzzy-tuned and pure impedance. The runs are simulated in batches (one
closed loop over many runs, replay.simulate; runs whose surfaces need the same sub-steps
together). Writes DIR (default out/sweep/<scenario>) as one set: sweep.parquet and sweep.csv
(one row per point and control: the grid values, then the step-response figures of each run),
heatmaps of steady-state error, overshoot against the reference, RMS error and peak force
(<figure>.png, over the first two grid keys, fuzzy beside pure impedance; with more keys, the
worst over the others), and sweep.rrd (every run's figures over a `run` index, and the heatmaps).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from jawcore.atomic import ResultSet
from jawcore.errors import InputError

#: Grid keys: what each sets in the scenario, its unit (as given on the command line), and the
#: factor to SI.
GRID_KEYS = {
    "stiffness": ("contact.stiffness_n_per_m", "N/m", 1.0),
    "surface_z": ("contact.surface_z_m", "mm", 1e-3),
    "force": ("force.reference_n", "N", 1.0),
    "sine_frequency": ("reference.sine_frequency_hz", "Hz", 1.0),
    "sine_amplitude": ("reference.sine_amplitude_m", "mm", 1e-3),
}
#: The figures a sweep tabulates and draws (metrics.json's names).
FIGURES = ("steady_state_error_n", "overshoot_vs_reference_pct", "rms_error_n", "peak_force_n")
CONTROLS = ("fuzzy", "impedance")
#: Runs simulated in one batch at most (memory: ~50 kB of records per run and second).
BATCH = 250


@dataclass(frozen=True)
class Grid:
    """One grid axis: key (GRID_KEYS), values in the command line's unit."""

    key: str
    values: np.ndarray

    @property
    def column(self) -> str:
        unit = GRID_KEYS[self.key][1].replace("/", "_per_").lower()
        return f"{self.key}_{unit}"


def parse_grid(text: str) -> Grid:
    """KEY=START:STOP:N[:log] -> Grid; InputError (naming --grid) for anything else."""
    from jawcore.settings import suggestion

    key, sep, spec = text.partition("=")
    key = key.strip()
    if not sep:
        raise InputError(f"--grid {text!r}: expected KEY=START:STOP:N[:log] (e.g. stiffness=300:3000:10:log)")
    if key not in GRID_KEYS:
        raise InputError(f"--grid {text!r}: unknown key '{key}'{suggestion(key, GRID_KEYS)} "
                         f"(keys: {', '.join(GRID_KEYS)})")
    parts = spec.split(":")
    if len(parts) not in (3, 4) or (len(parts) == 4 and parts[3] not in ("log", "lin")):
        raise InputError(f"--grid {text!r}: expected {key}=START:STOP:N[:log]")
    try:
        start, stop, n = float(parts[0]), float(parts[1]), int(parts[2])
    except ValueError:
        raise InputError(f"--grid {text!r}: START and STOP must be numbers, N an integer") from None
    if n < 1 or not (math.isfinite(start) and math.isfinite(stop)):
        raise InputError(f"--grid {text!r}: N must be >= 1 and START, STOP finite")
    if len(parts) == 4 and parts[3] == "log":
        if start <= 0 or stop <= 0:
            raise InputError(f"--grid {text!r}: a log grid needs START and STOP > 0")
        values = np.geomspace(start, stop, n)
    else:
        values = np.linspace(start, stop, n)
    return Grid(key, values)


def point_scenario(base, key: str, value: float):
    """The scenario with grid key `key` set to `value` (the command line's unit)."""
    si = value * GRID_KEYS[key][2]
    if key == "stiffness":
        return base.with_surface(stiffness=si)
    if key == "surface_z":
        return base.with_surface(z=si)
    if key == "force":
        return dataclasses.replace(base, force_ref=si)
    if base.reference is None:
        raise InputError(f"{base.source}: has no [reference] motion for --grid {key}")
    field = {"sine_frequency": "sine_frequency", "sine_amplitude": "sine_amplitude"}[key]
    return dataclasses.replace(base, reference=dataclasses.replace(base.reference, **{field: si}))


@dataclass(frozen=True)
class SweepResult:
    """The sweep's table (a dict of columns, one row per point and control), its grid, and the
    files written; wall_seconds of the simulations alone."""

    table: dict
    grids: list[Grid]
    files: list[Path]
    runs: int
    wall_seconds: float


def simulate_points(robot, settings, scenarios: list, references: list, fork: bool | None = None) -> list[dict]:
    """The metrics of every scenario (its reference motion in `references`, one Reference object
    shared by the scenarios that move alike), simulated in batches of runs that need the same
    sub-steps; every other batch in a forked helper process, on the second core (pipeline.forked).
    The batches are the same either way, so are the figures. fork: pipeline.forked.Helper's."""
    from replay.kinematics import pose_to_matrix
    from replay.simulate import _batch, contact_substeps

    from . import forked

    dt = scenarios[0].time_step or settings.time_step
    first = references[0]
    p0, R0 = pose_to_matrix(first.pose[:1])
    groups: dict[int, list[int]] = {}
    for i, s in enumerate(scenarios):
        b = _batch([s], first.time[:1])
        n = int(contact_substeps(robot, settings, b, p0, R0, dt, [s.source])[0])
        groups.setdefault(n, []).append(i)
    chunks = [members[a:a + BATCH] for members in groups.values() for a in range(0, len(members), BATCH)]
    out: list[dict | None] = [None] * len(scenarios)
    with forked.helper(fork=fork) as helper:
        theirs = chunks[1::2]
        if theirs:
            helper.submit(simulate_batches, robot, settings, scenarios, references, theirs)
        done = simulate_batches(robot, settings, scenarios, references, chunks[::2])
        if theirs:
            done.update(helper.result())
    for i, metrics in done.items():
        out[i] = metrics
    return out


def simulate_batches(robot, settings, scenarios: list, references: list, batches: list[list[int]]) -> dict[int, dict]:
    """{scenario index: its metrics} of the batches (lists of indices into `scenarios`), each one closed loop."""
    from .replay_run import simulate_or_refuse

    done = {}
    for chunk in batches:
        for i, r in zip(chunk, simulate_or_refuse(robot, settings, [scenarios[i] for i in chunk],
                                                  references=[references[i] for i in chunk])):
            done[i] = r.metrics
    return done


def sweep(scenario: str | Path, grids: list[Grid], out: str | Path | None = None,
          overwrite: bool = False) -> SweepResult:
    """Run `scenario` over the product of `grids`, fuzzy and pure impedance, and write the set
    (module docstring; overwrite: replace files in `out` that jawlab did not write there). Every
    point is built and checked before anything runs."""
    import itertools
    import time

    from replay.control import load_control
    from replay.robot import load_robot
    from replay.scenario import load_scenario
    from replay.simulate import motion_reference

    if not grids:
        raise InputError("--grid: give at least one (e.g. --grid stiffness=300:3000:10:log)")
    keys = [g.key for g in grids]
    if len(set(keys)) != len(keys):
        raise InputError(f"--grid: a key given twice ({', '.join(keys)})")
    base = load_scenario(scenario)
    if base.reference is None or base.surface is None:
        raise InputError(f"{base.source}: a sweep needs a scenario with its own [reference] motion and surface")
    robot = load_robot(base.robot_file)
    settings = load_control(base.control_file)
    dest = Path(out) if out is not None else Path("out") / "sweep" / base.name
    names = ["sweep.parquet", "sweep.csv", "sweep.rrd"] + [f"{f}.png" for f in FIGURES]
    points = list(itertools.product(*[g.values.tolist() for g in grids]))
    scenarios, rows, references = [], [], []
    dt = base.time_step or settings.time_step
    motions = {}  # one reference per distinct motion (a grid of surfaces and forces has one)
    for point in points:
        s = base
        for g, v in zip(grids, point):
            s = point_scenario(s, g.key, v)
        if (s.reference, s.duration) not in motions:  # every motion within the robot's limits, before any run
            motions[s.reference, s.duration] = motion_reference(robot, s, dt)
        for control in CONTROLS:
            scenarios.append(dataclasses.replace(s, control=control))
            rows.append((point, control))
            references.append(motions[s.reference, s.duration])
    with ResultSet(dest, "sweep", overwrite=overwrite, expected=names) as rs:
        t0 = time.perf_counter()
        metrics = simulate_points(robot, settings, scenarios, references)
        wall = time.perf_counter() - t0
        table = {g.column: np.array([p[i] for p, _ in rows]) for i, g in enumerate(grids)}
        table["control"] = np.array([c for _, c in rows])
        for f in FIGURES + ("final_force_n", "settling_time_vs_reference_s"):
            table[f] = np.array([np.nan if m[f] is None else m[f] for m in metrics], dtype=float)
        table["reached"] = np.array([m["reached"] for m in metrics])
        table["force_limited"] = np.array([m["force_limited"] for m in metrics])
        table["stopped"] = np.array([m["stopped"] for m in metrics])
        _write_table(rs, table, base, grids)
        pngs = [heatmap(rs.path(f"{f}.png"), table, grids, f) for f in FIGURES]
        from .rerun_log.robot import write_sweep_recording

        write_sweep_recording(rs.path("sweep.rrd"), table, [g.column for g in grids], FIGURES, pngs, base.name)
    return SweepResult(table=table, grids=grids, files=[rs.dest / n for n in names], runs=len(scenarios),
                       wall_seconds=wall)


def _write_table(rs: ResultSet, table: dict, base, grids: list[Grid]) -> None:
    import pyarrow as pa
    import pyarrow.csv as pacsv
    import pyarrow.parquet as pq

    arrow = pa.table(table)
    units = {g.column: GRID_KEYS[g.key][1] for g in grids}
    units.update({"steady_state_error_n": "N", "overshoot_vs_reference_pct": "%", "rms_error_n": "N",
                  "peak_force_n": "N", "final_force_n": "N", "settling_time_vs_reference_s": "s"})
    meta = {b"jawlab.scenario": base.source.encode(),
            b"jawlab.units": repr(units).replace("'", '"').encode()}
    pq.write_table(arrow.replace_schema_metadata(meta), rs.path("sweep.parquet"))
    pacsv.write_csv(arrow, rs.path("sweep.csv"))


def heatmap(path: Path, table: dict, grids: list[Grid], figure: str) -> Path:
    """A PNG of `figure` over the first two grid keys (the worst over any others), fuzzy beside
    pure impedance; a line per control for a one-key grid."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(CONTROLS), figsize=(5.2 * len(CONTROLS), 4.2), squeeze=False)
    worst = (lambda a: np.nanmax(np.abs(a))) if figure == "steady_state_error_n" else np.nanmax
    for ax, control in zip(axes[0], CONTROLS):
        mine = table["control"] == control
        g0 = grids[0]
        if len(grids) == 1:
            ax.plot(g0.values, table[figure][mine], marker="o")
            ax.set_xlabel(g0.column)
            ax.set_ylabel(figure)
        else:
            g1 = grids[1]
            grid = np.full((len(g1.values), len(g0.values)), np.nan)
            for i, x in enumerate(g0.values):
                for j, y in enumerate(g1.values):
                    sel = mine & (table[g0.column] == x) & (table[g1.column] == y)
                    grid[j, i] = worst(table[figure][sel]) if sel.any() else np.nan
            im = ax.pcolormesh(_edges(g0.values), _edges(g1.values), grid, shading="flat")
            fig.colorbar(im, ax=ax, label=figure)
            ax.set_xlabel(g0.column)
            ax.set_ylabel(g1.column)
            for g, setter in ((g0, ax.set_xscale), (g1, ax.set_yscale)):
                if len(g.values) > 2 and np.all(g.values > 0) and np.allclose(np.diff(np.log(g.values)),
                                                                              np.log(g.values[1] / g.values[0])):
                    setter("log")
        ax.set_title(f"{control}: {figure}")
    fig.subplots_adjust(left=0.08, right=0.97, bottom=0.13, top=0.92, wspace=0.3)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def _edges(values: np.ndarray) -> np.ndarray:
    """Cell edges around grid values (geometric for a log grid)."""
    v = np.asarray(values, dtype=float)
    if v.size == 1:
        return np.array([v[0] * 0.9, v[0] * 1.1]) if v[0] else np.array([-0.5, 0.5])
    if np.all(v > 0) and np.allclose(np.diff(np.log(v)), np.log(v[1] / v[0])):
        mid = np.sqrt(v[1:] * v[:-1])
        return np.r_[v[0] ** 2 / mid[0], mid, v[-1] ** 2 / mid[-1]]
    mid = 0.5 * (v[1:] + v[:-1])
    return np.r_[2 * v[0] - mid[0], mid, 2 * v[-1] - mid[-1]]


def run(args) -> int:
    grids = [parse_grid(g) for g in args.grid or []]
    result = sweep(args.scenario, grids, args.out, overwrite=getattr(args, "overwrite", False))
    print(f"sweep of {args.scenario}: {result.runs} runs ({len(result.table['control']) // len(CONTROLS)} points x "
          f"fuzzy and pure impedance) simulated in {result.wall_seconds:.3g} s "
          f"({result.runs / max(result.wall_seconds, 1e-9):.3g} runs/s)")
    for control in CONTROLS:
        mine = result.table["control"] == control
        print(f"  {control:9s} reached {int(result.table['reached'][mine].sum())} of {int(mine.sum())}; worst "
              f"overshoot {np.nanmax(result.table['overshoot_vs_reference_pct'][mine]):.3g} %, peak force "
              f"{np.nanmax(result.table['peak_force_n'][mine]):.3g} N")
    print("written: " + ", ".join(str(f) for f in result.files))
    return 0
