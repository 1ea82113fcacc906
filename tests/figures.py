"""The README's figures ("What it is checked against") that tests hold at about 1.5x their value.

Each `Figure` measures its numbers (against the physics' prediction, not the code's own
output), is pinned in tests/test_figures.py at about 1.5x the value measured when it was
pinned (`PINS`; a regression past that fails CI), and writes its README row from the same
measurement: `python -m tests.figures` prints the figures, `python -m tests.figures --write`
rewrites those rows of README.md (each found by its "reproduce" cell). So the README says
what the tests hold, measured in one run. Figures of the closed loop and of the robot's models
against MuJoCo, scikit-fuzzy and their own inverse, and the real photos' calibration beside
Qualisys (each a few seconds; tests/test_figures.py); the sample sessions' calibration, jaw
pose and workspace beside the virtual rig's truth, measured on the demo the suite runs once
(DEMO_FIGURES; pinned in tests/pipeline/test_demo.py; `--demo DIR` measures a demo folder
written with `--seconds 2.5`, else a demo is run). The others are held by their own tests.
"""

from __future__ import annotations

import dataclasses
import re
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

#: Pinned bounds, about 1.5x the figure measured (ratios: at most 1/1.5 below it).
#: Measured at pinning: impedance final-force error 0.00302 N; fuzzy 10 N |error| 1.56e-4 N
#: (1.59e-4 N worst of the five surfaces), overshoot 2.8e-4 % (worst), settling 0.596 s after
#: contact (0.638 s worst); fuzzy 5 N sine RMS 0.1026 N, 25.6-36.4 times below pure impedance.
#: Re-pinned by replay (issue 12: the force loop's anchor, the reference's motion past the surface
#: no longer moves the force): sine RMS 8.6e-5 N, 30400-43600 times below pure impedance; fuzzy
#: 10 N settling 0.686 s (0.74 s worst).
PINS = {
    "impedance_error_n": 0.0045,
    "fuzzy_error_n": 2.4e-4,
    "fuzzy_worst_error_n": 2.4e-4,
    "fuzzy_overshoot_pct": 4.5e-4,
    "fuzzy_settling_s": 0.96,
    "sine_rms_n": 1.3e-4,
    "sine_ratio_min": 20000.0,
}


@dataclass(frozen=True)
class Figure:
    reproduce: str                          # the README row's last cell, which finds the row
    measure: Callable[[], dict[str, float]]
    row: Callable[[dict[str, float]], str]  # the README row from the measurement


def _setup():
    from replay.control import load_control
    from replay.robot import load_robot
    from replay.scenario import load_scenario

    from jawcore.paths import data_file

    return load_robot(), load_control(), lambda name: load_scenario(data_file("scenarios", f"{name}.toml"))


def _variants(s):
    from tests.replay.test_simulate import variants

    return list(variants(s).values())


def impedance() -> dict[str, float]:
    """Pure impedance, 10 N: where it settles beside k_e K / (K + k_e) (z_r - z_e)."""
    from replay.simulate import simulate

    robot, settings, scenario = _setup()
    s = scenario("impedance-10N")
    (r,) = simulate(robot, settings, s)
    k, K = s.surface.stiffness, settings.impedance.stiffness
    predicted = k * K / (K + k) * s.surface.side * (s.reference.target_z - s.surface.z)
    final = r.metrics["final_force_n"]
    return {"final_n": final, "predicted_n": predicted, "impedance_error_n": abs(final - predicted)}


def fuzzy_step() -> dict[str, float]:
    """Fuzzy 10 N step: error, overshoot, settling after first contact; at k_ez, z_e +-30 %."""
    from replay.simulate import simulate

    robot, settings, scenario = _setup()
    runs = simulate(robot, settings, _variants(scenario("fuzzy-10N")))
    m = runs[0].metrics
    after_contact = [r.metrics["settling_time_s"] for r in runs]  # counted from first contact
    return {"fuzzy_error_n": abs(m["steady_state_error_n"]),
            "fuzzy_worst_error_n": max(abs(r.metrics["steady_state_error_n"]) for r in runs),
            "fuzzy_overshoot_pct": max(r.metrics["overshoot_pct"] for r in runs),
            "fuzzy_settling_s": max(after_contact), "nominal_settling_s": after_contact[0]}


def fuzzy_sine() -> dict[str, float]:
    """Fuzzy 5 N with the sinusoid: RMS error after the transient, and how many times below pure
    impedance's on the same motion, over the five surfaces."""
    from replay.simulate import simulate

    robot, settings, scenario = _setup()
    fuzzy = _variants(scenario("fuzzy-5N-sine"))
    pure = [dataclasses.replace(s, control="impedance") for s in fuzzy]
    runs = simulate(robot, settings, fuzzy + pure)
    rms = [r.metrics["rms_error_n"] for r in runs]
    ratios = [p / f for f, p in zip(rms[:len(fuzzy)], rms[len(fuzzy):])]
    return {"sine_rms_n": rms[0], "sine_pct": 100 * rms[0] / fuzzy[0].force_ref,
            "sine_ratio_min": min(ratios), "sine_ratio_max": max(ratios)}


FIGURES = [
    Figure("`jawlab replay data/scenarios/impedance-10N.toml`", impedance,
           lambda m: f"| pure impedance, 10 N (Fig. 12) | settles at {m['final_n']:.3f} N, predicted "
                     f"{m['predicted_n']:.3f} N |"),
    Figure("`jawlab replay data/scenarios/fuzzy-10N.toml`", fuzzy_step,
           lambda m: f"| fuzzy 10 N step (Fig. 13) | error {m['fuzzy_error_n']:.1e} N, overshoot "
                     f"{m['fuzzy_overshoot_pct']:.0f} %, settled {m['nominal_settling_s']:.2f} s after contact, "
                     f"also at k_ez and z_e ±30 % |"),
    Figure("`jawlab replay data/scenarios/fuzzy-5N-sine.toml`", fuzzy_sine,
           lambda m: f"| fuzzy 5 N with sinusoid (Fig. 14) | RMS error {m['sine_rms_n']:.1e} N "
                     f"({m['sine_pct']:.4f} %), {m['sine_ratio_min']:.0f}-{m['sine_ratio_max']:.0f} times below "
                     f"pure impedance (the reference stays past the surface, where its motion is ignored by "
                     f"design: docs/replay.md) |"),
]


# --- the robot's models against their independent references (MuJoCo, scikit-fuzzy, inverse kinematics)
# Measured at pinning (package, session 2): inverse dynamics vs MuJoCo worst 5.1e-15 N; forward
# kinematics 7.6e-13 m and 1.19e-11 rad worst, 3-5 Newton iterations; fuzzy block vs scikit-fuzzy
# 5.8e-15 over 1089 inputs. (The tests beside them hold 1e-6 N, 1e-9 m and rad, 1e-9: 1e2-1e8x looser.)
PINS.update({
    "dynamics_vs_mujoco_n": 7.7e-15,
    "fk_position_m": 1.15e-12,
    "fk_angle_rad": 1.8e-11,
    "fk_iterations_max": 7,
    "fuzzy_vs_skfuzzy": 8.7e-15,
})


def dynamics() -> dict[str, float]:
    """Leg forces of our inverse dynamics beside MuJoCo's mj_inverse on the same closed chain,
    along 1.2 s of chewing at 500 Hz with all six DOF moving (tests/replay/test_dynamics.py)."""
    import numpy as np

    from replay import dynamics as dyn
    from replay.robot import load_robot
    from tests.replay.mujoco_model import MujocoRobot
    from tests.replay.trajectories import chewing

    robot = load_robot()
    _, p, R, twist, twist_dot = chewing(robot, np.arange(0.0, 1.2, 0.002))
    f = dyn.inverse_dynamics(robot, p, R, twist, twist_dot)
    return {"dynamics_vs_mujoco_n": float(np.abs(f - MujocoRobot(robot).inverse_leg_forces(p, R, twist, twist_dot)).max())}


def kinematics() -> dict[str, float]:
    """Forward kinematics of the leg lengths inverse kinematics gives for 2000 poses of Table III's
    workspace: how far from the pose it started from, and Newton's iterations from home."""
    import numpy as np
    from scipy.spatial.transform import Rotation

    from replay import kinematics as kin
    from replay.robot import load_robot
    from tests.replay.test_kinematics import workspace_poses

    robot = load_robot()
    p, R = kin.pose_to_matrix(workspace_poses(robot, 2000, seed=4))
    fk = kin.forward_kinematics(robot, kin.inverse_kinematics(robot, p, R)[0])
    angle = (Rotation.from_matrix(fk.R) * Rotation.from_matrix(R).inv()).magnitude()
    return {"fk_position_m": float(np.abs(fk.p - p).max()), "fk_angle_rad": float(angle.max()),
            "fk_iterations_min": int(fk.iterations.min()), "fk_iterations_max": int(fk.iterations.max())}


def fuzzy_block() -> dict[str, float]:
    """The fuzzy block (batched) beside scikit-fuzzy's Mamdani ControlSystem on the inputs of
    tests/replay/test_fuzzy.py (the rule grid, its edges and random points)."""
    import numpy as np

    from replay.control import load_control
    from replay.fuzzy import evaluate_batch
    from tests.replay.test_fuzzy import cross_check_inputs, skfuzzy_outputs

    system = load_control().fuzzy
    e, r = cross_check_inputs(system)
    diff = np.abs(evaluate_batch(system, e, r) - skfuzzy_outputs(system, e, r))
    return {"fuzzy_vs_skfuzzy": float(diff.max()), "fuzzy_inputs": int(e.size)}


FIGURES += [
    Figure("`pytest tests/replay/test_dynamics.py`", dynamics,
           lambda m: f"| inverse dynamics vs MuJoCo, 1.2 s of 6-DOF chewing | worst {m['dynamics_vs_mujoco_n']:.1e} N |"),
    Figure("`pytest tests/replay/test_kinematics.py`", kinematics,
           lambda m: f"| forward(inverse kinematics) over 2000 Table III poses | {m['fk_position_m']:.1e} m, "
                     f"{m['fk_angle_rad']:.1e} rad; {m['fk_iterations_min']}-{m['fk_iterations_max']} Newton "
                     f"iterations |"),
    Figure("`pytest tests/replay/test_fuzzy.py`", fuzzy_block,
           lambda m: f"| fuzzy block vs scikit-fuzzy, {m['fuzzy_inputs']} inputs | {m['fuzzy_vs_skfuzzy']:.1e} |"),
]

# --- calibration of real photos: Pose2Sim's demo intrinsics photos beside its Qualisys calibration
# Measured at pinning (package, session 3): fx within 0.58 % of Qualisys, RMS 0.207-0.220 px on
# all four cameras (test_calibration.py holds 1 % and 0.3 px on three of four).
PINS.update({
    "real_fx_pct": 0.87,
    "real_rms_px": 0.33,
})


def calibration_real() -> dict[str, float]:
    """Intrinsics from Pose2Sim's board photos of its four cameras (4 x 7 inner corners, 60 mm)
    beside the focal lengths of its Qualisys calibration (Calib.qca.txt, 1/64 px units): the
    worst |fx / fx_Qualisys - 1| and the RMS reprojection per camera (tests/capture/test_calibration.py)."""
    import re

    import cv2

    from capture.calibration import Board, calibrate_intrinsics, find_board

    real = ROOT.parent / "shared" / "data" / "real" / "pose2sim-demo"
    qualisys_fx = [float(v) / 64 for v in re.findall(r'focalLengthU="([\d.]+)"', (real / "Calib.qca.txt").read_text())]
    board = Board(4, 7, 0.060)
    fx_pct, rms = [], []
    for cam in range(4):
        detections = {}
        for i, path in enumerate(sorted((real / "intrinsics" / f"int_cam0{cam + 1}_img").glob("*.jpg"))):
            corners = find_board(cv2.imread(str(path), cv2.IMREAD_GRAYSCALE), board, oriented=False)
            if corners is not None:
                detections[i] = corners
        intr = calibrate_intrinsics(detections, board, (1088, 1920))
        fx_pct.append(100 * abs(float(intr.K[0, 0]) / qualisys_fx[cam] - 1))
        rms.append(float(intr.rms_px))
    return {"real_fx_pct": max(fx_pct), "real_rms_px": max(rms), "real_rms_px_least": min(rms), "cameras": len(rms)}


FIGURES += [
    Figure("`pytest tests/capture/test_calibration.py -k real`", calibration_real,
           lambda m: f"| calibration, Pose2Sim photos vs Qualisys | RMS {m['real_rms_px_least']:.2f}-"
                     f"{m['real_rms_px']:.2f} px on {m['cameras']} of 4 cameras; fx within {m['real_fx_pct']:.1f} % |"),
]


# --- the sample sessions as the suite's demo renders, calibrates and processes them
# (`jawlab demo --seconds 2.5`, tests/pipeline/test_demo.py, which pins these in the same run;
# `python -m tests.figures` runs that demo itself). Each figure takes the demo's folder.
DEMO_SECONDS = 2.5
DEMO_REPRODUCE = "`jawlab demo --out d --seconds 2.5` (`pytest tests/pipeline/test_demo.py`)"
# Measured at pinning (package, session 3, the suite's demo from the wheel): focal lengths within
# 0.047 %, principal points 0.31 %, centres 0.29 mm, RMS 0.056-0.063 px (9 cameras); raw pose
# 0.102 mm (x of the two-camera S2) and 0.054 deg, 16 of 750 frames without a pose; workspace
# 0.177 mm and 0.067 deg. (tests/capture/test_calibration.py holds 0.5 %, 1 mm, 0.3 px.)
PINS_DEMO: dict[str, float] = {
    "calib_focal_pct": 0.07,
    "calib_principal_pct": 0.46,
    "calib_centre_mm": 0.44,
    "calib_rms_px": 0.094,
    "pose_mm": 0.15,
    "pose_deg": 0.082,
    "frames_without_pose": 24,
    "workspace_mm": 0.27,
    "workspace_deg": 0.10,
}


def _demo_sessions(demo: Path) -> list[tuple[str, Path, Path]]:
    """(name, session folder, processed folder) of each subject of a demo's folder."""
    return [(p.name, demo / "sessions" / p.name, p) for p in sorted((demo / "processed").iterdir())]


def demo_calibration(demo: Path) -> dict[str, float]:
    """Each sample session's calibration from its board footage beside the virtual rig's true
    cameras (the same world: the board at calibration frame 0): focal lengths, principal points,
    camera centres, and the bundle adjustment's reprojection RMS."""
    import json

    import numpy as np

    from capture.camera import Rig

    f_pct, c_pct, centre_mm, rms = [], [], [], []
    for _, session, _ in _demo_sessions(demo):
        true, est = Rig.from_toml(session / "truth" / "cameras.toml"), Rig.from_toml(session / "calibration" / "cameras.toml")
        report = json.loads((session / "calibration" / "report.json").read_text())
        for cam in true:
            e = est[cam.name]
            f_pct.append(100 * float(np.abs(np.diag(e.K)[:2] / np.diag(cam.K)[:2] - 1).max()))
            c_pct.append(100 * float(np.abs(e.K[:2, 2] / cam.K[:2, 2] - 1).max()))
            centre_mm.append(1e3 * float(np.linalg.norm(e.center - cam.center)))
            rms.append(float(report["cameras"][cam.name]["rms_px"]))
    return {"calib_focal_pct": max(f_pct), "calib_principal_pct": max(c_pct), "calib_centre_mm": max(centre_mm),
            "calib_rms_px": max(rms), "calib_rms_px_least": min(rms), "cameras": len(rms),
            "sessions": len(_demo_sessions(demo))}


def demo_pose(demo: Path) -> dict[str, float]:
    """Each sample session's raw jaw pose (before filtering) against the truth, per DOF RMS over
    the frames with a pose, and its workspace table against the truth's smoothed by the same
    moving average (tests/pipeline/compare_truth.py)."""
    import numpy as np

    from tests.pipeline.compare_truth import errors

    found = [(name, errors(session, out)) for name, session, out in _demo_sessions(demo)]
    mm = [(float(e["pose_rms"][:3].max()) * 1e3, name, "xyz"[int(e["pose_rms"][:3].argmax())]) for name, e in found]
    deg = [float(np.degrees(e["pose_rms"][3:].max())) for _, e in found]
    space = [e["workspace"]["all truth frames"] for _, e in found]
    worst = max(mm)
    return {"pose_mm": worst[0], "pose_deg": max(deg), "pose_worst": f"{worst[2]} of {worst[1]}",
            "frames_without_pose": sum(e["no_pose"] for _, e in found), "frames": sum(e["frames"] for _, e in found),
            "workspace_mm": max(m for m, _ in space), "workspace_deg": max(d for _, d in space),
            "sessions": len(found)}


DEMO_FIGURES = [
    Figure(f"`jawlab demo --out d --seconds {DEMO_SECONDS:g}`; `pytest tests/pipeline/test_demo.py -k figure_calibration`",
           demo_calibration,
           lambda m: f"| calibration of the {m['sessions']} sample sessions ({DEMO_SECONDS:g} s each; {m['cameras']} "
                     f"cameras) vs the true rig | f within {m['calib_focal_pct']:.3f} %, principal points within "
                     f"{m['calib_principal_pct']:.2f} %, centres within {m['calib_centre_mm']:.2f} mm, RMS "
                     f"{m['calib_rms_px_least']:.3f}-{m['calib_rms_px']:.3f} px |"),
    Figure(f"`jawlab demo --out d --seconds {DEMO_SECONDS:g}`; `pytest tests/pipeline/test_demo.py -k figure_pose`",
           demo_pose,
           lambda m: f"| jaw pose on the {m['sessions']} sample sessions ({DEMO_SECONDS:g} s each), head moving, "
                     f"before filtering | within {m['pose_mm']:.3f} mm and {m['pose_deg']:.3f} deg RMS per DOF (the "
                     f"worst, {m['pose_worst']}), a pose in {m['frames'] - m['frames_without_pose']} of {m['frames']} "
                     f"frames (full length: docs/capture.md) |"),
    Figure(f"`jawlab demo --out d --seconds {DEMO_SECONDS:g}`; `pytest tests/pipeline/test_demo.py -k figure_workspace`",
           demo_pose,
           lambda m: f"| their workspace tables vs the truth's with the same filter | within {m['workspace_mm']:.3f} "
                     f"mm and {m['workspace_deg']:.3f} deg |"),
]


def readme_with(text: str, rows: dict[str, str]) -> str:
    """README text with the row ending in each `reproduce` cell replaced by its new first cells."""
    for reproduce, cells in rows.items():
        pattern = re.compile(r"^\|[^\n]*\| " + re.escape(reproduce) + r" \|$", re.M)
        if not pattern.search(text):
            raise SystemExit(f"README.md: no row of the figures table ends in {reproduce}")
        text = pattern.sub(lambda _: f"{cells} {reproduce} |", text, count=1)
    return text


def check(figure: Figure, measured: dict[str, float], pins: dict[str, float]) -> None:
    """AssertionError when a pinned figure is past its pin (an upper bound; `_min` keys a lower
    one) or the README's row no longer says what was measured."""
    pinned = {k: v for k, v in pins.items() if k in measured}
    assert pinned, f"{figure.measure.__name__}: nothing pinned"
    beyond = {k: (measured[k], bound) for k, bound in pinned.items()
              if (measured[k] < bound if k.endswith("_min") else measured[k] > bound)}
    assert beyond == {}, f"figures past their pins (measured, pin): {beyond}"
    readme = (ROOT / "README.md").read_text()
    assert f"{figure.row(measured)} {figure.reproduce} |" in readme, (
        "README.md's row no longer says what was measured: run `python -m tests.figures --write`")


def _demo_folder(argv: list[str]) -> Path:
    """`--demo DIR` (a demo folder written with --seconds DEMO_SECONDS), else a new demo run."""
    if "--demo" in argv:
        return Path(argv[argv.index("--demo") + 1])
    import tempfile

    from pipeline.demo import demo

    folder = Path(tempfile.mkdtemp(prefix="figures-demo-")) / "d"
    demo(folder, seconds=DEMO_SECONDS)
    return folder


def main(argv: list[str]) -> int:
    rows = {}
    demo = _demo_folder(argv)
    for figure in FIGURES + DEMO_FIGURES:
        measured = figure.measure(demo) if figure in DEMO_FIGURES else figure.measure()
        rows[figure.reproduce] = figure.row(measured)
        print(figure.reproduce, {k: f"{v:.4g}" if isinstance(v, float) else v for k, v in measured.items()})
    if "--write" in argv:
        readme = ROOT / "README.md"
        readme.write_text(readme_with(readme.read_text(), rows))
        print(f"wrote {len(rows)} rows of {readme}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
