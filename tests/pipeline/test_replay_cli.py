"""`jawlab replay`: the files it writes (DESIGN.md columns, units, metrics) and one clear error,
with nothing written, for each kind of bad input."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from pipeline.cli import main
from pipeline.files import parquet_metadata
from pipeline.tables import workspace_to_frame, write_jaw_pose, write_workspace_csv

DESIGN_METRICS = ("steady_state_error_n", "overshoot_pct", "settling_time_s", "rms_error_n", "peak_force_n",
                  "sim_seconds", "wall_seconds")


def chewing(t):
    """A jaw pose trajectory about rest (m, rad): opens 12 mm down and 4 mm back, 6 deg about y, 0.5 Hz."""
    phase = 0.5 - 0.5 * np.cos(np.pi * t)
    pose = np.zeros((t.size, 6))
    pose[:, 0] = -0.004 * phase
    pose[:, 1] = 0.002 * np.sin(np.pi * t)
    pose[:, 2] = -0.012 * phase
    pose[:, 4] = np.radians(6.0) * phase
    return pose


@pytest.fixture()
def session(tmp_path):
    """A processed session's jaw_pose.parquet with its workspace.csv beside it."""
    d = tmp_path / "processed"
    t = np.arange(0, 3.0, 0.01)
    pose = chewing(t)
    write_jaw_pose(d / "jaw_pose.parquet", t, pose)
    write_workspace_csv(d / "workspace.csv", workspace_to_frame(pose.min(axis=0), pose.max(axis=0)))
    return d


def run_cli(*args) -> int:
    return main(["replay", *map(str, args)])


def test_scenario_run_writes_the_design_files(tmp_path, data_dir, capsys):
    out = tmp_path / "run"
    assert run_cli(data_dir / "scenarios" / "fuzzy-10N.toml", "--out", out) == 0
    printed = capsys.readouterr().out
    assert "steady-state error" in printed and "real-time factor" in printed
    table = pd.read_parquet(out / "replay.parquet")
    for prefix in ("", "ref_", "mod_"):
        assert {f"{prefix}{a}" for a in ("x_mm", "y_mm", "z_mm", "rx_deg", "ry_deg", "rz_deg")} <= set(table.columns)
    assert {f"leg_length_{i}_mm" for i in range(1, 7)} | {f"leg_force_{i}_n" for i in range(1, 7)} <= set(table.columns)
    units = json.loads(parquet_metadata(out / "replay.parquet")["units"])
    assert units["force_n"] == "N" and units["z_mm"] == "mm" and units["time_s"] == "s" and units["rx_deg"] == "deg"
    metrics = json.loads((out / "metrics.json").read_text())
    assert list(metrics)[:7] == list(DESIGN_METRICS)
    # eq. 9 from the written pose: the force column is the surface's spring on the actual z
    z_e = metrics["surface_z_m"]
    np.testing.assert_allclose(table["force_n"], 1000.0 * np.maximum(table["z_mm"] / 1e3 - z_e, 0.0), atol=1e-9)
    assert abs(metrics["steady_state_error_n"]) <= 0.1 and metrics["peak_force_n"] == pytest.approx(table["force_n"].max())
    assert metrics["sim_seconds"] == pytest.approx(table["time_s"].iloc[-1])


def test_trajectory_replay_takes_the_surface_from_the_workspace(tmp_path, data_dir, session, capsys):
    out = tmp_path / "run"
    assert run_cli(data_dir / "scenarios" / "chewing-replay.toml", "--trajectory", session / "jaw_pose.parquet",
                   "--out", out) == 0
    printed = capsys.readouterr().out
    assert "figures that apply: the contact phases" in printed and "steady-state error" not in printed
    metrics = json.loads((out / "metrics.json").read_text())
    table = pd.read_parquet(out / "replay.parquet")
    workspace = pd.read_csv(session / "workspace.csv", index_col=0)
    assert metrics["surface_z_m"] == pytest.approx(0.100 + workspace.loc["max", "z_mm"] / 1e3, abs=1e-9)
    assert metrics["sim_seconds"] == pytest.approx(2.99, abs=0.002)
    t = table["time_s"].to_numpy()
    truth = chewing(t)  # the replayed reference is the trajectory about home (spline of 10 ms samples)
    np.testing.assert_allclose(table["ref_z_mm"], 100.0 + truth[:, 2] * 1e3, atol=1e-3)
    np.testing.assert_allclose(table["ref_ry_deg"], np.degrees(truth[:, 4]), atol=1e-4)
    assert table["force_n"].max() > 0.8 * 5.0  # presses as the jaw closes onto the limit
    assert not table["force_n"][truth[:, 2] < -0.008].any()  # and lets go with the mouth open
    # The jaw closes twice (t = 0 and 2 s): two closed phases, a contact in each, and the
    # contact-phase figures say so (the step-response keys stay, DESIGN.md's first).
    assert list(metrics)[:7] == list(DESIGN_METRICS) and metrics["figures_apply"] == "contact phases"
    assert metrics["closed_phase_count"] == 2 and metrics["closed_phases_with_contact"] == 2
    assert metrics["contact_count"] == len(metrics["contacts"]) == 2
    starts = [c["start_s"] for c in metrics["contacts"]]
    assert starts[0] < 0.2 and abs(starts[1] - 2.0) < 0.3
    in_contact = table["force_n"] > 0
    assert metrics["contact_fraction"] == pytest.approx(in_contact.mean())
    assert table["engaged"].dtype == bool and not table["engaged"][truth[:, 2] < -0.004].any()


def test_the_scenario_can_override_the_workspace_surface(tmp_path, data_dir, session):
    text = (data_dir / "scenarios" / "chewing-replay.toml").read_text()
    scen = tmp_path / "s.toml"
    scen.write_text(text.replace('side = "above"', 'side = "above"\nsurface_z_m = 0.3'))
    out = tmp_path / "run"
    assert run_cli(scen, "--trajectory", session / "jaw_pose.parquet", "--out", out) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["surface_z_m"] == 0.3 and metrics["peak_force_n"] == 0.0


def _bad_trajectory(session, change):
    table = pd.read_parquet(session / "jaw_pose.parquet")
    table = change(table)
    path = session / "bad.parquet"
    table.to_parquet(path)
    return path


@pytest.mark.parametrize("case, expected", [
    ("unknown key", "unknown key"), ("missing value", "missing value"), ("wrong columns", "missing columns"),
    ("nan", "NaN"), ("unreachable", "out of reach"), ("no workspace", "workspace.csv"),
    ("no motion", "--trajectory"), ("no file", "no such file"),
])
def test_bad_input_is_one_clear_error_and_nothing_is_written(tmp_path, data_dir, session, capsys, case, expected):
    scenarios = data_dir / "scenarios"
    scen, traj = scenarios / "fuzzy-10N.toml", None
    if case == "unknown key":
        scen = tmp_path / "s.toml"
        scen.write_text((scenarios / "fuzzy-10N.toml").read_text().replace("[force]", "[force]\ngain = 2"))
    elif case == "missing value":
        scen = tmp_path / "s.toml"
        scen.write_text((scenarios / "fuzzy-10N.toml").read_text().replace("stiffness_n_per_m = 1000.0\n", ""))
    elif case == "wrong columns":
        scen, traj = scenarios / "chewing-replay.toml", _bad_trajectory(session, lambda t: t.rename(columns={"z_mm": "z"}))
    elif case == "nan":
        def poke(t):
            t.loc[40, "ry_deg"] = np.nan
            return t
        scen, traj = scenarios / "chewing-replay.toml", _bad_trajectory(session, poke)
    elif case == "unreachable":
        def sink(t):
            t["z_mm"] -= 80.0
            return t
        scen, traj = scenarios / "chewing-replay.toml", _bad_trajectory(session, sink)
    elif case == "no workspace":
        (session / "workspace.csv").unlink()
        scen, traj = scenarios / "chewing-replay.toml", session / "jaw_pose.parquet"
    elif case == "no motion":
        scen = scenarios / "chewing-replay.toml"
    elif case == "no file":
        scen, traj = scenarios / "chewing-replay.toml", session / "absent.parquet"
    out = tmp_path / "run"
    out.mkdir()
    (out / "metrics.json").write_text("earlier results\n")
    args = [scen, "--out", out] + (["--trajectory", traj] if traj is not None else [])
    assert run_cli(*args) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and expected in err, err
    assert sorted(p.name for p in out.iterdir()) == ["metrics.json"]  # nothing new, nothing half-written
    assert (out / "metrics.json").read_text() == "earlier results\n"


def test_a_shipped_scenario_by_name_and_the_surface_as_an_option(tmp_path, session):
    out = tmp_path / "run"
    # --surface as a height about home (mm): 1 mm above home instead of the workspace beside it
    assert run_cli("chewing-replay", "--trajectory", session / "jaw_pose.parquet", "--surface", "1.0",
                   "--out", out) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["scenario"] == "chewing-replay" and metrics["surface_z_m"] == pytest.approx(0.101, abs=1e-12)
    # --surface as a workspace table somewhere else: its max z
    other = tmp_path / "elsewhere.csv"
    write_workspace_csv(other, workspace_to_frame(np.zeros(6), np.array([0, 0, 0.0005, 0, 0, 0])))
    assert run_cli("chewing-replay", "--trajectory", session / "jaw_pose.parquet", "--surface", other,
                   "--out", out) == 0
    assert json.loads((out / "metrics.json").read_text())["surface_z_m"] == pytest.approx(0.1005, abs=1e-12)


@pytest.mark.parametrize("case, expected", [
    ("misspelt name", "did you mean 'fuzzy-10N'"),
    ("out is a file", "is a file, not a folder"),
    ("out under a file", "is a file, not a folder"),
    ("control typo", "unknown key 'safety.max_contact_forse_n' (did you mean 'safety.max_contact_force_n'?)"),
])
def test_bad_names_and_outputs_fail_before_the_simulation(tmp_path, data_dir, capsys, monkeypatch, case, expected):
    import replay.simulate

    def no_simulation(*a, **k):
        raise AssertionError("the simulation ran before the input was checked")

    monkeypatch.setattr("pipeline.replay_run.simulate", no_simulation)
    scen, out = "fuzzy-10N", tmp_path / "run"
    if case == "misspelt name":
        scen = "fuzy-10N"
    elif case == "out is a file":
        out.write_text("mine\n")
    elif case == "out under a file":
        (tmp_path / "f").write_text("mine\n")
        out = tmp_path / "f" / "run"
    elif case == "control typo":
        control = tmp_path / "control.toml"
        control.write_text((data_dir / "control.toml").read_text().replace("max_contact_force_n", "max_contact_forse_n"))
        scen = tmp_path / "s.toml"
        scen.write_text((data_dir / "scenarios" / "fuzzy-10N.toml").read_text().replace(
            'control = "fuzzy"', f'control = "fuzzy"\ncontrol_file = "{control}"'))
    assert run_cli(scen, "--out", out) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and expected in err, err
    assert replay.simulate.simulate is not no_simulation


def test_a_run_that_misses_its_reference_says_so_on_stderr_and_in_the_metrics(tmp_path, data_dir, capsys):
    text = (data_dir / "scenarios" / "impedance-10N.toml").read_text().replace("duration_s = 30.0", "duration_s = 3.0")
    scen = tmp_path / "s.toml"
    scen.write_text(text)
    assert run_cli(scen, "--out", tmp_path / "run") == 0
    err = capsys.readouterr().err
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert metrics["reached"] is False and "pure impedance" in metrics["not_reached_reason"]
    assert "reached: false" in err and "pure impedance" in err


def test_a_users_file_in_out_is_kept_unless_overwrite(tmp_path, capsys):
    """The refusal names --overwrite, and `jawlab replay` takes it (it said so before it had it)."""
    out = tmp_path / "run"
    out.mkdir()
    (out / "metrics.json").write_text("mine\n")
    assert run_cli("fuzzy-10N", "--out", out) == 2
    err = capsys.readouterr().err
    assert "metrics.json" in err and "--overwrite" in err, err
    assert (out / "metrics.json").read_text() == "mine\n"
    assert run_cli("fuzzy-10N", "--out", out, "--overwrite") == 0
    assert json.loads((out / "metrics.json").read_text())["scenario"] == "fuzzy-10N"
