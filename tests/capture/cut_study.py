"""Markers partly hidden in one or two views: the marker's 3D error and the jaw pose against the truth.

    .venv/bin/python -m tests.capture.cut_study [FOLDER] [CASE ...]

renders a 2 s session per case (data/synth.toml's rig, 3 cameras; the subject below with the
case's [[render.cuts]]: a dark straight edge across the marker's disc in the views named, for
the whole record or on and off), reconstructs it with the rig's true cameras and prints, per
case: the cut markers' RMS and worst 3D error with capture.robust and with the plain
triangulation it replaced, the raw jaw pose's RMS error per DOF against the truth (pipeline's
stages, as `jawlab process` runs them), and the view report's lines for the cut markers.
docs/capture.md gives the figures. (A tool, not a test: tests/capture/test_cut_sessions.py
holds one case.) Cases: none cut05 cut20 cut30 two20 chin30 (default: all).
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np

SUBJECT = """subject = "C"
seed = 5
[session]
duration_s = 2.0
[motion]
rest_s = 0.6
strokes = ["clench", "grind"]
period_s = 0.6
[render]
occlusions_per_camera = 0
transient_reflections = 0
[calibration]
frames = 2
"""


def cut(marker: str, camera: str, fraction: float, angle_deg: float, blink_s: str = "") -> str:
    return (f'[[render.cuts]]\nmarker = "{marker}"\ncamera = "{camera}"\nfraction = {fraction}\n'
            f"angle_deg = {angle_deg}\n" + (f"blink_s = {blink_s}\n" if blink_s else ""))


CASES = {
    "none": ("forehead_left", ""),
    "cut05": ("forehead_left", cut("forehead_left", "cam1", 0.05, -60.0)),
    "cut20": ("forehead_left", cut("forehead_left", "cam1", 0.2, -60.0)),
    "cut30": ("forehead_left", cut("forehead_left", "cam1", 0.3, 30.0)),
    "two20": ("forehead_left", cut("forehead_left", "cam1", 0.2, -60.0) + cut("forehead_left", "cam0", 0.2, 200.0)),
    "chin30": ("chin", cut("chin", "cam2", 0.3, 120.0, "[0.3, 0.2]")),
}


def study(root: Path, name: str) -> None:
    from capture.markerset import load_marker_set
    from capture.reconstruct import load_reconstruct_config, reconstruct_views, triangulate_labelled
    from jawcore.errors import InputError
    from pipeline.inputs import in_memory
    from pipeline.process import run_stages
    from pipeline.process_config import load_processing_config
    from pipeline.session import load_session
    from pipeline.synth_session import synthesize

    marker, cuts = CASES[name]
    subject = root / f"{name}.toml"
    subject.write_text(SUBJECT + cuts)
    truth = synthesize(subject, root / name, overwrite=True)
    session = load_session(root / name)
    marker_set = load_marker_set(root / name / "markers.toml")
    views = reconstruct_views(session.videos, truth.rig, session.marker_set)
    plain = triangulate_labelled(truth.rig, views.pixels, load_reconstruct_config(), marker_set.body_indices())
    m = marker_set.names.index(marker)
    for label, positions in (("robust", views.trajectories.positions), ("plain", plain.positions)):
        error = np.linalg.norm(positions - truth.markers.positions, axis=-1)[:, m] * 1e3
        seen = np.isfinite(error)
        print(f"{name} {label}: {marker} RMS {np.sqrt(np.mean(error[seen] ** 2)) if seen.any() else np.nan:.4f} mm, "
              f"max {np.max(error[seen]) if seen.any() else np.nan:.4f} mm, no point in {int((~seen).sum())} frames")
    config = load_processing_config()
    try:
        result = run_stages(in_memory(views.trajectories, session.marker_set, str(root / name),
                                      rest=session.rest_s, config=config), config)
    except InputError as exc:
        print(f"{name} jaw pose: refused: {exc}")
    else:
        pose = result.jaw.pose_raw
        ok = np.isfinite(pose).all(axis=1)
        rms = np.sqrt(np.mean((pose[ok] - truth.jaw_pose[ok]) ** 2, axis=0))
        print(f"{name} jaw pose RMS: x y z {np.round(rms[:3] * 1e3, 3).tolist()} mm, rx ry rz "
              f"{np.round(np.degrees(rms[3:]), 3).tolist()} deg; {int((~ok).sum())} of {ok.size} frames without")
    for line in views.view_report():
        if line.startswith(marker + " "):
            print(f"{name}   {line}")


def main(argv: list[str]) -> int:
    folders = [a for a in argv if a not in CASES]
    root = Path(folders[0]) if folders else Path(tempfile.mkdtemp(prefix="cut_study-"))
    root.mkdir(parents=True, exist_ok=True)
    for name in [a for a in argv if a in CASES] or list(CASES):
        study(root, name)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
