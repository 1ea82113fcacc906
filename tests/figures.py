"""The README's figures ("What it is checked against") that tests hold at about 1.5x their value.

Each `Figure` measures its numbers (against the physics' prediction, not the code's own
output), is pinned in tests/test_figures.py at about 1.5x the value measured when it was
pinned (`PINS`; a regression past that fails CI), and writes its README row from the same
measurement: `python -m tests.figures` prints the figures, `python -m tests.figures --write`
rewrites those rows of README.md (each found by its "reproduce" cell). So the README says
what the tests hold, measured in one run. Figures of the closed loop and of the robot's models
against MuJoCo, scikit-fuzzy and their own inverse (each a few seconds); the others are held
by their own tests (see the README).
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

def readme_with(text: str, rows: dict[str, str]) -> str:
    """README text with the row ending in each `reproduce` cell replaced by its new first cells."""
    for reproduce, cells in rows.items():
        pattern = re.compile(r"^\|[^\n]*\| " + re.escape(reproduce) + r" \|$", re.M)
        if not pattern.search(text):
            raise SystemExit(f"README.md: no row of the figures table ends in {reproduce}")
        text = pattern.sub(lambda _: f"{cells} {reproduce} |", text, count=1)
    return text


def main(argv: list[str]) -> int:
    rows = {}
    for figure in FIGURES:
        measured = figure.measure()
        rows[figure.reproduce] = figure.row(measured)
        print(figure.reproduce, {k: f"{v:.4g}" for k, v in measured.items()})
    if "--write" in argv:
        readme = ROOT / "README.md"
        readme.write_text(readme_with(readme.read_text(), rows))
        print(f"wrote {len(rows)} rows of {readme}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
