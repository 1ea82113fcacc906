"""Capture benchmarks: detection + tracking beside decoding, triangulation beside OpenCV, memory.

- frames/s per camera of decode + detect + track (capture.reconstruct.track_videos) on a
  4-camera 1280x720 AV1 session, beside decode-only of the same files in the same run
  (target: >= 70 % of decode-only);
- triangulated points/s for 2 and 4 views beside cv2.triangulatePoints for 2 views
  (target: faster for any number of views);
- peak memory (ru_maxrss of a fresh interpreter) of reconstruct for a video twice as long
  (target: no more than 10 % higher).
"""

from __future__ import annotations

import statistics
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import cv2
import numpy as np

from tests.bench.common import Row, rate_row, run_times

ROOT = Path(__file__).resolve().parent.parent.parent


def _session(folder: Path, n_cameras: int, n_frames: int, rate: float = 60.0):
    """Videos of a chewing face (drawn by tests/capture/synthetic.py), the rig and the marker set."""
    from capture.markerset import load_marker_set
    from capture.video import write_video
    from tests.capture.synthetic import chewing_motion, make_rig, render_frames

    marker_set = load_marker_set(ROOT / "data" / "markers.toml")
    rig = make_rig(n_cameras, seed=5)
    truth = chewing_motion(marker_set.positions, marker_set.bodies, n_frames, rate, rest_s=0.3, seed=5)
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for c, cam in enumerate(rig):
        paths.append(folder / f"{cam.name}.mp4")
        write_video(paths[-1], render_frames(cam, truth, seed=c), rate)
    (folder / "cameras.toml").write_text(rig.to_toml())
    return rig, marker_set, paths


def _per_camera_rows(repeats: int, folder: Path) -> list[Row]:
    from capture.reconstruct import load_reconstruct_config, per_frame_in_step, track_videos
    from capture.video import read_frames

    n_cams, n_frames = 4, 300
    rig, marker_set, paths = _session(folder / "speed", n_cams, n_frames)
    config = load_reconstruct_config()
    count = n_cams * n_frames

    def decode_threaded():
        for _ in per_frame_in_step(paths, lambda image: None):
            pass

    def decode_sequential():
        for p in paths:
            for _ in read_frames(p):
                pass

    def full():
        track_videos(paths, rig, marker_set, config)

    # interleave the three so load from elsewhere on the machine hits them alike
    times = {"full": [], "threaded": [], "sequential": []}
    full(), decode_threaded(), decode_sequential()
    for _ in range(repeats):
        for name, fn in (("full", full), ("threaded", decode_threaded), ("sequential", decode_sequential)):
            t0 = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - t0)
    rate = {k: [count / t for t in v] for k, v in times.items()}
    med = {k: statistics.median(v) for k, v in rate.items()}
    spread = (min(rate["full"]), max(rate["full"]))
    note = (f"{n_cams} cameras x {n_frames} frames, 1280x720 AV1; decode + detect + track, frames/s per camera; "
            "target ratio >= 0.7")
    return [
        Row("capture: decode+detect+track vs decode only (same reader)", med["full"], "frames/s",
            med["threaded"], "decode only", True, spread, note),
        Row("capture: decode+detect+track vs sequential decode", med["full"], "frames/s",
            med["sequential"], "read_frames, 1 file at a time", True, spread,
            "peer: capture.video.read_frames over each file in turn (no threads)"),
    ]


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
                         note="the whole step reconstruct runs; the peer does only the linear solve"))
    return rows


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


def _memory_row(folder: Path) -> Row:
    n_frames = 300
    peaks, traced = {}, {}
    for frames in (n_frames, 2 * n_frames):
        rig, _, paths = _session(folder / f"memory{frames}", 2, frames)
        out = subprocess.run([sys.executable, "-c", _MEMORY_SCRIPT, str(paths[0].parent / "cameras.toml"),
                              str(ROOT / "data" / "markers.toml"), *map(str, paths)],
                             capture_output=True, text=True, check=True, cwd=ROOT)
        peak_kb, traced_b = out.stdout.split()[-2:]
        peaks[frames] = int(peak_kb) / 1024  # MB
        traced[frames] = int(traced_b) / 1e6
    return Row("reconstruct peak memory, video twice as long", peaks[2 * n_frames], "MB",
               peaks[n_frames], f"{n_frames} frames", False, None,
               f"{2 * n_frames} vs {n_frames} frames, 2 cameras 1280x720, peak resident memory (VmHWM) of a "
               f"fresh interpreter; Python/numpy allocations (tracemalloc) {traced[2 * n_frames]:.1f} vs "
               f"{traced[n_frames]:.1f} MB; target: ratio >= 0.91 (at most 10 % more)")


def bench(repeats: int) -> list[Row]:
    with tempfile.TemporaryDirectory(prefix="bench_capture.") as tmp:
        folder = Path(tmp)
        rows = _per_camera_rows(repeats, folder)
        rows += _triangulation_rows(repeats)
        rows.append(_memory_row(folder))
    return rows


if __name__ == "__main__":
    from tests.bench.run import print_table

    print_table("capture", bench(int(sys.argv[1]) if len(sys.argv) > 1 else 3))
