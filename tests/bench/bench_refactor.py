"""Issue 15's hot paths beside the implementations from before its refactor, in the same run.

BEFORE is the last commit before issue 15's work (the next, d03fc56, began jawcore); its tree
is taken from git history (`git archive`) into a temporary folder. Each figure runs in a fresh
Python whose PYTHONPATH is one tree or the other (tests/bench/refactor_worker.py), the current
tree and the old one in turn, on the same data written once here:
- batched Kabsch, 3 markers, 100k frames: jawcore.rigid.kabsch beside the old pipeline.rigid.kabsch;
- the closed loop, fuzzy 10 N step, 4 s: replay.simulate.simulate with each tree's shipped robot,
  control and scenario (the same step count);
- window measurement and tracking: capture.reconstruct.track_videos on one rendered session
  (3 cameras, 1280x720, 100 Hz) with its frames decoded beforehand, the seconds inside
  window_blobs / window_detections and inside MarkerTracker.update / update_windows /
  search_plan.
A ratio above 1 means the current code is faster. Not only the refactor lies between the two
trees: issue 16's detection by local contrast and shape (window measurement), the robust
multi-view weighting and whatever capture-speed's kernels are now (tracking), replay's
damping per surface (the loop) are in the current side; the rows measure the code as it is.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from tests.bench.common import Row

ROOT = Path(__file__).resolve().parents[2]
BEFORE = "49d8794"
WORKER = Path(__file__).with_name("refactor_worker.py")

SUBJECT = """
subject = "R1"
seed = 5
[session]
duration_s = 1.2
[motion]
rest_s = 0.5
strokes = ["clench", "grind"]
[calibration]
frames = 4
"""


def _before_tree(folder: Path) -> Path:
    tree = folder / f"before-{BEFORE}"
    tree.mkdir()
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", BEFORE], check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(tree)], input=archive, check=True)
    return tree


def _data(folder: Path) -> Path:
    """The inputs both trees read: Kabsch's template and frames, a rendered session."""
    from capture.markerset import load_marker_set
    from jawcore.paths import DATA_DIR
    from pipeline.synth_session import synthesize
    from tests.pipeline import synthetic

    marker_set = load_marker_set(DATA_DIR / "markers.toml")
    s = synthetic.make(marker_set, rate_hz=1000.0, seconds=100.0, noise_sd=1e-5)
    skull = marker_set.index("skull")
    np.savez(folder / "kabsch.npz", template=marker_set.positions[skull], measured=s.positions[:, skull])
    (folder / "subject.toml").write_text(SUBJECT)
    truth = synthesize(folder / "subject.toml", folder / "session")
    (folder / "cameras.toml").write_text(truth.rig.to_toml())
    return folder


def _run(tree: Path, kind: str, data: Path, repeats: int) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree))
    done = subprocess.run([sys.executable, str(WORKER), kind, str(data), str(repeats)], cwd=tree, env=env,
                          capture_output=True, text=True, timeout=1800)
    if done.returncode:
        raise RuntimeError(f"{kind} in {tree}: {done.stderr[-2000:]}")
    result = json.loads(done.stdout.strip().splitlines()[-1])
    if Path(result["tree"]) != tree.resolve():
        raise RuntimeError(f"{kind}: ran in {result['tree']}, not {tree}")
    return result


def _rows(kind: str, figures: list[tuple[str, str, float | str, str]], trees: tuple[Path, Path], data: Path,
          runs: int) -> list[Row]:
    """`runs` worker runs per tree, in turn (current, before, current, ...), one timed call
    each after a warm-up; a row per figure (task, key of its seconds, items per call or the key
    of the worker's count, unit): items per second, medians."""
    times: dict[str, dict[str, list[float]]] = {"now": {}, "before": {}}
    counts: dict[str, dict[str, float]] = {"now": {}, "before": {}}
    notes: dict[str, str] = {}
    for _ in range(runs):
        for side, tree in zip(("now", "before"), trees):
            result = _run(tree, kind, data, 1)
            if "mixed_frames" in result:
                notes[side] = (f"{side}: {result['mixed_frames'][0]:.0f} of {result['windowed_frames'][0]:.0f} windowed "
                               f"frames MIXED, {100 * result['labelled'][0]:.1f} % labelled")
            for _, key, count, _ in figures:
                times[side].setdefault(key, []).extend(result[key])
                counts[side][key] = result[count][0] if isinstance(count, str) else count
    rows = []
    for task, key, _, unit in figures:
        rates = {side: [counts[side][key] / t for t in times[side][key]] for side in times}
        rows.append(Row(task, statistics.median(rates["now"]), unit, statistics.median(rates["before"]),
                        f"before issue 15 ({BEFORE})", True, (min(rates["now"]), max(rates["now"])),
                        "; ".join([f"{runs} runs each, in turn", *notes.values()])))
    return rows


def bench(repeats: int) -> list[Row]:
    with tempfile.TemporaryDirectory(prefix="bench_refactor.") as tmp:
        folder = Path(tmp)
        trees = (ROOT, _before_tree(folder))
        data = _data(_mkdir(folder / "data"))
        rows = _rows("kabsch", [("batched Kabsch, 3 markers, 100k frames", "kabsch", 100_000, "frames/s")],
                     trees, data, repeats)
        rows += _rows("loop", [("closed loop, fuzzy 10 N step, 4 s", "loop", "steps", "steps/s")], trees, data, repeats)
        rows += _rows("capture", [("window measurement (track_videos' windows), 1.2 s, 3 cameras", "windows",
                                   "frames", "frames/s"),
                                  ("tracking (MarkerTracker in track_videos), 1.2 s, 3 cameras", "tracking",
                                   "frames", "frames/s")], trees, data, repeats)
    return rows


def _mkdir(path: Path) -> Path:
    path.mkdir()
    return path
