"""Interrupts at seeded random moments of `process`, `replay`, `calibrate`, `synth` and
`demo`: each run is stopped (SIGKILL mostly, SIGINT and SIGTERM too) and must leave the
previous run's set or a new one, whole: every file the manifest lists present and
readable, the Rerun recordings verified by `rerun rrd verify` ("1 file verified"), and
nothing of the two runs mixed; the user's own file in the folder untouched.

Kill moments: half uniform over a full run's length (measured first, in this test), half
in its last 30 %, where the outputs are written. JAWLAB_INTERRUPTS sets how many per
command (default 30).

What makes a stop cheap (the suite's CPU): every run is forked from one warm process that has
imported the commands' modules (tests/faults/zygote.py), so a run is its own work and every
moment falls in it, none in the seconds of imports; and the stops are shared among fewer
runs (RUNS_PER_STOP): each run is stopped for good at its last moment, with its signal
(SIGKILL, SIGINT, SIGKILL, SIGTERM in turn), and at each earlier moment it is frozen
(SIGSTOP), its folder copied and checked as a SIGKILL there leaves it (a killed process
writes nothing more: the files are what a kill leaves), then continued (SIGCONT). The real
stops chain (each run starts from what the previous stop left, leftovers of a killed one
included); the frozen ones are checked against the same previous set.
"""

from __future__ import annotations

import contextlib
import math
import os
import random
import shutil
import signal
import sys
import time
from pathlib import Path

import pytest

from jawcore.atomic import OLD, read_manifest, recover
from tests.faults.conftest import snapshot
from tests.faults.zygote import Zygote

ROOT = Path(__file__).resolve().parents[2]
RERUN = Path(sys.executable).with_name("rerun")
N = int(os.environ.get("JAWLAB_INTERRUPTS", "30"))
#: Real (chained) runs per stop; the other stops are frozen copies within those runs.
RUNS_PER_STOP = 0.4
#: Each real run's last stop, in turn.
SIGNALS = (signal.SIGKILL, signal.SIGINT, signal.SIGKILL, signal.SIGTERM)

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def zygote():
    z = Zygote()
    yield z
    z.close()


def run_to_end(z: Zygote, args: list[str], log: Path) -> float:
    t0 = time.perf_counter()
    z.start(args, log)
    z.wait(900)
    code = z.exit_code()
    assert code == 0, log.read_text()
    return time.perf_counter() - t0


def run_length(z: Zygote, args: list[str], log: Path) -> float:
    """A run's length to spread the moments over: the second of two runs to the end (the first
    also writes the numba cache and warms the disk: 2-3x longer, and most moments would fall
    past the end of the runs that follow)."""
    run_to_end(z, args, log)
    return run_to_end(z, args, log)


def verify_rrd(path: Path) -> None:
    import subprocess

    proc = subprocess.run([str(RERUN), "rrd", "verify", str(path)], capture_output=True, text=True)
    said = proc.stdout + proc.stderr
    assert proc.returncode == 0 and "1 file verified" in said, f"{path}: {said}"


def check_readable(path: Path) -> None:
    if path.suffix == ".parquet":
        import pyarrow.parquet as pq

        pq.read_table(path)
    elif path.suffix == ".rrd":
        verify_rrd(path)
    elif path.suffix == ".json":
        import json

        json.loads(path.read_text())
    elif path.stat().st_size == 0 and path.suffix not in (".txt",):
        raise AssertionError(f"{path}: empty")


def state_of(dest: Path, old: dict[str, str], old_written: str) -> str:
    """'old' (byte for byte the previous set), 'new' (another whole set) or what is wrong."""
    recover(dest)  # what any next jawlab run does first
    if snapshot(dest) == old:
        return "old"
    manifest = read_manifest(dest)
    if manifest is None:
        return "no manifest: files changed outside a set"
    if manifest["written_at"] == old_written:
        return "files changed under the previous set's manifest (mixed)"
    missing = [f for f in manifest["files"] if not f.endswith("/") and not (dest / f).is_file()]
    if missing:
        return f"new set lacks {missing}"
    for f in manifest["files"]:
        if not f.endswith("/"):
            check_readable(dest / f)
    return "new"


def frozen_copy(pid: int, dest: Path, into: Path) -> Path:
    """`dest` as a SIGKILL at this moment would leave it: the process frozen (SIGSTOP), the
    folder and a previous set moved aside beside it (what `recover` puts back) copied into
    `into`, the process continued. Returns the copy of `dest`."""
    with contextlib.suppress(ProcessLookupError):  # (ended meanwhile: the copy is then its end)
        os.killpg(pid, signal.SIGSTOP)  # the run and any helper it forked (the zygote gives it its own group)
    tasks = Path(f"/proc/{pid}/task")
    for _ in range(2000):  # until every thread has stopped (or the process has ended)
        try:
            if all((t / "stat").read_text().rsplit(")", 1)[1].split()[0] in "TtZX" for t in tasks.iterdir()):
                break
        except (FileNotFoundError, ProcessLookupError):
            break
        time.sleep(0.001)
    into.mkdir(parents=True)
    try:
        if dest.exists():
            shutil.copytree(dest, into / dest.name, symlinks=True)
        for entry in dest.parent.iterdir():
            if entry.name.startswith(f".{dest.name}.") and entry.name.endswith(OLD):
                shutil.copytree(entry, into / entry.name, symlinks=True)
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(pid, signal.SIGCONT)
    return into / dest.name


def stop_plan(seed: int, full_s: float, stops: int, runs: int,
              signals: tuple = SIGNALS) -> list[tuple[list[float], int | None]]:
    """The seeded moments (s into a run), shared among `runs` runs: each run's moments in order
    (its last one the real stop) and its signal (None: every moment frozen, the run let end)."""
    rng = random.Random(seed)
    moments = [rng.uniform(0.2, full_s * 1.05) if i % 2 == 0 else rng.uniform(0.7 * full_s, full_s * 1.05)
               for i in range(stops)]
    return [(sorted(moments[r::runs]), signals[r % len(signals)]) for r in range(runs) if moments[r::runs]]


def run_and_stop(z: Zygote, args: list[str], dest: Path, moments: list[float], sig: int | None, scratch: Path,
                 log: Path) -> list[tuple[float, str, Path | None]]:
    """One run, frozen and copied at each moment but the last, stopped with `sig` at the last
    (`sig` None: frozen at the last too, and left to end).
    Returns (moment, 'frozen' / 'stopped' / 'past the end', the copy) per moment. The run must
    end by the signal or by itself with success (never an error of its own)."""
    pid = z.start(args, log)
    start, paused, ended, seen = time.perf_counter(), 0.0, False, []
    try:
        for k, t in enumerate(moments):
            if not ended:
                ended = z.wait(start + paused + t - time.perf_counter())
            if ended:
                seen.append((t, "past the end", None))
            elif k < len(moments) - 1 or sig is None:
                t0 = time.perf_counter()
                seen.append((t, "frozen", frozen_copy(pid, dest, scratch / str(k))))
                paused += time.perf_counter() - t0
            else:
                os.kill(pid, sig)
                seen.append((t, "stopped", None))
        if not z.wait(120 if sig is not None else 1800):
            os.kill(pid, signal.SIGKILL)
            z.wait(60)
    finally:
        if not z.wait(0):
            os.kill(pid, signal.SIGKILL)
        code = z.exit_code()
    # 0: done before the stop; 130/143: SIGINT/SIGTERM caught; negative: ended by that signal
    ends = (0,) if sig is None else (0, 130, 143, -signal.SIGKILL, -signal.SIGINT, -signal.SIGTERM)
    assert code in ends, f"exit {code}: {log.read_text()}"
    return seen


def interrupt_many(z: Zygote, dest: Path, args: list[str], seed: int, full_s: float, scratch: Path,
                   user_file: str = "notes.txt", stops: int = N, runs: int | None = None, signals: tuple = SIGNALS):
    runs = runs or max(1, math.ceil(RUNS_PER_STOP * stops))
    (dest / user_file).write_text("the user's own notes\n")
    scratch.mkdir()
    outcomes = {"old": 0, "new": 0}
    for r, (moments, sig) in enumerate(stop_plan(seed, full_s, stops, runs, signals)):
        old = snapshot(dest)
        old_written = (read_manifest(dest) or {}).get("written_at", "")
        seen = run_and_stop(z, args, dest, moments, sig, scratch / f"run{r}", scratch / "log.txt")
        final = state_of(dest, old, old_written)  # the real stop (or the run's end)
        assert sig is not None or final == "new", f"run {r}, left to end: {final}"
        for t, how, copy in seen:
            signame = signal.Signals(sig).name if how == "stopped" else "SIGKILL"  # frozen: as a SIGKILL leaves it
            state = state_of(copy, old, old_written) if copy is not None else final
            assert state in ("old", "new"), f"run {r}, stop at {t:.2f} s ({how}, {signame}): {state}"
            outcomes[state] += 1
        if sig is None:  # a run to the end replaced the set, whole (as the fallback below checks)
            outcomes["new"] += 1
        shutil.rmtree(scratch / f"run{r}", ignore_errors=True)
        assert (dest / user_file).read_text() == "the user's own notes\n"
        time.sleep(0.01)  # distinct manifest times
    if not outcomes["new"]:
        # The stops fall past the end only as often as a run is not slower than the one measured,
        # which a loaded machine does not promise: a run to the end must then replace the set, whole.
        old, old_written = snapshot(dest), (read_manifest(dest) or {}).get("written_at", "")
        run_to_end(z, args, scratch / "log.txt")
        assert state_of(dest, old, old_written) == "new"
        assert (dest / user_file).read_text() == "the user's own notes\n"
        outcomes["new"] += 1
    leftovers = [p.name for p in dest.parent.iterdir() if p.name.startswith(f".{dest.name}.")]
    recover(dest)
    assert not [p.name for p in dest.parent.iterdir() if p.name.startswith(f".{dest.name}.")
                and ".jawlab-" in p.name], leftovers
    return outcomes


def test_process_interrupted(tmp_path, zygote):
    from capture.markerset import load_marker_set
    from capture.trajectories import MarkerTrajectories
    from jawcore.paths import data_file
    from pipeline import tables
    from tests.pipeline import synthetic

    ms = load_marker_set(data_file("markers.toml"))
    s = synthetic.make(ms, rate_hz=100.0, seconds=4.0, seed=5)
    markers = tmp_path / "m.parquet"
    tables.write_markers(markers, MarkerTrajectories(ms.names, s.time_s, s.positions, rate_hz=100.0))
    dest = tmp_path / "out"
    args = ["process", str(markers), "--out", str(dest)]
    full = run_length(zygote, args, tmp_path / "log.txt")
    outcomes = interrupt_many(zygote, dest, args, 1, full, tmp_path / "scratch")
    print(f"process: run {full:.2f} s, {N} stops: {outcomes}")
    assert outcomes["old"] and outcomes["new"], outcomes


def test_replay_interrupted(tmp_path, zygote):
    from jawcore.paths import data_file

    scenario = tmp_path / "s.toml"
    scenario.write_text(data_file("scenarios", "fuzzy-10N.toml").read_text().replace("duration_s = 4.0",
                                                                                   "duration_s = 1.5"))
    dest = tmp_path / "out"
    args = ["replay", str(scenario), "--out", str(dest)]
    full = run_length(zygote, args, tmp_path / "log.txt")
    outcomes = interrupt_many(zygote, dest, args, 2, full, tmp_path / "scratch")
    print(f"replay: run {full:.2f} s, {N} stops: {outcomes}")
    assert outcomes["old"] and outcomes["new"], outcomes


def test_calibrate_interrupted(tmp_path, rendered_session, zygote):
    session = tmp_path / "S"
    shutil.copytree(rendered_session.folder, session)
    (session / "calibration" / "cameras.toml").unlink(missing_ok=True)
    args = ["calibrate", str(session)]
    full = run_length(zygote, args, tmp_path / "log.txt")
    outcomes = interrupt_many(zygote, session / "calibration", args, 3, full, tmp_path / "scratch")
    print(f"calibrate: run {full:.2f} s, {N} stops: {outcomes}")
    assert outcomes["old"] and outcomes["new"], outcomes


SUBJECT = """
subject = "I1"
seed = 3
[session]
duration_s = 0.5
[motion]
rest_s = 0.3
strokes = ["clench"]
period_s = 0.5
[calibration]
frames = 4
"""  # the smallest session of the same files (videos, board footage, truth): a run costs ~2.5 s of CPU


def test_synth_interrupted(tmp_path, zygote):
    subject = tmp_path / "subject.toml"
    subject.write_text(SUBJECT)
    dest = tmp_path / "S"
    args = ["synth", str(subject), "--out", str(dest), "--overwrite"]
    full = run_length(zygote, args, tmp_path / "log.txt")
    outcomes = interrupt_many(zygote, dest, args, 4, full, tmp_path / "scratch")
    print(f"synth: run {full:.2f} s, {N} stops: {outcomes}")
    assert outcomes["old"] and outcomes["new"], outcomes


#: A demo run costs a minute or more (three subjects rendered, calibrated, processed): the
#: previous set is the demo the suite runs once (tests/pipeline/test_demo.py's, from the wheel,
#: copied), the moments spread over that run's length, and the 30 stops shared among 3 runs: one
#: stopped by SIGKILL, one by SIGINT at its last moment, one left to end (its new set checked
#: whole), all frozen and copied at their other moments. Its sets are the same
#: jawcore.atomic.ResultSet, nested (each process and the replay commit inside the demo's
#: staging folder).
DEMO_STOPS = int(os.environ.get("JAWLAB_DEMO_INTERRUPTS", N))
DEMO_SIGNALS = (signal.SIGKILL, signal.SIGINT, None)


def test_demo_interrupted(tmp_path_factory, tmp_path, zygote):
    from tests.pipeline.test_demo import DEMO_SECONDS, demo_output, demo_seconds

    dest = tmp_path / "demo"
    shutil.copytree(demo_output(tmp_path_factory)[0], dest, symlinks=True)
    args = ["demo", "--out", str(dest), "--seconds", str(DEMO_SECONDS)]  # the same chain on shortened subjects
    full = demo_seconds(tmp_path_factory)
    outcomes = interrupt_many(zygote, dest, args, 5, full, tmp_path / "scratch", stops=DEMO_STOPS,
                              runs=len(DEMO_SIGNALS), signals=DEMO_SIGNALS)
    print(f"demo: run {full:.1f} s, {DEMO_STOPS} stops in {len(DEMO_SIGNALS)} runs: {outcomes}")
    assert outcomes["old"] and outcomes["new"], outcomes
