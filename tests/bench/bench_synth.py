"""Virtual rig and video benchmarks.

- render + encode of face video frames (1280x720, AV1), frames/s for one camera, beside
  encode-only of the same frames (the encoder's share of the cost);
- decode-only of a rendered 720p file with capture.video.read_frames (grey), beside
  OpenCV's VideoCapture decoding the same file (BGR, its own FFmpeg);
- board footage render + encode, frames/s;
- calibration of a rendered 3-camera session (board detection + Zhang + bundle adjustment),
  seconds, beside OpenCV's calibrateCamera alone on the same detections.
"""

from __future__ import annotations

import dataclasses
import tempfile
import time
from pathlib import Path

import cv2

from tests.bench.common import Row, rate_row, run_times

ROOT = Path(__file__).resolve().parent.parent.parent


def _spec(duration_s: float = 2.0):
    from pipeline.synth_session import load_subject

    spec, ms_path = load_subject(ROOT / "data" / "sample" / "subject_1.toml")
    return dataclasses.replace(spec, duration_s=duration_s), ms_path


def bench(repeats: int) -> list[Row]:
    import statistics

    from capture.calibration import calibrate_intrinsics, calibrate_rig, find_board_in_frames
    from capture.markerset import load_marker_set
    from capture.synth import session as synth
    from capture.video import VideoWriter, read_frames

    spec, ms_path = _spec()
    marker_set = load_marker_set(ms_path)
    plan = synth.plan_session(spec, marker_set)
    cam = plan.truth.rig[1]
    n = spec.n_frames
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench_synth_") as tmp:
        tmp = Path(tmp)
        face = tmp / "face.mp4"
        synth.render_face_video(plan, 1, face, None)
        frames = [f.image for f in read_frames(face)]

        def encode_only():
            with VideoWriter(tmp / "enc.mp4", spec.rate_hz, cam.width, cam.height, spec.codec) as w:
                for f in frames:
                    w.write(f)

        rows.append(rate_row("face video render + encode, 1280x720 AV1, one camera",
                             lambda: synth.render_face_video(plan, 1, face, None), n, "frames/s", repeats,
                             peer_fn=encode_only, peer_name="encode only",
                             note="peer: re-encoding the decoded frames (noise already smoothed by the first encode, "
                                  "so an upper bound of the encoder alone)"))

        def decode_ours():
            for _ in read_frames(face):
                pass

        def decode_cv2():
            cap = cv2.VideoCapture(str(face))
            while cap.read()[0]:
                pass
            cap.release()

        rows.append(rate_row("decode rendered 720p AV1 (capture.video, grey)", decode_ours, n, "frames/s",
                             repeats, peer_fn=decode_cv2, peer_name="cv2.VideoCapture"))

        B = spec.calibration_frames
        rows.append(rate_row("board footage render + encode, 1280x720 AV1, one camera",
                             lambda: synth.render_board_video(plan, 1, tmp / "board1.mp4", None), B, "frames/s", repeats))

        for c in range(len(plan.truth.rig)):
            if c != 1:  # camera 1's footage is the one just timed
                synth.render_board_video(plan, c, tmp / f"board{c}.mp4", None)
        names = plan.truth.rig.names
        sizes = {c.name: (c.width, c.height) for c in plan.truth.rig}

        def detect():
            return {name: find_board_in_frames(read_frames(tmp / f"board{c}.mp4"), spec.board)
                    for c, name in enumerate(names)}

        def calibrate():
            calibrate_rig(detect(), spec.board, sizes)

        dets = detect()

        def zhang_only():
            for name in names:
                calibrate_intrinsics(dets[name], spec.board, sizes[name])

        ours = run_times(calibrate, repeats)
        peer = run_times(zhang_only, repeats)
        rows.append(Row(f"calibrate {len(names)} cameras x {B} board frames (detect + Zhang + bundle adj.)",
                        statistics.median(ours), "s", statistics.median(peer), "Zhang alone (cv2)",
                        higher_is_better=False, spread=(min(ours), max(ours)),
                        note="ratio < 1: detection and the joint solve cost more than OpenCV's per-camera solve"))
    return rows


if __name__ == "__main__":
    t0 = time.perf_counter()
    for row in bench(3):
        print(row)
    print(f"{time.perf_counter() - t0:.1f} s")
