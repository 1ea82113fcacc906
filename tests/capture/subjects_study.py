"""Twenty rendered subjects of varied skin, placement, camera layout and occlusion (issue 16).

    .venv/bin/python -m tests.capture.subjects_study [FOLDER] [--subjects N] [--first K] [--reuse]

Subject k (0-19) is drawn from k alone (the same twenty every run): skin from dark to light
(SKIN), a saturating camera on some, a specular forehead on some, its own seed
(so its own marker placement, motion noise, occluders and glints), a layout of 2, 3 or 4
cameras, 2 or 4 occluder events per camera, and on the layouts of three or more cameras one
marker cut by an edge in one view (5-30 % of its disc, steady or on and off). Each 2 s session
is rendered, reconstructed with the rig's true cameras (the capture step alone: calibration
is held by its own tests) and put through pipeline's stages as `jawlab process` runs them.

Per subject it prints the raw jaw pose's RMS error per DOF against the truth, the frames
without a pose (and how many of them had a marker that no camera saw, occluders in every view
that sees it, or that one camera only saw: a body of three markers almost on a line, as the
forehead's, cannot place it along that view's ray, and gap filling leaves gaps longer than
[gaps] max_interpolated_s open), the worst marker's 3D RMS error, the labels found wrong
(a labelled detection more than 3 px from where the marker truly is in that view: a disc is
8-18 px across, so another blob), and the skin about the markers (their rings' upper
quartile) with the lowest contrast. A subject is within when its pose is within 0.2 mm /
0.1 deg RMS and it has a pose in every frame where two cameras or more saw each marker. Then the
worst subject's figures. docs/capture.md gives them.
`--reuse`: a subject already rendered in FOLDER from the same file is not rendered again (after
a change to the capture or the processing, not to the virtual rig). (A tool, not a test: about
15 s of CPU per subject.)
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np

# The renderer's skin level (data/synth.toml [render] skin_dn: the face where it faces the
# camera at its nearest point; the ring light's Lambert and inverse-square fall-off, the
# lens's vignetting and the skin's texture make the skin about the markers 0.45-0.95 of it).
# On the lightest, the skin about a forehead marker reaches 200-230 grey levels (each
# subject's line states the range its markers' rings saw), as issue 16's brightest camera.
SKIN = (40.0, 80.0, 120.0, 170.0, 220.0, 260.0)
LAYOUTS = {
    2: '[rig]\ncameras = ["left", "right"]\nazimuth_deg = [8.0, -15.0]\nelevation_deg = [12.0, -6.0]\n'
       'focal_px = [1395.0, 1408.0]\nprincipal_offset_px = [[-3.0, 4.0], [5.0, -2.0]]\n'
       'distortion = [[-0.11, 0.08, 0.0003, -0.0002, 0.0], [-0.12, 0.10, -0.0004, 0.0003, 0.0]]\n',
    3: "",   # data/synth.toml's: -35, 0, +35 degrees
    4: '[rig]\ncameras = ["cam0", "cam1", "cam2", "cam3"]\nazimuth_deg = [-45.0, -15.0, 15.0, 45.0]\n'
       'elevation_deg = [6.0, 16.0, 16.0, 6.0]\nfocal_px = [1402.0, 1388.0, 1395.0, 1410.0]\n'
       'principal_offset_px = [[3.0, -2.0], [-4.0, 3.0], [2.0, 4.0], [-5.0, -3.0]]\n'
       'distortion = [[-0.12, 0.09, 0.0004, -0.0003, 0.0], [-0.10, 0.07, -0.0005, 0.0002, 0.0], '
       '[-0.13, 0.11, 0.0002, 0.0004, 0.0], [-0.11, 0.08, -0.0002, -0.0004, 0.0]]\n',
}
CUT_MARKERS = ("forehead_left", "forehead_center", "forehead_right", "chin")   # seen by every camera
WRONG_PX = 3.0


def subject(k: int) -> tuple[str, str]:
    """(subject file text, a one-line description) of subject k."""
    rng = np.random.default_rng(1600 + k)
    skin = SKIN[k % len(SKIN)]
    n_cams = (3, 4, 2, 3)[k % 4]
    gain = 1.25 if k % 5 == 3 and skin <= 100 else 1.0       # saturating markers
    specular = 60.0 if k % 3 == 1 and skin <= 130 else 0.0
    occlusions = (2, 4)[k % 2]
    text = (f'subject = "R{k:02d}"\nseed = {1600 + k}\n[session]\nduration_s = 2.0\n'
            f'[face]\nplacement_error_mm = {rng.uniform(1.0, 2.0):.2f}\n'
            f'[motion]\nrest_s = 0.6\nstrokes = ["clench", "grind"]\nperiod_s = {rng.uniform(0.55, 0.7):.2f}\n'
            f"[calibration]\nframes = 2\n{LAYOUTS[n_cams]}"
            f"[render]\nskin_dn = {skin}\ncamera_gain = {gain}\nspecular_dn = {specular}\n"
            f"occlusions_per_camera = {occlusions}\n")
    what = f"skin {skin:g}, {n_cams} cameras, gain {gain:g}, specular {specular:g}, {occlusions} occluders/camera"
    if n_cams >= 3:
        marker = CUT_MARKERS[rng.integers(len(CUT_MARKERS))]
        camera = f"cam{rng.integers(n_cams)}"
        fraction = float(rng.choice([0.05, 0.1, 0.2, 0.3]))
        blink = "blink_s = [0.3, 0.2]\n" if k % 2 else ""
        text += (f'[[render.cuts]]\nmarker = "{marker}"\ncamera = "{camera}"\nfraction = {fraction}\n'
                 f"angle_deg = {rng.uniform(0, 360):.0f}.0\n{blink}")
        what += f", {marker} {fraction:.0%} cut in {camera}" + (" on and off" if blink else "")
    return text, what


def measure(root: Path, k: int, reuse: bool = False) -> dict:
    from capture.reconstruct import reconstruct_views
    from jawcore.errors import InputError
    from pipeline.inputs import in_memory
    from pipeline.process import run_stages
    from pipeline.process_config import load_processing_config
    from pipeline.session import load_session
    from pipeline.synth_session import synthesize

    text, what = subject(k)
    spec_file, folder = root / f"R{k:02d}.toml", root / f"R{k:02d}"
    if reuse and spec_file.exists() and spec_file.read_text() == text and (folder / ".jawlab-set.json").exists():
        from capture.markerset import load_marker_set
        from capture.synth.session import plan_session
        from pipeline.synth_session import load_subject

        spec, ms_path = load_subject(spec_file)
        truth = plan_session(spec, load_marker_set(ms_path)).truth     # what the rendering drew
    else:
        spec_file.write_text(text)
        truth = synthesize(spec_file, folder, overwrite=True)
    session = load_session(folder)
    try:
        views = reconstruct_views(session.videos, truth.rig, session.marker_set)
    except InputError as exc:
        return {"k": k, "what": what, "refused": str(exc), "wrong_labels": 0, "labels": 0}
    found = np.isfinite(views.pixels).all(axis=-1)
    off = np.linalg.norm(views.pixels - truth.pixels, axis=-1)
    wrong = int((found & ~(off <= WRONG_PX)).sum())
    error = np.linalg.norm(views.trajectories.positions - truth.markers.positions, axis=-1) * 1e3
    marker_rms = np.sqrt(np.nanmean(error ** 2, axis=0))
    from capture.detect import FIELDS
    rows = views.detections[found]
    skin = np.percentile(rows[:, FIELDS.index("bg")], [50, 99])
    low = np.percentile(rows[:, FIELDS.index("contrast")], 1)
    out = {"k": k, "what": what, "wrong_labels": wrong, "labels": int(found.sum()), "skin": skin, "low_contrast": low,
           "worst_marker": views.trajectories.names[int(np.nanargmax(marker_rms))], "worst_marker_mm": float(np.nanmax(marker_rms))}
    config = load_processing_config()
    try:
        result = run_stages(in_memory(views.trajectories, session.marker_set, str(folder), rest=session.rest_s,
                                      config=config), config)
    except InputError as exc:
        return out | {"refused": str(exc)}
    pose = result.jaw.pose_raw
    ok = np.isfinite(pose).all(axis=1)
    rms = np.sqrt(np.mean((pose[ok] - truth.jaw_pose[ok]) ** 2, axis=0))
    views = truth.visible.sum(axis=1).min(axis=1)        # the fewest cameras that saw a marker, per frame
    return out | {"pose_mm": rms[:3] * 1e3, "pose_deg": np.degrees(rms[3:]), "no_pose": int((~ok).sum()),
                  "no_pose_unseen": int((~ok & (views == 0)).sum()), "no_pose_one": int((~ok & (views == 1)).sum()),
                  "frames": int(ok.size)}


def line(r: dict) -> str:
    head = f"R{r['k']:02d} ({r['what']}): "
    tail = (f"; labels wrong {r['wrong_labels']} of {r['labels']}; worst marker {r['worst_marker']} "
            f"{r['worst_marker_mm']:.3f} mm RMS; skin about the labelled markers median {r['skin'][0]:.0f}, "
            f"99th percentile {r['skin'][1]:.0f}; contrast 1st percentile {r['low_contrast']:.0f}") if r["labels"] else ""
    if "refused" in r:
        return head + f"refused: {r['refused']}" + tail
    return (head + f"pose RMS x y z {np.round(r['pose_mm'], 3).tolist()} mm, rx ry rz "
            f"{np.round(r['pose_deg'], 3).tolist()} deg, {r['no_pose']} of {r['frames']} frames without "
            f"({r['no_pose_unseen']} with a marker no camera saw, {r['no_pose_one']} with one seen by one camera only)"
            + tail)


def main(argv: list[str]) -> int:
    n = int(argv[argv.index("--subjects") + 1]) if "--subjects" in argv else 20
    first = int(argv[argv.index("--first") + 1]) if "--first" in argv else 0
    folders = [a for i, a in enumerate(argv) if not a.startswith("--") and (i == 0 or argv[i - 1] not in ("--subjects", "--first"))]
    root = Path(folders[0]) if folders else Path(tempfile.mkdtemp(prefix="subjects_study-"))
    root.mkdir(parents=True, exist_ok=True)
    results = []
    for k in range(first, n):
        results.append(measure(root, k, "--reuse" in argv))
        print(line(results[-1]), flush=True)
    posed = [r for r in results if "refused" not in r]
    within = [r for r in posed if r["pose_mm"].max() <= 0.2 and r["pose_deg"].max() <= 0.1
              and r["no_pose"] == r["no_pose_unseen"] + r["no_pose_one"]]
    n = len(results)
    print(f"{len(within)} of {n} within 0.2 mm / 0.1 deg RMS with a pose in every frame where two or more cameras saw "
          f"each marker ({sum(r['no_pose'] == 0 for r in within)} of them in every frame); "
          f"{sum(r['wrong_labels'] > 0 for r in results)} with a label wrong; {n - len(posed)} refused")
    if posed:
        worst = max(posed, key=lambda r: max(r["pose_mm"].max() / 0.2, r["pose_deg"].max() / 0.1))
        print("worst: " + line(worst))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
