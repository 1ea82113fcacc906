"""The robot description: a 6-UPS Stewart robot read from TOML and validated.

`load_robot(path)` reads a file like `data/robot.toml` (its comments say what each key
means) into a `Robot` whose arrays are in SI units (m, kg, rad). Any missing or
non-physical value, and any key the reader does not know (with a suggestion), raises
`jawcore.errors.InputError` naming the file and the key.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from jawcore.paths import data_file
from jawcore.settings import Section, read_toml

#: The robot shipped with jawlab.
DEFAULT_ROBOT = data_file("robot.toml")


@dataclass(frozen=True)
class Robot:
    """A 6-UPS robot; leg i joins base joint i to platform joint i.

    Geometry (m): base_points (6, 3) U-joint centres in the base frame {B};
    platform_points (6, 3) S-joint centres in the platform frame {T}; home_position (3,)
    of {T} in {B} at home (unrotated). base_joint_axes (6, 3): the first (base-fixed)
    axis of each U-joint, horizontal and perpendicular to the leg at home, so the
    U-joint is far from its gimbal lock (leg along that axis) over the workspace.
    Joint neutral axes (6, 3): the leg direction at home, in {B} for the U-joints
    and in {T} for the S-joints; joint angles are measured from them.

    Masses (kg) and inertias (kg m^2): platform_mass, platform_com (3,) in {T},
    platform_inertia (3, 3) about the COM in {T} axes. Every leg has a cylinder
    (pivots with the U-joint; COM on the leg axis cylinder_com from the U-joint) and
    a piston (slides in the cylinder, turns with it; COM piston_com from the S-joint
    towards the base). Their inertias about their COM are (perpendicular, axial) pairs.

    Limits: stroke_min, stroke_max (m, U-to-S distance); leg_max_speed (m/s); base_joint_max_angle,
    platform_joint_max_angle (rad, cone half-angles about the neutral axes).
    gravity (3,) m/s^2 in {B}. characteristic_length (m) scales the rotational
    Jacobian columns for conditioning; max_condition_number flags near-singular poses.
    jaw_workspace_min/max (6,): the box [x, y, z, rx, ry, rz] (m, rad) about home
    the robot must cover (paper Table III).
    """

    name: str
    source: str
    base_radius: float
    platform_radius: float
    base_angles: np.ndarray
    platform_angles: np.ndarray
    base_points: np.ndarray
    platform_points: np.ndarray
    home_position: np.ndarray
    base_joint_axes: np.ndarray
    base_neutral_axes: np.ndarray
    platform_neutral_axes: np.ndarray
    platform_mass: float
    platform_com: np.ndarray
    platform_inertia: np.ndarray
    cylinder_mass: float
    cylinder_length: float
    cylinder_com: float
    cylinder_inertia: tuple[float, float]
    piston_mass: float
    piston_length: float
    piston_com: float
    piston_inertia: tuple[float, float]
    stroke_min: float
    stroke_max: float
    leg_max_speed: float
    base_joint_max_angle: float
    platform_joint_max_angle: float
    gravity: np.ndarray
    characteristic_length: float
    max_condition_number: float
    jaw_workspace_min: np.ndarray
    jaw_workspace_max: np.ndarray

    @property
    def home_leg_lengths(self) -> np.ndarray:
        """(6,) leg lengths at the home pose, m."""
        return np.linalg.norm(self.home_position + self.platform_points - self.base_points, axis=1)


def joint_circle(radius: float, angles: np.ndarray) -> np.ndarray:
    """(6, 3) points on a circle of `radius` (m) in the z = 0 plane at `angles` (rad) from x."""
    return np.stack([radius * np.cos(angles), radius * np.sin(angles), np.zeros_like(angles)], axis=1)


def _matrix(sec: Section, key: str, rows: int, cols: int) -> np.ndarray:
    """A rows x cols table of finite numbers (a list of lists) from `sec`."""
    value = sec.raw(key)
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise sec.fail(key, f"must be {rows} rows of {cols} numbers") from None
    if arr.shape != (rows, cols) or not np.all(np.isfinite(arr)):
        raise sec.fail(key, f"must be {rows} rows of {cols} finite numbers, got shape {arr.shape}")
    return arr


def _check_angles(sec: Section, key: str, angles_deg: np.ndarray) -> None:
    wrapped = np.sort(np.mod(angles_deg, 360.0))
    gaps = np.diff(np.r_[wrapped, wrapped[0] + 360.0])
    if np.min(gaps) < 1e-6:
        raise sec.fail(key, "two joints at the same angle")


def _check_inertia_pair(sec: Section, key: str) -> tuple[float, float]:
    perp, axial = sec.numbers(key, 2)
    if perp < 0 or axial < 0:
        raise sec.fail(key, f"inertia must not be negative, got [{perp:g}, {axial:g}]")
    if axial > 2 * perp + 1e-15:  # triangle inequality of a body of revolution: I_axial <= 2 I_perp
        raise sec.fail(key, f"axial inertia {axial:g} exceeds twice the perpendicular one {perp:g}: no real body has it")
    return float(perp), float(axial)


def _horizontal_normals(directions: np.ndarray) -> np.ndarray:
    """(6, 3) unit horizontal vectors perpendicular to each leg direction."""
    u = np.cross(np.array([0.0, 0.0, 1.0]), directions)
    return u / np.linalg.norm(u, axis=1, keepdims=True)


def load_robot(path: str | Path | None = None) -> Robot:
    """Read and validate a robot TOML file (default: data/robot.toml) into a `Robot`.

    Raises InputError (one line: file, key, problem) for an unreadable file, a missing
    value, a wrong shape, or a non-physical value (non-positive radius or length,
    negative mass or inertia, inertia violating the triangle inequality, stroke limits
    that exclude the home pose, joint limits outside (0, 90] degrees, a singular home pose).
    """
    path = Path(path) if path is not None else DEFAULT_ROBOT
    doc = Section(path, read_toml(path, "robot TOML file"))
    name = doc.string("name") if doc.has("name") else path.stem
    base, platform, leg = doc.section("base"), doc.section("platform"), doc.section("leg")
    base_radius = base.number("radius_m", low=0.0, low_open=True)
    platform_radius = platform.number("radius_m", low=0.0, low_open=True)
    base_deg = np.array(base.numbers("joint_angles_deg", 6))
    platform_deg = np.array(platform.numbers("joint_angles_deg", 6))
    _check_angles(base, "joint_angles_deg", base_deg)
    _check_angles(platform, "joint_angles_deg", platform_deg)
    home_height = platform.number("home_height_m", low=0.0, low_open=True)

    platform_mass = platform.number("mass_kg", low=0.0, low_open=True)
    platform_com = np.array(platform.numbers("com_m", 3))
    platform_inertia = _matrix(platform, "inertia_kg_m2", 3, 3)
    if not np.allclose(platform_inertia, platform_inertia.T, rtol=0, atol=1e-12 * np.abs(platform_inertia).max()):
        raise platform.fail("inertia_kg_m2", "must be symmetric")
    principal = np.linalg.eigvalsh(platform_inertia)
    if principal[0] <= 0:
        raise platform.fail("inertia_kg_m2", f"must be positive definite (principal moments {principal})")
    if 2 * principal.max() > principal.sum() * (1 + 1e-9):
        raise platform.fail("inertia_kg_m2", "principal moments violate the triangle inequality: no real body has them")

    cyl, pis = leg.section("cylinder"), leg.section("piston")
    cyl_mass = cyl.number("mass_kg", low=0.0)
    cyl_length = cyl.number("length_m", low=0.0, low_open=True)
    cyl_com = cyl.number("com_from_base_joint_m", low=0.0, high=cyl_length)
    cyl_inertia = _check_inertia_pair(cyl, "inertia_kg_m2")
    pis_mass = pis.number("mass_kg", low=0.0)
    pis_length = pis.number("length_m", low=0.0, low_open=True)
    pis_com = pis.number("com_from_platform_joint_m", low=0.0, high=pis_length)
    pis_inertia = _check_inertia_pair(pis, "inertia_kg_m2")

    stroke_min = leg.number("stroke_min_m", low=0.0, low_open=True)
    stroke_max = leg.number("stroke_max_m", low=stroke_min, low_open=True)
    leg_max_speed = leg.number("max_speed_m_s", low=0.0, low_open=True)
    base_max = base.number("joint_max_angle_deg", low=0.0, high=90.0, low_open=True)
    platform_max = platform.number("joint_max_angle_deg", low=0.0, high=90.0, low_open=True)
    gravity = np.array(doc.section("environment").numbers("gravity_m_s2", 3))
    cond_sec = doc.section("conditioning")
    char_length = cond_sec.number("characteristic_length_m", low=0.0, low_open=True)
    max_cond = cond_sec.number("max_condition_number", low=1.0, low_open=True)
    ws = doc.section("jaw_workspace")
    ws_min = np.array(ws.numbers("min", 6))
    ws_max = np.array(ws.numbers("max", 6))
    doc.finish()
    if np.any(ws_min > ws_max):
        raise ws.fail("min", "must not exceed max")

    base_points = joint_circle(base_radius, np.deg2rad(base_deg))
    platform_points = joint_circle(platform_radius, np.deg2rad(platform_deg))
    home = np.array([0.0, 0.0, home_height])
    legs = home + platform_points - base_points
    home_lengths = np.linalg.norm(legs, axis=1)
    bad = np.flatnonzero((home_lengths < stroke_min) | (home_lengths > stroke_max))
    if bad.size:
        raise leg.fail("stroke_min_m", f"home leg length {home_lengths[bad[0]]:.4f} m of leg {bad[0] + 1} is outside "
                             f"the stroke {stroke_min:g}-{stroke_max:g} m")
    if stroke_min < pis_com or stroke_min < cyl_com:
        raise leg.fail("stroke_min_m", "is shorter than the COM distances of cylinder or piston")
    directions = legs / home_lengths[:, None]
    if np.min(directions[:, 2]) < 1e-3:
        raise platform.fail("home_height_m", "a leg is horizontal at home: the U-joint axes are undefined")
    # A singular home pose means the geometry cannot hold the platform at all.
    jac = np.hstack([directions, np.cross(platform_points, directions) / char_length])
    cond = np.linalg.cond(jac)
    if not np.isfinite(cond) or cond > max_cond:
        raise base.fail("radius_m", f"the home pose is singular or badly conditioned (condition number {cond:.3g}, "
                                      f"limit {max_cond:g}); check radii and joint angles")

    return Robot(
        name=name, source=str(path),
        base_radius=base_radius, platform_radius=platform_radius,
        base_angles=np.deg2rad(base_deg), platform_angles=np.deg2rad(platform_deg),
        base_points=base_points, platform_points=platform_points, home_position=home,
        base_joint_axes=_horizontal_normals(directions),
        base_neutral_axes=directions, platform_neutral_axes=directions.copy(),
        platform_mass=platform_mass, platform_com=platform_com, platform_inertia=platform_inertia,
        cylinder_mass=cyl_mass, cylinder_length=cyl_length, cylinder_com=cyl_com, cylinder_inertia=cyl_inertia,
        piston_mass=pis_mass, piston_length=pis_length, piston_com=pis_com, piston_inertia=pis_inertia,
        stroke_min=stroke_min, stroke_max=stroke_max, leg_max_speed=leg_max_speed,
        base_joint_max_angle=math.radians(base_max), platform_joint_max_angle=math.radians(platform_max),
        gravity=gravity, characteristic_length=char_length, max_condition_number=max_cond,
        jaw_workspace_min=_workspace_si(ws_min), jaw_workspace_max=_workspace_si(ws_max),
    )


def _workspace_si(box: np.ndarray) -> np.ndarray:
    """[x, y, z] mm and [rx, ry, rz] deg to m and rad."""
    return np.r_[box[:3] * 1e-3, np.deg2rad(box[3:])]
