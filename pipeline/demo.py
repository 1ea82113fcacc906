"""`jawlab demo [--out DIR] [--seconds S]`: the whole chain on the sample in data/, with one Rerun recording.

    demo(out="out/demo", *, seconds=None, overwrite=False) -> DemoResult

1. robot: the default robot's report (robot_report);
2. synth: render the sample sessions (data/sample/subject_*.toml: three subjects, each
   chewing differently) with the virtual rig (synth_session.synthesize);
3. calibrate: each session's rig from its board footage (calibrate_session.calibrate);
4. process: markers, jaw pose, workspace, muscles of each session (process.process, which
   writes each session's process.rrd);
5. workspace: the pooled table beside the paper's Table III (workspace_report.pooled_workspace);
6. replay: the longest stretch of chewing with a pose in every sample on the robot with force
   control (replay_run.replay with a trajectory);
7. DIR/demo.rrd: every session (copied from its process.rrd), the robot replaying the
   chewing in step with it, and the pooled table, in one recording.

Each step is the command's function; what the command would print goes to DIR/logs/<step>.txt
and `run` prints a summary. The whole of DIR is one jawcore.atomic.ResultSet, created (and the
folder checked) before the work starts: a run stopped at any moment leaves the previous demo or
the new one, whole, and every path recorded in the files names DIR, never the staging folder.
Layout of DIR: subjects/ (with --seconds: the sample subjects shortened), sessions/<subject>/
(session folders), processed/<subject>/ (process outputs), workspace.csv, trajectory/ (what the
robot replays), replay/, demo.rrd, logs/.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from jawcore.atomic import ResultSet, final_text
from jawcore.errors import InputError

from .files import write_text
from .paths import DATA_DIR
from .progress import stage

if TYPE_CHECKING:
    import pandas as pd

SAMPLE_DIR = DATA_DIR / "sample"
#: The scenario the demo replays the chewing with (force control while the platform chews).
DEMO_SCENARIO = DATA_DIR / "scenarios" / "chewing-replay.toml"
#: The files at the top of DIR (checked against the folder before the work starts).
TOP_FILES = ("workspace.csv", "demo.rrd")


@dataclass(frozen=True, kw_only=True)
class DemoSession:
    """One sample subject: its session folder, its process outputs, what `jawlab process` reported."""

    name: str
    session: Path
    processed: Path
    report: tuple[str, ...]
    warnings: tuple[str, ...]


@dataclass(frozen=True, kw_only=True)
class DemoResult:
    """What `demo` did: the robot's report, each session, the pooled workspace (rows min, max;
    x_mm ... rz_deg) and its table as printed, which session the robot replayed over which span
    (s), the replay's metrics (metrics.json) and report, demo.rrd, each step's time (s) and every
    file of the set. Every path names DIR."""

    robot_report: str
    sessions: tuple[DemoSession, ...]
    pooled: pd.DataFrame
    pooled_text: str
    replayed: str
    replay_span_s: tuple[float, float]
    replay_metrics: dict
    replay_report: str
    recording: Path
    timings: tuple[tuple[str, float], ...]
    files: tuple[Path, ...]


class _Steps:
    """Each step's time and its log (DIR/logs/<name>.txt, under the set's staging root)."""

    def __init__(self, root: Path):
        self.root = root
        self.timings: list[tuple[str, float]] = []
        self._t0 = 0.0

    def start(self, name: str) -> None:
        stage(f"demo: {name}")
        self._t0 = time.perf_counter()

    def done(self, name: str, log: str) -> None:
        self.timings.append((name, time.perf_counter() - self._t0))
        write_text(self.root / "logs" / f"{name.replace(' ', '_').replace('/', '_')}.txt",
                   log if log.endswith("\n") or not log else log + "\n")


def sample_subjects() -> list[Path]:
    subjects = sorted(SAMPLE_DIR.glob("subject_*.toml"))
    if not subjects:
        raise InputError(f"{SAMPLE_DIR}: no subject_*.toml sample sessions")
    return subjects


def _check_seconds(seconds: float | None) -> None:
    if seconds is not None and not (seconds > 0):
        raise InputError(f"--seconds {seconds:g}: must be a positive number of seconds")


def shortened_subjects(subjects: list[Path], seconds: float, folder: Path) -> list[Path]:
    """Copies of the subject files in `folder`, each rendering `seconds` of footage (its
    [session] duration_s; everything else as it was): `jawlab demo --seconds`."""
    from jawcore.settings import dumps, read_toml

    _check_seconds(seconds)
    out = []
    for subject in subjects:
        doc = read_toml(subject, "subject file")
        doc.setdefault("session", {})["duration_s"] = float(seconds)
        path = folder / subject.name
        write_text(path, f"# {subject.name} of the demo, shortened to {seconds:g} s (jawlab demo --seconds)\n"
                   + dumps(doc))
        out.append(path)
    return out


def _subject_id(path: Path) -> str:
    """The subject's id (its `subject` key, e.g. "S1"), else the file's name."""
    import tomllib

    try:
        value = str(tomllib.loads(path.read_text()).get("subject", "")).strip()
    except (OSError, tomllib.TOMLDecodeError):
        value = ""
    return value if value and value.replace("_", "").replace("-", "").isalnum() else path.stem


def session_job(subject: Path, root: Path, steps: _Steps) -> DemoSession:
    """Render one sample subject into root/sessions/<name>, calibrate it and process it into
    root/processed/<name>. (One subject after the other: side by side in two worker processes it
    took twice as long on 2 cores, since rendering, encoding and reconstruction use both.)"""
    from .calibrate_session import calibrate, report_lines as calibration_lines
    from .process import process
    from .process_report import report_lines
    from .rerun_log.recording import open_hint
    from .session import load_session
    from .synth_session import summary, synthesize

    name = _subject_id(subject)
    session, processed = root / "sessions" / name, root / "processed" / name
    steps.start(f"synth {name}")
    truth = synthesize(subject, session)
    steps.done(f"synth {name}", summary(session, truth))
    steps.start(f"calibrate {name}")
    calibration = calibrate(load_session(session))
    steps.done(f"calibrate {name}", "\n".join(calibration_lines(calibration)))
    steps.start(f"process {name}")
    result = process(session, out=processed)
    report = tuple(final_text(line) for line in report_lines(result))
    written = ", ".join(final_text(str(p)) for p in result.files if p.name != ".jawlab-set.json")
    steps.done(f"process {name}", "\n".join([*report, f"written: {written}",
                                               final_text(open_hint(processed / "process.rrd"))]))
    final = Path(final_text(str(processed)))
    return DemoSession(name=name, session=Path(final_text(str(session))), processed=final, report=report,
                       warnings=tuple(final_text(w) for w in result.warnings))


def demo(out: str | Path = Path("out/demo"), *, seconds: float | None = None, overwrite: bool = False) -> DemoResult:
    """The whole chain on the sample (see the module docstring), written into `out` as one set;
    `seconds`: each subject shortened to that much footage (s). InputError on bad input, with
    nothing written."""
    from .replay_run import replay
    from .rerun_log.recording import open_hint
    from .robot_report import robot_report
    from .workspace_report import pooled_workspace
    from replay.robot import load_robot

    _check_seconds(seconds)
    subjects = sample_subjects()
    out = Path(out)
    t_start = time.perf_counter()
    with ResultSet(out, "demo", expected=TOP_FILES, overwrite=overwrite) as rs:
        root = rs.root
        steps = _Steps(root)
        if seconds is not None:
            subjects = shortened_subjects(subjects, seconds, root / "subjects")
        steps.start("robot")
        robot_text = robot_report(load_robot(DATA_DIR / "robot.toml"))
        steps.done("robot", robot_text)

        sessions = [session_job(s, root, steps) for s in subjects]

        steps.start("workspace")
        staged = [root / "processed" / s.name for s in sessions]
        pooled = pooled_workspace(staged, out=root / "workspace.csv", paper=True)
        # the table and its warnings, as `jawlab workspace` prints them (the summary and demo.rrd show both)
        pooled_text = final_text("\n".join([pooled.text, *(f"warning: {w}" for w in pooled.warnings)]))
        steps.done("workspace", "\n".join([pooled_text, "written: " + ", ".join(final_text(str(f)) for f in pooled.files)]))

        steps.start("replay")
        replayed, trajectory, span = replay_trajectory([(s.name, p) for s, p in zip(sessions, staged)],
                                                       root / "trajectory")
        replayed_run = replay(DEMO_SCENARIO, trajectory, root / "replay")
        parquet, metrics, rrd = (final_text(str(f)) for f in replayed_run.files)
        steps.done("replay", "\n".join([replayed_run.report, f"written: {parquet}, {metrics}, {rrd}",
                                        open_hint(Path(rrd))]))

        t0 = time.perf_counter()
        _write_demo_rrd(root / "demo.rrd", [(s.name, p) for s, p in zip(sessions, staged)], DEMO_SCENARIO,
                        root / "replay", trajectory.parent, pooled_text, replayed)
        steps.timings.append(("demo.rrd", time.perf_counter() - t0))
    files = [rs.dest / f for f in rs.files if not f.endswith("/")]
    steps.timings.append(("total", time.perf_counter() - t_start))
    return DemoResult(robot_report=robot_text, sessions=tuple(sessions), pooled=pooled.table, pooled_text=pooled_text,
                      replayed=replayed, replay_span_s=span, replay_metrics=replayed_run.metrics,
                      replay_report=replayed_run.report, recording=rs.dest / "demo.rrd",
                      timings=tuple(steps.timings), files=tuple(files))


def summary_text(result: DemoResult) -> str:
    """What `jawlab demo` prints: the robot, each session's headline, the pooled table beside the
    paper's, the replay, the steps' times."""
    from .rerun_log.recording import open_hint

    parts = [result.robot_report]
    for s in result.sessions:
        lines = [line for line in s.report if line.startswith((f"{s.session}:", "smoothing:", "warning:",
                                                              "largest length change", "chewing frequency"))]
        parts.append(f"[{s.name}] " + "\n  ".join(lines))
    parts.append(result.pooled_text)
    t0_s, t1_s = result.replay_span_s
    parts.append(f"[replay of {result.replayed}'s chewing from {t0_s:.2f} to {t1_s:.2f} s, {DEMO_SCENARIO.name}]\n"
                 + "\n".join("  " + line for line in result.replay_report.splitlines() if line.strip()))
    *steps, (_, total) = result.timings
    parts.append("  ".join(f"{n} {t:.1f} s" for n, t in steps) + f"  | total {total:.1f} s")
    size = result.recording.stat().st_size / 2**20
    return "\n\n".join(parts) + f"\n{open_hint(result.recording)}  [{size:.1f} MiB]"


def run(args) -> int:
    result = demo(args.out, seconds=getattr(args, "seconds", None), overwrite=bool(getattr(args, "overwrite", False)))
    print(summary_text(result))
    sys.stdout.flush()
    for line in warnings(result):  # where the user sees them, as each command says its own
        print(f"jawlab demo: warning: {line}", file=sys.stderr)
    return 0


def warnings(result: DemoResult) -> list[str]:
    """The warnings of the demo's steps: each session's (process) and the replay's (a stop, a
    force not reached)."""
    out = [f"{s.name}: {w}" for s in result.sessions for w in s.warnings]
    m = result.replay_metrics
    if m.get("stopped"):
        out.append(f"replay: the robot was stopped at {m['stopped_at_s']:.3f} s: {m['stop_reason']}")
    if m.get("reached") is False:
        out.append(f"replay: reached: false: {m['not_reached_reason']}")
    return out


def replay_trajectory(processed: list[tuple[str, Path]], folder: Path) -> tuple[str, Path, tuple[float, float]]:
    """What the robot replays: the longest stretch of a session's jaw pose (jaw_pose.parquet) with a
    pose in every sample, over all sessions. Where the pipeline found no pose it leaves a gap,
    and the robot needs a continuous motion. Written to `folder`/jaw_pose.parquet with that
    session's workspace.csv beside it (the replay takes its contact surface from there).
    Returns the session's name, the path and the stretch's first and last time (s)."""
    import shutil

    import numpy as np

    from .gaps import gap_runs
    from .tables import read_jaw_pose, write_jaw_pose

    best = None
    for name, d in processed:
        time_s, pose = read_jaw_pose(d / "jaw_pose.parquet")
        for a, b in gap_runs(np.isfinite(pose).all(axis=1)):
            if best is None or b - a > best[2] - best[1]:
                best = (name, a, b, d, time_s, pose)
    if best is None:
        raise InputError(f"{processed[0][1] / 'jaw_pose.parquet'}: no sample with a jaw pose to replay")
    name, a, b, d, time_s, pose = best
    write_jaw_pose(folder / "jaw_pose.parquet", time_s[a:b], pose[a:b],
                   {"source": str(d / "jaw_pose.parquet"), "span_s": f"{time_s[a]:.6g}-{time_s[b - 1]:.6g}",
                    "why": "the longest stretch of the sessions' jaw poses without gaps"})
    shutil.copyfile(d / "workspace.csv", folder / "workspace.csv")
    return name, folder / "jaw_pose.parquet", (float(time_s[a]), float(time_s[b - 1]))


def _write_demo_rrd(path: Path, processed: list[tuple[str, Path]], scenario_file: Path, replay_dir: Path,
                    trajectory_dir: Path, workspace_table: str, replayed: str | None = None) -> Path:
    """demo.rrd from what the steps wrote: each process.rrd, replay.parquet (replayed with the
    scenario in `scenario_file`: its robot and contact point), the pooled table (text)."""
    import json

    import pandas as pd

    from replay.robot import load_robot
    from replay.scenario import load_scenario

    from .replay_run import metrics_markdown
    from .rerun_log.compose import robot_run_from_table, write_demo_recording
    from .tables import read_jaw_pose

    scenario = load_scenario(scenario_file)
    robot = load_robot(scenario.robot_file)
    metrics = json.loads((replay_dir / "metrics.json").read_text())
    table = pd.read_parquet(replay_dir / "replay.parquet")
    run = robot_run_from_table(table, metrics.get("surface_z_m"), scenario.contact_point,
                               source=str(replay_dir / "replay.parquet"))
    # The replay starts at the trajectory's first sample: robot time t is capture time t0 + t - t_sim0.
    traj_time, _ = read_jaw_pose(trajectory_dir / "jaw_pose.parquet")
    offset = float(traj_time[0] - run.time_s[0])
    text = "```\n" + workspace_table + "\n```\n"
    sessions = [(name, d / "process.rrd") for name, d in processed]
    return write_demo_recording(path, sessions, run, robot.base_points, robot.platform_points, text,
                                capture_time_offset=offset, overview=replayed, robot_notes=metrics_markdown(metrics))
