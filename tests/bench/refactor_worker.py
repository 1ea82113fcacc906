"""One timed run of a hot path, in whichever jawlab tree is first on PYTHONPATH (the current
checkout, or the tree from before issue 15's refactor): tests/bench/bench_refactor.py runs it
in turn in both, on the same data. Only names both trees have are used.

    python tests/bench/refactor_worker.py KIND DATA_DIR REPEATS

KIND: kabsch | loop | capture. Prints one JSON line: the tree it ran in and the seconds of
each timed run per figure.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path


def kabsch(data: Path, repeats: int) -> dict[str, list[float]]:
    import numpy as np

    try:  # (pipeline.rigid first: the editable install would find the current jawcore from the old tree)
        from pipeline.rigid import kabsch as fit  # before: pipeline's (capture.bodies had a second)
    except ImportError:
        from jawcore.rigid import kabsch as fit  # the one home since issue 15
    arrays = np.load(data / "kabsch.npz")
    template, measured = arrays["template"], arrays["measured"]
    fit(template, measured)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fit(template, measured)
        times.append(time.perf_counter() - t0)
    return {"kabsch": times}


def loop(data: Path, repeats: int) -> dict[str, list[float]]:
    """The closed loop of the fuzzy 10 N step (4 s), each tree's shipped robot, control and scenario."""
    from replay.control import load_control
    from replay.robot import load_robot
    from replay.scenario import load_scenario
    from replay.simulate import simulate

    root = Path(sys.modules["replay"].__file__).resolve().parents[1]
    robot, settings = load_robot(), load_control()
    scenario = load_scenario(root / "data" / "scenarios" / "fuzzy-10N.toml")
    simulate(robot, settings, scenario)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        (run,) = simulate(robot, settings, scenario)
        times.append(time.perf_counter() - t0)
    return {"loop": times, "steps": [float(len(run.time))]}


class _Timer:
    """Wraps functions and methods so that the seconds spent in them add up, per figure (a
    wrapped call inside another of the same figure counted once: update_windows calls update)."""

    def __init__(self):
        self.seconds: dict[str, float] = {}
        self.calls: dict[str, int] = {}
        self._depth: dict[str, int] = {}

    def wrap(self, figure: str, fn):
        self.seconds.setdefault(figure, 0.0)
        self.calls.setdefault(figure, 0)
        self._depth.setdefault(figure, 0)

        def timed(*args, **kwargs):
            if self._depth[figure]:
                return fn(*args, **kwargs)
            self._depth[figure] += 1
            self.calls[figure] += 1
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                self.seconds[figure] += time.perf_counter() - t0
                self._depth[figure] -= 1
        return timed


def capture(data: Path, repeats: int) -> dict[str, list[float]]:
    """`track_videos` of the rendered session with its frames decoded beforehand (each tree's
    own decoder, outside the timing): the seconds in the window measurement (window_blobs,
    window_detections) and in the tracker (MarkerTracker.update, update_windows, search_plan)."""
    from capture import reconstruct as rec
    from capture.camera import Rig
    from capture.markerset import load_marker_set
    from capture.track import MarkerTracker

    rig = Rig.from_toml(data / "cameras.toml")
    marker_set = load_marker_set(data / "session" / "markers.toml")
    paths = [data / "session" / "videos" / f"{name}.mp4" for name in rig.names]
    frames = {str(p): list(rec.read_frames(p, "gray", threads=1)) for p in paths}
    rec.read_frames = lambda path, *args, **kwargs: iter(frames[str(path)])
    config = rec.load_reconstruct_config()
    timer = _Timer()
    rec.window_blobs = timer.wrap("windows", rec.window_blobs)
    rec.window_detections = timer.wrap("mixed", rec.window_detections)  # a frame with a MIXED window
    for method in ("update", "update_windows", "search_plan"):
        setattr(MarkerTracker, method, timer.wrap("tracking", getattr(MarkerTracker, method)))
    out: dict[str, list[float]] = {"windows": [], "tracking": [], "frames": [float(len(frames[str(paths[0])]))]}
    for run in range(repeats + 1):  # the first compiles the kernels (or loads them) and warms up
        for figure in timer.seconds:
            timer.seconds[figure], timer.calls[figure] = 0.0, 0
        tracked = rec.track_videos(paths, rig, marker_set, config)
        if run:
            out["windows"].append(timer.seconds["windows"] + timer.seconds["mixed"])
            out["tracking"].append(timer.seconds["tracking"])
    import numpy as np

    pixels = tracked[0] if isinstance(tracked, tuple) else tracked.pixels  # (F, C, M, 2); a tuple before
    out["labelled"] = [float(np.isfinite(pixels).all(-1).mean())]  # share of (frame, camera, marker) labelled
    out["windowed_frames"] = [float(timer.calls["windows"])]
    out["mixed_frames"] = [float(timer.calls["mixed"])]  # of those, with a window the per-window method searched
    return out


def main(argv: list[str]) -> int:
    kind, data, repeats = argv[0], Path(argv[1]), int(argv[2])
    result = {"kabsch": kabsch, "loop": loop, "capture": capture}[kind](data, repeats)
    module = (sys.modules.get("pipeline.rigid") or sys.modules["jawcore.rigid"] if kind == "kabsch"
              else sys.modules["capture" if kind == "capture" else "replay"])
    tree = Path(module.__file__).resolve().parents[1]
    print(json.dumps({"tree": str(tree), **result}))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
