"""The robot file: the default robot is DESIGN.md's, and bad files name the file and the problem."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from jawcore.errors import InputError
from replay.robot import DEFAULT_ROBOT, load_robot


def test_default_robot_is_the_design(data_dir):
    robot = load_robot(data_dir / "robot.toml")
    # DESIGN.md "Robot geometry", checked point by point from the stated radii and angles.
    for i, deg in enumerate([15, 105, 135, 225, 255, 345]):
        a = math.radians(deg)
        assert np.allclose(robot.base_points[i], [0.12 * math.cos(a), 0.12 * math.sin(a), 0.0], atol=1e-15)
    for i, deg in enumerate([45, 75, 165, 195, 285, 315]):
        a = math.radians(deg)
        assert np.allclose(robot.platform_points[i], [0.07 * math.cos(a), 0.07 * math.sin(a), 0.0], atol=1e-15)
    assert np.allclose(robot.home_position, [0, 0, 0.10])
    assert np.allclose(robot.home_leg_lengths, 0.1215, atol=1e-4)  # DESIGN.md: 0.1215 m
    assert robot.platform_mass == 0.5
    assert math.isclose(robot.cylinder_mass + robot.piston_mass, 0.08)
    assert 0.07 <= robot.stroke_min <= 0.079 and 0.148 <= robot.stroke_max <= 0.16
    assert np.allclose(robot.gravity, [0, 0, -9.81])
    # U-joint first axes are horizontal and perpendicular to the home legs.
    assert np.allclose(robot.base_joint_axes[:, 2], 0)
    assert np.allclose(np.einsum("ki,ki->k", robot.base_joint_axes, robot.base_neutral_axes), 0, atol=1e-15)
    assert DEFAULT_ROBOT == data_dir / "robot.toml"


def _variant(tmp_path: Path, old: str, new: str) -> Path:
    text = DEFAULT_ROBOT.read_text()
    assert re.search(old, text, flags=re.M), old
    path = tmp_path / "robot.toml"
    path.write_text(re.sub(old, new, text, count=1, flags=re.M))
    return path


@pytest.mark.parametrize("old, new, expected", [
    (r"^mass_kg = 0\.5 .*$", "", r"missing value 'platform\.mass_kg'"),
    (r"^stroke_max_m = .*$", "", r"missing value 'leg\.stroke_max_m'"),
    (r"^\[environment\]\ngravity_m_s2 = .*$", "[environment]", r"missing value 'environment\.gravity_m_s2'"),
    (r"^radius_m = 0\.12 ", "radius_m = 0.0 ", r"base\.radius_m: must be > 0"),
    (r"^mass_kg = 0\.5 ", "mass_kg = -0.5 ", r"platform\.mass_kg: must be > 0, got -0\.5"),
    (r"^mass_kg = 0\.05$", "mass_kg = -0.05", r"leg\.cylinder\.mass_kg: must be >= 0, got -0\.05"),
    (r"^inertia_kg_m2 = \[2\.0e-5, 5\.4e-7\]", "inertia_kg_m2 = [-2.0e-5, 5.4e-7]",
     r"leg\.piston\.inertia_kg_m2: inertia must not be negative"),
    (r"^inertia_kg_m2 = \[3\.5e-5, 2\.5e-6\]", "inertia_kg_m2 = [1e-6, 2.5e-6]",
     r"leg\.cylinder\.inertia_kg_m2: axial inertia .* no real body"),
    (r"\[0\.0, 0\.0, 1\.6e-3\]\]", "[0.0, 0.0, 5e-3]]", r"platform\.inertia_kg_m2: principal moments violate"),
    (r"\[0\.0, 9\.0e-4, 0\.0\],", "[1e-4, 9.0e-4, 0.0],", r"platform\.inertia_kg_m2: must be symmetric"),
    (r"^stroke_max_m = 0\.155", "stroke_max_m = 0.11", r"home leg length 0\.1215 m of leg 1 is outside the stroke"),
    (r"^stroke_max_m = 0\.155", "stroke_max_m = 0.07", r"leg\.stroke_max_m: must be > 0\.075"),
    (r"^joint_angles_deg = \[15, ", "joint_angles_deg = [105, ", r"base\.joint_angles_deg: two joints at the same angle"),
    (r"^joint_angles_deg = \[15, 105, 135, 225, 255, 345\]", "joint_angles_deg = [15, 105, 135]",
     r"base\.joint_angles_deg: must have 6 numbers, got 3"),
    (r"^home_height_m = 0\.10", 'home_height_m = "tall"', r"platform\.home_height_m: must be a finite number"),
    (r"^joint_max_angle_deg = 35\.0", "joint_max_angle_deg = 120.0", r"base\.joint_max_angle_deg: must be <= 90"),
    (r"^characteristic_length_m = 0\.07", "characteristic_length_m = 0", r"characteristic_length_m: must be > 0"),
    (r"^com_from_base_joint_m = 0\.04", "com_from_base_joint_m = 0.5", r"com_from_base_joint_m: must be <= 0\.09"),
])
def test_bad_robot_file_names_file_and_problem(tmp_path, old, new, expected):
    path = _variant(tmp_path, old, new)
    with pytest.raises(InputError) as info:
        load_robot(path)
    message = str(info.value)
    assert message.startswith(str(path)), message
    assert re.search(expected, message), message
    assert "\n" not in message


@pytest.mark.parametrize("old, new, expected", [
    (r"^joint_max_angle_deg = 35\.0", "joint_max_angel_deg = 35.0",
     r"missing value 'base\.joint_max_angle_deg' \(found 'base\.joint_max_angel_deg'"),
    (r"^joint_max_angle_deg = 35\.0", "joint_max_angle_deg = 35.0\njoint_max_angel_deg = 30.0",
     r"unknown key 'base\.joint_max_angel_deg' \(did you mean 'base\.joint_max_angle_deg'\?\)"),
    (r"^\[environment\]", "[extra]\nvalue = 1\n\n[environment]", r"unknown table 'extra'"),
    (r"^mass_kg = 0\.03$", "mass_kg = 0.03\nmas_kg = 0.03", r"unknown key 'leg\.piston\.mas_kg' \(did you mean 'leg\.piston\.mass_kg'\?\)"),
])
def test_a_misspelt_key_or_an_extra_table_is_an_error_with_a_suggestion(tmp_path, old, new, expected):
    # issue 11: read strictly, never a silent default
    path = _variant(tmp_path, old, new)
    with pytest.raises(InputError, match=expected) as info:
        load_robot(path)
    assert str(info.value).startswith(str(path))


def test_singular_geometry_is_refused(tmp_path):
    # All platform joints at the same angles as the base ones, radii equal: legs parallel and
    # vertical, the platform can turn about z freely (a classic architecture singularity).
    text = DEFAULT_ROBOT.read_text()
    text = text.replace("joint_angles_deg = [45, 75, 165, 195, 285, 315]", "joint_angles_deg = [15, 105, 135, 225, 255, 345]")
    text = text.replace("radius_m = 0.07 ", "radius_m = 0.12 ")
    path = tmp_path / "robot.toml"
    path.write_text(text)
    with pytest.raises(InputError, match=r"home pose is singular"):
        load_robot(path)


def test_unreadable_files(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        load_robot(tmp_path / "absent.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[base\nradius_m = ")
    with pytest.raises(InputError, match="not valid TOML"):
        load_robot(bad)


def test_jawlab_robot_reports_coverage(capsys):
    from pipeline.cli import main

    assert main(["robot"]) == 0
    out = capsys.readouterr().out
    assert "home leg lengths 121.45 mm" in out
    # DESIGN.md: the 64 corners need 0.079-0.148 m; the sampled faces lie between the corners.
    assert "leg lengths 78.9-148.0 mm" in out
    assert out.count("COVERED") == 2 and "NOT COVERED" not in out


def test_jawlab_robot_says_when_a_robot_does_not_cover(tmp_path, capsys):
    from pipeline.cli import main

    short = _variant(tmp_path, r"^stroke_max_m = 0\.155", "stroke_max_m = 0.145")
    assert main(["robot", "--robot", str(short)]) == 0
    out = capsys.readouterr().out
    assert "NOT COVERED" in out and "to the stroke maximum" in out
    missing = _variant(tmp_path, r"^mass_kg = 0\.5 .*$", "")
    assert main(["robot", "--robot", str(missing)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"jawlab robot: error: {missing}: missing value 'platform.mass_kg'"
