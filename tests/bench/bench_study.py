"""`jawlab study`: sessions per minute on this machine with --jobs 1, --jobs 2 and a 2-worker
dask LocalCluster, and a resumed run against the first.

The study: the three sample subjects (data/sample/, full length), two sessions each (six
inputs: each subject's session rendered once and copied), calibrated before the timed
runs so that every run does the same work. Each run processes all six into a fresh
folder and writes the study's tables and report, as a user's `jawlab study` does. The
runs alternate (1 job, 2 jobs, the cluster) so the machine's other load falls on all
alike. The cluster is started once, as a lab's is: its workers stay up between runs,
while --jobs starts its worker processes anew each time.

Targets (issue 14): --jobs 2 at least 1.7 times --jobs 1; the cluster within 15 % of
--jobs 2; a resumed run with nothing changed under 10 % of the first run's time.
"""

from __future__ import annotations

import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from tests.bench.common import Row

COPIES = 2


def _sessions(root: Path) -> Path:
    """The study folder: each sample subject rendered and calibrated, and copied."""
    from pipeline.calibrate_session import calibrate
    from pipeline.demo import sample_subjects
    from pipeline.session import load_session
    from pipeline.synth_session import synthesize

    study = root / "study"
    for subject in sample_subjects():
        first = study / f"{subject.stem}-1"
        synthesize(subject, first)
        calibrate(load_session(first))
        for k in range(2, COPIES + 1):
            shutil.copytree(first, study / f"{subject.stem}-{k}")
    return study


def _jawlab(*args) -> tuple[float, float, int]:
    """`jawlab ARGS` as a user runs it: (wall s, CPU s of it and its workers, exit code)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, "-c", "import sys; from pipeline.cli import main; sys.exit(main())",
                           *map(str, args)], capture_output=True, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode != 0:
        raise RuntimeError(f"jawlab {' '.join(map(str, args))}: exit {done.returncode}: {done.stderr[-2000:]}")
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime), done.returncode


def bench(repeats: int) -> list[Row]:
    from distributed import LocalCluster

    repeats = max(1, min(repeats, 3))
    with tempfile.TemporaryDirectory(prefix="bench_study_") as tmp:
        root = Path(tmp)
        folder = _sessions(root)
        n = len(list(folder.iterdir()))
        times: dict[str, list[float]] = {"jobs1": [], "jobs2": [], "dask": []}
        cpu: dict[str, list[float]] = {"jobs1": [], "jobs2": [], "dask": []}
        with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                          silence_logs=40) as cluster:
            runs = {"jobs1": ["--jobs", 1], "jobs2": ["--jobs", 2], "dask": ["--scheduler", cluster.scheduler_address]}
            for r in range(repeats):
                for name, options in runs.items():
                    wall, seconds, _ = _jawlab("study", folder, "--out", root / f"out-{name}-{r}", *options)
                    times[name].append(wall)
                    cpu[name].append(seconds)
            resumed = []
            for _ in range(repeats):
                wall, _, _ = _jawlab("study", folder, "--out", root / "out-jobs1-0", "--jobs", 1)
                resumed.append(wall)
    rate = {k: [60 * n / t for t in v] for k, v in times.items()}
    med = {k: statistics.median(v) for k, v in rate.items()}
    spread = {k: (min(v), max(v)) for k, v in rate.items()}
    used = {k: f"{statistics.median(v):.0f} CPU s a run (median wall {statistics.median(times[k]):.1f} s)"
            for k, v in cpu.items()}
    first = statistics.median(times["jobs1"])
    return [
        Row(f"study of {n} sessions, --jobs 1", med["jobs1"], "sessions/min", spread=spread["jobs1"],
            note=used["jobs1"]),
        Row(f"study of {n} sessions, --jobs 2 (target >= 1.7x --jobs 1)", med["jobs2"], "sessions/min",
            med["jobs1"], "--jobs 1", spread=spread["jobs2"], note=used["jobs2"]),
        Row(f"study of {n} sessions, 2-worker LocalCluster (target >= 0.85x --jobs 2)", med["dask"], "sessions/min",
            med["jobs2"], "--jobs 2", spread=spread["dask"], note=used["dask"] + "; the cluster's workers not counted"),
        Row("study resumed, nothing changed (target < 10 % of the first run)", statistics.median(resumed), "s",
            first, "first run, --jobs 1", higher_is_better=False, spread=(min(resumed), max(resumed)),
            note=f"{100 * statistics.median(resumed) / first:.1f} % of the first run's time"),
    ]
