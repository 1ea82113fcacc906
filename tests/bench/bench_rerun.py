"""Rerun logging: its share of `jawlab process`'s wall time on the sample session, columnar
logging beside per-sample logging of the same entities, and the size of process.rrd beside
the videos as raw frames.

The sample session (the first of data/sample/subject_*.toml) is rendered once into a
temporary folder with `jawlab synth`, then processed `repeats` times with `jawlab process`;
the time inside the Rerun call (pipeline.rerun_log.session.process_recording) is measured
within each of those runs.
"""

from __future__ import annotations

import contextlib
import io
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import rerun as rr

from tests.bench.common import Row


def _per_sample_peer(log, path: Path) -> float:
    """The same entities logged the usual way, one `set_time` + `log` per sample (the peer)."""
    from pipeline.rerun_log.recording import FRAME, TIME

    t0 = time.perf_counter()
    rec = rr.RecordingStream("jawlab-bench")
    rec.save(path)
    pos = log.markers.positions
    names = list(log.markers.names)
    endpoints = None
    if log.part_origins is not None:
        from pipeline.rerun_log.muscles import muscle_endpoints

        endpoints = muscle_endpoints(log.part_origins, log.part_insertions, log.skull_R, log.skull_t,
                                     log.mandible_R, log.mandible_t)
    raw = log.jaw_raw.to_numpy()[:, 1:]
    filt = log.jaw_filtered.to_numpy()[:, 1:]
    for f, t in enumerate(log.time_s):
        rec.set_time(FRAME, sequence=f)
        rec.set_time(TIME, duration=float(t))
        seen = np.isfinite(pos[f]).all(axis=1)
        rec.log("world/markers", rr.Points3D(pos[f][seen], labels=[n for n, s in zip(names, seen) if s]))
        rec.log("capture/reprojection_error", rr.Scalars(log.markers.reproj_px[f]))
        for body, R, tr in (("skull", log.skull_R, log.skull_t), ("mandible", log.mandible_R, log.mandible_t)):
            if np.isfinite(R[f]).all():
                rec.log(f"world/{body}", rr.Transform3D(translation=tr[f], mat3x3=R[f]))
        rec.log("jaw/translation/raw", rr.Scalars(raw[f, :3]))
        rec.log("jaw/rotation/raw", rr.Scalars(raw[f, 3:]))
        rec.log("jaw/translation/filtered", rr.Scalars(filt[f, :3]))
        rec.log("jaw/rotation/filtered", rr.Scalars(filt[f, 3:]))
        if endpoints is not None and np.isfinite(endpoints[f]).all():
            rec.log("world/muscles", rr.LineStrips3D(endpoints[f]))
        if log.muscle_lengths_mm is not None:
            rec.log("muscles/length", rr.Scalars(log.muscle_lengths_mm[f]))
        if log.pixels is not None:
            for c, cam in enumerate(log.camera_names):
                px = log.pixels[f, c]
                ok = np.isfinite(px).all(axis=1)
                rec.log(f"world/cameras/{cam}/image/detections", rr.Points2D(px[ok]))
    rec.disconnect()
    return time.perf_counter() - t0


def bench(repeats: int) -> list[Row]:
    import pipeline.rerun_log.session as session_log
    from pipeline import cli
    from pipeline.demo import sample_subjects

    subject = sample_subjects()[0]
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench_rerun_") as tmp:
        folder = Path(tmp) / "session"
        with contextlib.redirect_stdout(io.StringIO()):
            assert cli.main(["synth", str(subject), "--out", str(folder)]) == 0

        inside: list[float] = []
        logs = []
        original = session_log.process_recording
        original_write = session_log.write_process_recording

        def timed(*args, **kwargs):
            t0 = time.perf_counter()
            try:
                return original(*args, **kwargs)
            finally:
                inside.append(time.perf_counter() - t0)

        def keep(path, log):
            logs.append(log)
            return original_write(path, log)

        session_log.process_recording = timed
        session_log.write_process_recording = keep
        totals = []
        try:
            for k in range(repeats + 1):  # the first run warms the caches (imports, meshes, codecs)
                t0 = time.perf_counter()
                with contextlib.redirect_stdout(io.StringIO()):
                    assert cli.main(["process", str(folder), "--out", str(Path(tmp) / "out")]) == 0
                if k:
                    totals.append(time.perf_counter() - t0)
        finally:
            session_log.process_recording = original
            session_log.write_process_recording = original_write
        logging = inside[1:]
        shares = [100 * a / b for a, b in zip(logging, totals)]
        log = logs[-1]
        n = log.markers.n_frames
        cams = log.camera_names
        rows.append(Row("Rerun logging share of jawlab process (sample session)", statistics.median(shares), "%",
                        None, "budget 10 %", False, (min(shares), max(shares)),
                        f"{n} frames, {len(cams)} cameras: logging {statistics.median(logging):.3f} s of "
                        f"{statistics.median(totals):.2f} s"))
        peer = [_per_sample_peer(log, Path(tmp) / f"peer{k}.rrd") for k in range(max(1, min(repeats, 3)))]
        rows.append(Row("process.rrd logging, columnar (send_columns)", statistics.median(logging), "s",
                        statistics.median(peer), "per-sample set_time+log", False,
                        (min(logging), max(logging)), "the peer logs only the main entities, no video or meshes"))
        rrd = Path(tmp) / "out" / "process.rrd"
        size = rrd.stat().st_size / 2**20
        raw = sum(c.width * c.height * 3 for c in log.rig) * n / 2**20 if log.rig is not None else 0.0
        rows.append(Row("process.rrd size, video as compressed asset", size, "MiB", raw, "raw RGB frames", False,
                        None, "peer = the same videos as per-frame raw images (computed, not written)"))
    return rows
