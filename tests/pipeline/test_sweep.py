"""`jawlab sweep`: the grid, the set of files, and figures that follow the physics."""

from __future__ import annotations

import numpy as np
import pyarrow.parquet as pq
import pytest

from jawcore.errors import InputError
from pipeline.cli import main
from pipeline.sweep import parse_grid


def test_a_small_sweep_writes_its_set_and_pure_impedance_follows_the_series_spring(tmp_path, capsys):
    out = tmp_path / "sweep"
    assert main(["sweep", "fuzzy-10N", "--grid", "stiffness=500:2000:2:log", "--grid", "force=5:10:2",
                 "--out", str(out)]) == 0
    assert "8 runs" in capsys.readouterr().out
    names = {p.name for p in out.iterdir()}
    assert {"sweep.parquet", "sweep.csv", "sweep.rrd", "peak_force_n.png", "rms_error_n.png",
            "steady_state_error_n.png", "overshoot_vs_reference_pct.png"} <= names
    t = pq.read_table(out / "sweep.parquet").to_pandas()
    assert len(t) == 8 and set(t["control"]) == {"fuzzy", "impedance"}
    fuzzy, pure = t[t["control"] == "fuzzy"], t[t["control"] == "impedance"]
    assert fuzzy["reached"].all() and (fuzzy["steady_state_error_n"].abs() < 0.01).all()
    # pure impedance: k K / (K + k) (z_r - z_e), 10 mm into the surface, whatever the reference force
    k = pure["stiffness_n_per_m"].to_numpy()
    np.testing.assert_allclose(pure["final_force_n"], k * 600 / (600 + k) * 0.010, rtol=0.01)
    assert not pure["reached"].any()


@pytest.mark.parametrize("text, words", [
    ("stifness=1:2:3", "did you mean 'stiffness'"), ("force=1:2", "START:STOP:N"), ("force=0:2:3:log", "> 0"),
    ("force", "KEY=START:STOP:N"), ("force=a:2:3", "must be numbers"),
])
def test_bad_grids_are_one_clear_error(text, words):
    with pytest.raises(InputError, match=words):
        parse_grid(text)


def test_log_and_linear_grids():
    np.testing.assert_allclose(parse_grid("stiffness=100:1e6:5:log").values, [1e2, 1e3, 1e4, 1e5, 1e6])
    np.testing.assert_allclose(parse_grid("force=1:20:3").values, [1, 10.5, 20])


def test_batches_in_the_helper_process_give_the_same_figures(monkeypatch):
    """Every other batch is simulated in a forked helper (pipeline.forked): the figures are those of
    the same batches simulated one after the other in this process."""
    import dataclasses

    from pipeline import sweep
    from replay.control import load_control
    from replay.robot import load_robot
    from replay.scenario import load_scenario
    from replay.simulate import motion_reference

    base = load_scenario("fuzzy-10N")
    base = dataclasses.replace(base, duration=0.6, final_window=0.1, transient=0.1)
    robot, settings = load_robot(base.robot_file), load_control(base.control_file)
    ref = motion_reference(robot, base, settings.time_step)
    scenarios = [dataclasses.replace(base.with_surface(stiffness=k), control=c)
                 for k in (400.0, 900.0, 2000.0) for c in ("fuzzy", "impedance")]
    monkeypatch.setattr(sweep, "BATCH", 2)  # three batches: two here, one in the helper
    forked_ = sweep.simulate_points(robot, settings, scenarios, [ref] * len(scenarios), fork=True)
    here = sweep.simulate_points(robot, settings, scenarios, [ref] * len(scenarios), fork=False)
    for a, b in zip(forked_, here):
        assert {k: v for k, v in a.items() if k != "wall_seconds"} == {k: v for k, v in b.items() if k != "wall_seconds"}
