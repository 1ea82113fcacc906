"""The README's figures ("What it is checked against") that tests hold at about 1.5x their value.

Each `Figure` measures its numbers (against the physics' prediction, not the code's own
output), is pinned in tests/test_figures.py at about 1.5x the value measured when it was
pinned (`PINS`; a regression past that fails CI), and writes its README row from the same
measurement: `python -m tests.figures` prints the figures, `python -m tests.figures --write`
rewrites those rows of README.md (each found by its "reproduce" cell). So the README says
what the tests hold, measured in one run. Figures of the closed loop only, for now: each is
a few simulated seconds; the others are held by their own tests (see the README).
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
