"""`jawlab robot [--robot FILE]`: the robot's geometry, home leg lengths, and whether it
covers the jaw workspace of the paper's Table III (all 64 corners of the 6-D box and its
12 faces sampled on a grid), as platform poses about the home pose.

Table III's rotation about y is in the paper's sign (opening = -14 deg); jawlab's frame
opens the mouth with +ry (DESIGN.md Conventions), so the box is checked both ways.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from replay.dynamics import inverse_dynamics
from replay.kinematics import condition_number, pose_to_matrix
from replay.limits import LIMITS, check_limits
from replay.robot import Robot, load_robot

from .paths import DATA_DIR
from .tables import DOF



def box_corners(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(64, 6) corners of the box [lo, hi] in 6-D."""
    return np.array(list(itertools.product(*zip(lo, hi))), dtype=float)


def box_face_samples(lo: np.ndarray, hi: np.ndarray, per_dof: int = 5) -> np.ndarray:
    """(12 * per_dof^5, 6) points on the 12 faces of the 6-D box: one DOF at its min or
    max, the other five on a grid of per_dof values each."""
    grids = [np.linspace(a, b, per_dof) for a, b in zip(lo, hi)]
    out = []
    for dof in range(6):
        others = [grids[j] for j in range(6) if j != dof]
        mesh = np.array(list(itertools.product(*others)))
        for value in (lo[dof], hi[dof]):
            out.append(np.insert(mesh, dof, value, axis=1))
    return np.vstack(out)


@dataclass(frozen=True)
class Coverage:
    """How a box of jaw poses (about home) sits in the robot's limits.

    covered: every sample within stroke and joint limits and below the condition limit;
    n_samples; length_range (min, max) m; margins: worst margin per limit of LIMITS
    (m or rad, negative = violated) with the offending pose offset (6,) and leg;
    worst_condition and its pose offset.
    """

    covered: bool
    n_samples: int
    length_range: tuple[float, float]
    margins: dict[str, tuple[float, np.ndarray, int]]
    worst_condition: tuple[float, np.ndarray]
    violations: int


def workspace_coverage(robot: Robot, lo: np.ndarray, hi: np.ndarray, per_dof: int = 5) -> Coverage:
    """Check the box [lo, hi] of pose offsets (m, rad) about the home pose: corners and faces."""
    offsets = np.vstack([box_corners(lo, hi), box_face_samples(lo, hi, per_dof)])
    poses = offsets + np.r_[robot.home_position, 0, 0, 0]
    p, R = pose_to_matrix(poses)
    check = check_limits(robot, p, R, source="workspace box")
    cond = condition_number(robot, p, R)
    margins = {}
    for k, name in enumerate(LIMITS):
        m = check.margins[..., k]
        s, leg = np.unravel_index(np.argmin(m), m.shape)
        margins[name] = (float(m[s, leg]), offsets[s], int(leg))
    worst = int(np.argmax(cond))
    return Coverage(
        covered=check.ok and bool(np.all(cond <= robot.max_condition_number)),
        n_samples=len(poses), length_range=(float(check.lengths.min()), float(check.lengths.max())),
        margins=margins, worst_condition=(float(cond[worst]), offsets[worst]),
        violations=len(check.violations()),
    )


def _pose_text(offset: np.ndarray) -> str:
    return ("x {:+.1f} y {:+.1f} z {:+.1f} mm, rx {:+.2f} ry {:+.2f} rz {:+.2f} deg"
            .format(*(offset[:3] * 1e3), *np.degrees(offset[3:])))


def _angles(rad: np.ndarray) -> str:
    return ", ".join(f"{d:g}" for d in np.round(np.degrees(rad), 6))


def _box_text(lo: np.ndarray, hi: np.ndarray) -> str:
    parts = []
    for i, name in enumerate(DOF):
        scale, unit = (1e3, "mm") if i < 3 else (np.degrees(1.0), "deg")
        parts.append(f"{name} {lo[i] * scale:+g}..{hi[i] * scale:+g} {unit}")
    return ", ".join(parts)


def coverage_text(robot: Robot, label: str, lo: np.ndarray, hi: np.ndarray) -> str:
    cov = workspace_coverage(robot, lo, hi)
    lines = [f"  {label}: {_box_text(lo, hi)}",
             f"    {cov.n_samples} poses (64 corners + 12 faces on a 5^5 grid): "
             + ("COVERED" if cov.covered else f"NOT COVERED ({cov.violations} limit violations)"),
             f"    leg lengths {cov.length_range[0] * 1e3:.1f}-{cov.length_range[1] * 1e3:.1f} mm "
             f"(stroke {robot.stroke_min * 1e3:.1f}-{robot.stroke_max * 1e3:.1f} mm)"]
    smin, smax = cov.margins["stroke_min"], cov.margins["stroke_max"]
    stroke, which = (smin, "minimum") if smin[0] <= smax[0] else (smax, "maximum")
    lines.append(f"    worst stroke margin {stroke[0] * 1e3:.2f} mm (leg {stroke[2] + 1} to the stroke {which}, "
                 f"at {_pose_text(stroke[1])})")
    for name, label_j, limit in [("base_joint", "U-joint", robot.base_joint_max_angle),
                                 ("platform_joint", "S-joint", robot.platform_joint_max_angle)]:
        m = cov.margins[name]
        lines.append(f"    worst {label_j} angle {np.degrees(limit - m[0]):.1f} of {np.degrees(limit):.0f} deg "
                     f"(margin {np.degrees(m[0]):.1f} deg, leg {m[2] + 1}, at {_pose_text(m[1])})")
    c, at = cov.worst_condition
    lines.append(f"    worst condition number {c:.2f} (limit {robot.max_condition_number:g}, at {_pose_text(at)})")
    return "\n".join(lines)


def robot_report(robot: Robot) -> str:
    """The report `jawlab robot` prints, as text."""
    home_lengths = robot.home_leg_lengths
    home_R = np.eye(3)[None]
    static = inverse_dynamics(robot, robot.home_position, home_R, np.zeros(6), np.zeros(6))[0]
    cond_home = condition_number(robot, robot.home_position, home_R)[0]
    com = robot.platform_com * 1e3
    lengths = (f"{home_lengths[0] * 1e3:.2f} mm (all six)" if np.ptp(home_lengths) < 1e-9
               else ", ".join(f"{v * 1e3:.2f}" for v in home_lengths) + " mm")
    lines = [
        f"robot: {robot.name} ({robot.source})",
        "geometry",
        f"  base U-joints     radius {robot.base_radius * 1e3:.1f} mm at {_angles(robot.base_angles)} deg",
        f"  platform S-joints radius {robot.platform_radius * 1e3:.1f} mm at {_angles(robot.platform_angles)} deg",
        f"  home height {robot.home_position[2] * 1e3:.1f} mm; home leg lengths {lengths}",
        f"  stroke {robot.stroke_min * 1e3:.1f}-{robot.stroke_max * 1e3:.1f} mm; joint cones: "
        f"U {np.degrees(robot.base_joint_max_angle):g} deg, S {np.degrees(robot.platform_joint_max_angle):g} deg",
        f"  platform {robot.platform_mass:.3f} kg, COM ({com[0]:.1f}, {com[1]:.1f}, {com[2]:.1f}) mm; "
        f"each leg: cylinder {robot.cylinder_mass:.3f} kg + piston {robot.piston_mass:.3f} kg",
        "  static leg forces at home: " + ", ".join(f"{f:.3f}" for f in static) + " N",
        f"  condition number at home {cond_home:.2f} (rotational columns / {robot.characteristic_length * 1e3:.0f} mm; "
        f"flagged above {robot.max_condition_number:g})",
        "jaw workspace (paper Table III) about the home pose",
    ]
    lo, hi = robot.jaw_workspace_min, robot.jaw_workspace_max
    lines.append(coverage_text(robot, "as printed (paper's signs)", lo, hi))
    flip_lo, flip_hi = lo.copy(), hi.copy()
    flip_lo[4], flip_hi[4] = -hi[4], -lo[4]
    lines.append(coverage_text(robot, "ry flipped (jawlab's frame)", flip_lo, flip_hi))
    return "\n".join(lines)


def run(args) -> int:
    """`jawlab robot`: print the report for --robot (default data/robot.toml)."""
    robot = load_robot(args.robot if args.robot is not None else DATA_DIR / "robot.toml")
    print(robot_report(robot))
    return 0
