"""Capture benchmarks: detection + tracking beside decoding, triangulation beside OpenCV, memory.

- frames/s per camera of decode + detect + track (capture.reconstruct.track_videos) on a
  rendered 3-camera 1280x720 AV1 session (capture.synth, through `jawlab synth`'s code),
  beside decode-only of the same files in the same run (target: >= 70 % of decode-only),
  with the reader reconstruct uses (one decoder thread per camera), one file at a time, and
  side by side with the decoder's own threads; the note gives the CPU time of each; the
  same with the numpy paths instead of the compiled kernels (capture.jit), whose labels
  must be the same;
- the kernels' compilation in a fresh interpreter with an empty cache (a fresh clone's
  first run) beside loading them from the cache;
- triangulated points/s for 2 and 4 views beside cv2.triangulatePoints for 2 views
  (target: faster for any number of views);
- reconstruct's triangulation step (capture.reconstruct.triangulate_labelled: capture.robust,
  single views, pairs restored) on the rendered session's labelled detections, beside the
  same step before capture.robust landed (BEFORE_ROBUST: that commit's triangulate_labelled,
  capture/triangulate.py and capture/single_view.py, read with `git show` into temporary
  modules), in the same run;
- peak memory (ru_maxrss of a fresh interpreter) of reconstruct for a video twice as long
  (target: no more than 10 % higher).
"""

from __future__ import annotations

import ast
import importlib.util
import statistics
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import cv2
import numpy as np

from tests.bench.common import Row, rate_row

ROOT = Path(__file__).resolve().parent.parent.parent
#: The commit before capture.robust landed (aee2b86, "Robust multi-view estimates"): the
#: triangulation step "before" of issue 16.
BEFORE_ROBUST = "7df4f8eba477c0d0b7ac9d5baa88ad18c8cb3b1e"


BENCH_SUBJECT = """
subject = "B1"
seed = {seed}
[session]
duration_s = {duration}
[motion]
rest_s = 0.8
strokes = ["clench", "grind"]
[calibration]
frames = 4
"""


def _session(folder: Path, duration_s: float, seed: int = 11):
    """A session rendered by `jawlab synth`'s code (data/synth.toml's rig: 3 cameras
    1280x720 at 0.5 m, 100 Hz, AV1): (rig, marker set, video paths in the rig's order)."""
    from capture.markerset import load_marker_set
    from pipeline.synth_session import synthesize

    folder.mkdir(parents=True, exist_ok=True)
    subject = folder / "subject.toml"
    subject.write_text(BENCH_SUBJECT.format(seed=seed, duration=duration_s))
    truth = synthesize(subject, folder / "session")
    rig = truth.rig
    (folder / "cameras.toml").write_text(rig.to_toml())
    paths = [folder / "session" / "videos" / f"{name}.mp4" for name in rig.names]
    return rig, load_marker_set(folder / "session" / "markers.toml"), paths


def _per_camera_rows(repeats: int, session) -> tuple[list[Row], object]:
    from capture.reconstruct import load_reconstruct_config, per_frame_in_step, track_videos
    from capture.video import probe, read_frames

    rig, marker_set, paths = session
    config = load_reconstruct_config()
    n_cams, n_frames = len(paths), probe(paths[0]).n_frames
    count = n_cams * n_frames

    def decode_threaded():
        for _ in per_frame_in_step(paths, lambda image: None):
            pass

    def decode_sequential():
        for p in paths:
            for _ in read_frames(p):
                pass

    def decode_threaded_own():
        # the cameras side by side as reconstruct reads them, but each with the decoder's own
        # threads (the reader's setting before one decoder thread per camera)
        import threading

        def work(p):
            for _ in read_frames(p, threads=None):
                pass
        threads = [threading.Thread(target=work, args=(p,)) for p in paths]
        for t in threads:
            t.start()
        for t in threads:
            t.join()

    labels, tracked = {}, {}

    def full(compiled=None):
        tracked[compiled] = track_videos(paths, rig, marker_set, config, compiled=compiled)
        labels[compiled] = tracked[compiled].pixels

    # interleave them so load from elsewhere on the machine hits them alike
    runs = (("full", full), ("threaded", decode_threaded), ("sequential", decode_sequential),
            ("own threads", decode_threaded_own), ("numpy", lambda: full(False)))
    times = {name: [] for name, _ in runs}
    cpu = {name: [] for name, _ in runs}
    full(), decode_threaded(), decode_sequential()
    for _ in range(repeats):
        for name, fn in runs:
            t0, c0 = time.perf_counter(), time.process_time()
            fn()
            times[name].append(time.perf_counter() - t0)
            cpu[name].append(time.process_time() - c0)
    rate = {k: [count / t for t in v] for k, v in times.items()}
    med = {k: statistics.median(v) for k, v in rate.items()}
    cpu_ms = {k: 1e3 * statistics.median(v) / count for k, v in cpu.items()}
    spread = (min(rate["full"]), max(rate["full"]))
    a, b = labels[None], labels[False]
    same = bool((np.isnan(a) == np.isnan(b)).all())
    off = float(np.nanmax(np.abs(a - b))) if same and np.isfinite(a).any() else float("nan")
    note = (f"rendered session (capture.synth), {n_cams} cameras x {n_frames} frames, 1280x720 AV1 100 Hz; "
            "decode + detect + track, frames/s per camera; target ratio >= 0.7; CPU per camera-frame "
            f"{cpu_ms['full']:.3f} ms vs {cpu_ms['threaded']:.3f} ms decode only (CPU ratio "
            f"{cpu_ms['threaded'] / cpu_ms['full']:.2f})")
    return [
        Row("capture: decode+detect+track vs decode only (same reader)", med["full"], "frames/s",
            med["threaded"], "decode only", True, spread, note),
        Row("capture: decode+detect+track vs sequential decode", med["full"], "frames/s",
            med["sequential"], "read_frames, 1 file at a time", True, spread,
            "peer: capture.video.read_frames over each file in turn (the decoder's own threads)"),
        Row("capture: decode+detect+track vs decode, decoders' own threads", med["full"], "frames/s",
            med["own threads"], "3 files side by side", True, spread,
            "peer: the cameras decoded side by side with the decoder's own threads each (reconstruct uses "
            f"one per camera: on 2 cores that decodes faster); CPU {cpu_ms['own threads']:.3f} ms per camera-frame"),
        Row("capture: same, numpy paths (compiled=False) vs decode only", med["numpy"], "frames/s",
            med["threaded"], "decode only", True, (min(rate["numpy"]), max(rate["numpy"])),
            f"the window pass and fast step without the kernels; CPU per camera-frame {cpu_ms['numpy']:.3f} ms "
            f"(CPU ratio {cpu_ms['threaded'] / cpu_ms['numpy']:.2f}); labels of the two paths "
            + (f"identical, centres within {off:.1e} px" if same else "DIFFER")),
    ], tracked[None]


def _triangulation_rows(repeats: int) -> list[Row]:
    from capture.reconstruct import load_reconstruct_config
    from capture.triangulate import RigGeometry, triangulate, triangulate_normalized, undistort
    from tests.capture.synthetic import make_rig

    config = load_reconstruct_config().triangulate
    rig = make_rig(4, seed=2)
    n = 200_000
    rng = np.random.default_rng(0)
    X = rng.uniform(-0.08, 0.08, (n, 3))
    pixels = rig.project(X) + rng.normal(0, 0.1, (4, n, 2))
    xn = undistort(rig, pixels)
    geo = RigGeometry.of(rig)
    a, b = np.ascontiguousarray(xn[0].T), np.ascontiguousarray(xn[1].T)
    P0, P1 = geo.projections[0], geo.projections[1]

    def peer():
        cv2.triangulatePoints(P0, P1, a, b)

    rows = []
    for n_views in (2, 4):
        w = np.ones((n_views, n))

        def ours(n_views=n_views, w=w):
            triangulate_normalized(geo.projections[:n_views], xn[:n_views], w, geo.focal[:n_views],
                                   config.reweight_iterations)

        rows.append(rate_row(f"triangulate {n_views} views (linear, {config.reweight_iterations} reweighting)",
                             ours, n, "points/s", repeats, peer, n, "cv2.triangulatePoints 2 views",
                             note="same undistorted normalised points; ours weights views in pixels"))
    rows.append(rate_row("triangulate() 4 views: undistort, reprojection error, view rejection",
                         lambda: triangulate(rig, pixels, config), n, "points/s", repeats, peer, n,
                         "cv2.triangulatePoints 2 views",
                         note="the plain step (reconstruct's before capture.robust); the peer does only the linear solve"))
    # the robust step reconstruct runs now (capture.robust: quality, leave-one-out, drops)
    # beside the plain step it replaced, in the same run
    from capture.detect import FIELDS
    from capture.robust import expected_radius_px, robust_points

    robust_config = load_reconstruct_config().robust
    radii = np.full(n, 0.003)
    rows_in = np.full((4, n, len(FIELDS)), np.nan)
    rows_in[..., FIELDS.index("area")] = np.pi * (expected_radius_px(rig, X, radii) * rng.normal(1.1, 0.01, (4, n))) ** 2
    rows_in[..., FIELDS.index("elongation")] = 1.0 + np.abs(rng.normal(0, 0.005, (4, n)))
    rows.append(rate_row("robust_points 4 views: quality, leave-one-out, drops (reconstruct's step)",
                         lambda: robust_points(rig, undistort(rig, pixels), rows_in, radii, robust_config,
                                               config.reweight_iterations),
                         n, "points/s", repeats, lambda: triangulate(rig, pixels, config), n,
                         "triangulate() 4 views (the plain step, before)",
                         note="same points; the robust step also undistorts"))
    return rows


def _text_at(commit: str, path: str) -> str:
    """A file of the repository as it was at `commit` (git show)."""
    return subprocess.run(["git", "show", f"{commit}:{path}"], cwd=ROOT, capture_output=True, text=True,
                          check=True).stdout


def _module_at(commit: str, path: str, name: str):
    """The module at `path` as it was at `commit`, as a temporary module capture.<name> (its
    relative imports resolve to today's capture modules)."""
    text = _text_at(commit, path)
    module = importlib.util.module_from_spec(importlib.util.spec_from_loader(f"capture.{name}", loader=None))
    module.__package__ = "capture"
    sys.modules[module.__name__] = module      # dataclasses look their module up there
    exec(compile(text, f"{commit[:7]}:{path}", "exec"), module.__dict__)
    return module


def _step_before_robust():
    """triangulate_labelled(rig, labelled, triangulate config, single_view config, bodies) as it
    was at BEFORE_ROBUST, on that commit's capture/triangulate.py and capture/single_view.py."""
    import __future__

    triangulate_before = _module_at(BEFORE_ROBUST, "capture/triangulate.py", "_triangulate_before_robust")
    single_view_before = _module_at(BEFORE_ROBUST, "capture/single_view.py", "_single_view_before_robust")
    text = _text_at(BEFORE_ROBUST, "capture/reconstruct.py")
    node = next(n for n in ast.parse(text).body if isinstance(n, ast.FunctionDef) and n.name == "triangulate_labelled")
    namespace = {"np": np, "triangulate": triangulate_before.triangulate, "undistort": triangulate_before.undistort,
                 "single_view_points": single_view_before.single_view_points}
    exec(compile(ast.get_source_segment(text, node), f"{BEFORE_ROBUST[:7]}:capture/reconstruct.py", "exec",
                 flags=__future__.annotations.compiler_flag), namespace)
    return namespace["triangulate_labelled"]


def _step_row(repeats: int, session, tracked) -> Row:
    """reconstruct's triangulation step now beside the step before capture.robust, same data."""
    from capture.reconstruct import load_reconstruct_config, triangulate_labelled

    rig, marker_set, _ = session
    config = load_reconstruct_config()
    bodies = marker_set.body_indices()
    radii = np.asarray(marker_set.diameters, dtype=float) / 2
    task = "triangulation step (triangulate_labelled) vs before capture.robust"
    try:
        before = _step_before_robust()
    except (OSError, subprocess.CalledProcessError) as exc:   # no git, or a clone without that commit
        return Row(task, float("nan"), "points/s", None, f"before: not found ({exc.__class__.__name__})")
    n_frames, _, n_markers = tracked.pixels.shape[:3]
    count = n_frames * n_markers
    # each call on 10 copies of the session's frames (a step of a few ms is timed too coarsely)
    pixels = np.concatenate([tracked.pixels] * 10)
    detections = np.concatenate([tracked.detections] * 10)

    def now():
        return triangulate_labelled(rig, pixels, config, bodies, detections, radii)

    def then():
        return before(rig, pixels, config.triangulate, config.single_view, bodies)

    a, b = now(), then()
    off = np.linalg.norm(a.positions - b[0], axis=-1)
    both = np.isfinite(off)
    row = rate_row(task, now, 10 * count, "points/s", repeats, then, 10 * count,
                   f"before ({BEFORE_ROBUST[:7]})",
                   note=f"the rendered session's labelled detections ({n_frames} frames x {n_markers} markers, "
                        f"{len(rig)} cameras, 10 copies per call); 'before' is triangulate_labelled, "
                        f"capture/triangulate.py and capture/single_view.py at {BEFORE_ROBUST[:7]} (the commit before "
                        f"aee2b86 landed capture.robust), loaded from git; positions of the two within "
                        f"{1e3 * np.nanmax(off) if both.any() else float('nan'):.2g} mm (median "
                        f"{1e3 * np.nanmedian(off) if both.any() else float('nan'):.2g} mm), gaps "
                        f"{int((~np.isfinite(a.positions[..., 0])).sum())} now vs {int((~np.isfinite(b[0][..., 0])).sum())}")
    return row


_MEMORY_SCRIPT = textwrap.dedent("""
    import resource, sys, tracemalloc
    from capture.camera import Rig
    from capture.markerset import load_marker_set
    from capture.reconstruct import reconstruct
    rig = Rig.from_toml(sys.argv[1])
    tracemalloc.start()
    traj = reconstruct(sys.argv[3:], rig, load_marker_set(sys.argv[2]))
    traced = tracemalloc.get_traced_memory()[1]
    # VmHWM: this process's peak resident memory (ru_maxrss would carry over the parent's
    # peak across fork + exec on Linux)
    hwm = [line for line in open("/proc/self/status") if line.startswith("VmHWM")]
    peak_kb = int(hwm[0].split()[1]) if hwm else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    print(peak_kb, traced)
""")


def _memory_row(sessions: dict[str, tuple]) -> Row:
    from capture.video import probe

    peaks, traced, frames = {}, {}, {}
    for key, (rig, _, paths) in sessions.items():
        rig_file = paths[0].parent.parent.parent / "cameras.toml"
        out = subprocess.run([sys.executable, "-c", _MEMORY_SCRIPT, str(rig_file),
                              str(ROOT / "data" / "markers.toml"), *map(str, paths)],
                             capture_output=True, text=True, check=True, cwd=ROOT)
        peak_kb, traced_b = out.stdout.split()[-2:]
        peaks[key] = int(peak_kb) / 1024  # MB
        traced[key] = int(traced_b) / 1e6
        frames[key] = probe(paths[0]).n_frames
    return Row("reconstruct peak memory, video twice as long", peaks["long"], "MB",
               peaks["short"], f"{frames['short']} frames", False, None,
               f"{frames['long']} vs {frames['short']} frames, 3 cameras 1280x720, peak resident memory (VmHWM) "
               f"of a fresh interpreter; Python/numpy allocations (tracemalloc) {traced['long']:.1f} vs "
               f"{traced['short']:.1f} MB; target: ratio >= 0.91 (at most 10 % more)")


_WARM_UP = "from capture.reconstruct import warm_up; print(warm_up())"


def _compile_row() -> Row | None:
    """The kernels compiled in a fresh interpreter with an empty cache, beside loaded from it."""
    import os

    from capture.jit import AVAILABLE

    if not AVAILABLE:
        return None
    with tempfile.TemporaryDirectory(prefix="bench_capture_numba.") as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        seconds = [float(subprocess.run([sys.executable, "-c", _WARM_UP], capture_output=True, text=True,
                                        check=True, cwd=ROOT, env=env).stdout.split()[-1]) for _ in range(2)]
    return Row("capture kernels: compile on first use, empty cache", seconds[0], "s", None, "", False, None,
               "capture.jit.warm_up in a fresh interpreter (a fresh clone's first run pays this once); the next "
               f"process loads them from the cache (normally capture/__pycache__) in {seconds[1]:.2f} s")


def bench(repeats: int) -> list[Row]:
    with tempfile.TemporaryDirectory(prefix="bench_capture.") as tmp:
        folder = Path(tmp)
        sessions = {"long": _session(folder / "long", 4.0), "short": _session(folder / "short", 2.0)}
        rows, tracked = _per_camera_rows(repeats, sessions["long"])
        rows.append(_step_row(repeats, sessions["long"], tracked))
        compile_row = _compile_row()
        rows += [compile_row] if compile_row is not None else []
        rows += _triangulation_rows(repeats)
        rows.append(_memory_row(sessions))
    return rows


if __name__ == "__main__":
    from tests.bench.run import print_table

    print_table("capture", bench(int(sys.argv[1]) if len(sys.argv) > 1 else 3))
