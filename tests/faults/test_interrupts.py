"""Interrupts at seeded random moments of `process`, `replay`, `calibrate`, `synth` and
`demo`: each run is stopped (SIGKILL mostly, SIGINT and SIGTERM too) and must leave the
previous run's set or a new one, whole: every file the manifest lists present and
readable, the Rerun recordings verified by `rerun rrd verify` ("1 file verified"), and
nothing of the two runs mixed; the user's own file in the folder untouched.

Kill moments: half uniform over a full run's length (measured first, in this test), half
in its last 30 %, where the outputs are written. JAWLAB_INTERRUPTS sets how many per
command (default 30).
"""

from __future__ import annotations

import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from jawcore.atomic import read_manifest, recover
from tests.faults.conftest import snapshot

ROOT = Path(__file__).resolve().parents[2]
RERUN = Path(sys.executable).with_name("rerun")
N = int(os.environ.get("JAWLAB_INTERRUPTS", "30"))

pytestmark = pytest.mark.slow


def jawlab(args: list[str]) -> list[str]:
    return [sys.executable, "-c", "import sys; from pipeline.cli import main; sys.exit(main(sys.argv[1:]))", *args]


def run_to_end(args: list[str]) -> float:
    t0 = time.perf_counter()
    proc = subprocess.run(jawlab(args), cwd=ROOT, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    return time.perf_counter() - t0


def run_and_stop(args: list[str], after_s: float, sig: int) -> int:
    proc = subprocess.Popen(jawlab(args), cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        proc.wait(timeout=after_s)
    except subprocess.TimeoutExpired:
        proc.send_signal(sig)
        proc.wait(timeout=120)
    return proc.returncode


def verify_rrd(path: Path) -> None:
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


def interrupt_many(dest: Path, args: list[str], seed: int, full_s: float, user_file: str = "notes.txt",
                   stops: int = N):
    (dest / user_file).write_text("the user's own notes\n")
    rng = random.Random(seed)
    outcomes = {"old": 0, "new": 0}
    for i in range(stops):
        old = snapshot(dest)
        old_written = (read_manifest(dest) or {}).get("written_at", "")
        after = rng.uniform(0.2, full_s * 1.05) if i % 2 == 0 else rng.uniform(0.7 * full_s, full_s * 1.05)
        sig = signal.SIGKILL if i % 4 else (signal.SIGINT if i % 8 == 0 else signal.SIGTERM)
        run_and_stop(args, after, sig)
        state = state_of(dest, old, old_written)
        assert state in ("old", "new"), f"stop {i} at {after:.2f} s with {sig!r}: {state}"
        outcomes[state] += 1
        assert (dest / user_file).read_text() == "the user's own notes\n"
        time.sleep(0.01)  # distinct manifest times
    if not outcomes["new"]:
        # The stops fall past the end only as often as a run is not slower than the one measured,
        # which a loaded machine does not promise: a run to the end must then replace the set, whole.
        old, old_written = snapshot(dest), (read_manifest(dest) or {}).get("written_at", "")
        run_to_end(args)
        assert state_of(dest, old, old_written) == "new"
        assert (dest / user_file).read_text() == "the user's own notes\n"
        outcomes["new"] += 1
    leftovers = [p.name for p in dest.parent.iterdir() if p.name.startswith(f".{dest.name}.")]
    recover(dest)
    assert not [p.name for p in dest.parent.iterdir() if p.name.startswith(f".{dest.name}.")
                and ".jawlab-" in p.name], leftovers
    return outcomes


def test_process_interrupted(tmp_path):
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
    full = run_to_end(args)
    outcomes = interrupt_many(dest, args, 1, full)
    assert outcomes["old"] and outcomes["new"], outcomes


def test_replay_interrupted(tmp_path):
    from jawcore.paths import data_file

    scenario = tmp_path / "s.toml"
    scenario.write_text(data_file("scenarios", "fuzzy-10N.toml").read_text().replace("duration_s = 4.0",
                                                                                   "duration_s = 1.5"))
    dest = tmp_path / "out"
    args = ["replay", str(scenario), "--out", str(dest)]
    full = run_to_end(args)
    outcomes = interrupt_many(dest, args, 2, full)
    assert outcomes["old"] and outcomes["new"], outcomes


def test_calibrate_interrupted(tmp_path, rendered_session):
    session = tmp_path / "S"
    shutil.copytree(rendered_session.folder, session)
    (session / "calibration" / "cameras.toml").unlink(missing_ok=True)
    args = ["calibrate", str(session)]
    full = run_to_end(args)
    outcomes = interrupt_many(session / "calibration", args, 3, full)
    assert outcomes["old"] and outcomes["new"], outcomes


SUBJECT = """
subject = "I1"
seed = 3
[session]
duration_s = 1.0
[motion]
rest_s = 0.5
strokes = ["clench"]
period_s = 0.5
[calibration]
frames = 12
"""


def test_synth_interrupted(tmp_path):
    subject = tmp_path / "subject.toml"
    subject.write_text(SUBJECT)
    dest = tmp_path / "S"
    args = ["synth", str(subject), "--out", str(dest), "--overwrite"]
    full = run_to_end(args)
    outcomes = interrupt_many(dest, args, 4, full)
    assert outcomes["old"] and outcomes["new"], outcomes


#: A demo run costs a minute or more (three subjects rendered, calibrated, processed), so the
#: suite stops it fewer times than the others; JAWLAB_DEMO_INTERRUPTS=30 runs the issue's 30
#: (about half an hour). Its sets are the same jawcore.atomic.ResultSet, nested (each process
#: and the replay commit inside the demo's staging folder).
DEMO_STOPS = int(os.environ.get("JAWLAB_DEMO_INTERRUPTS", min(N, 4)))


def test_demo_interrupted(tmp_path):
    dest = tmp_path / "demo"
    args = ["demo", "--out", str(dest), "--seconds", "2"]  # the same chain on shortened subjects
    full = run_to_end(args)
    outcomes = interrupt_many(dest, args, 5, full, stops=DEMO_STOPS)
    print(f"demo: {DEMO_STOPS} stops: {outcomes}")
    assert outcomes["old"] and outcomes["new"], outcomes
