"""The robot in Rerun: base, moving platform and legs in 3D, the contact surface; leg lengths
and forces, reference / modified reference / actual z, reference and contact force over
simulated time.

Entities (under `root`, default "/"; all in the base frame {B}, z up):
  robot                          view coordinates (static)
  robot/base                     LineStrips3D + Points3D (static): the base joint circle
  robot/platform                 Transform3D per step: the platform frame {T} in {B}
  robot/platform/body            LineStrips3D + Points3D (static, {T} coordinates)
  robot/legs                     LineStrips3D per step: U-joint to S-joint, coloured by force
  robot/contact_surface          Boxes3D (static): the environment's surface z = z_e
  robot/leg_force_key            Points3D (static): the legs' colours and the forces they stand for
  robot/metrics                  TextDocument (static): the run's metrics, when given
  robot/leg_lengths              Scalars (N, 6) mm
  robot/leg_forces               Scalars (N, 6) N
  robot/z                        Scalars (N, 3) mm: reference, modified reference, actual
  robot/force                    Scalars (N, 2) N: reference, contact
  robot/gain                     Scalars (N,): the fuzzy-tuned impedance filter gain G

The 3D entities are sampled at most every `display_dt` seconds of simulated time (the
viewer need not draw every 0.5 ms step); the time series keep every step.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rerun as rr

from replay.kinematics import euler_to_matrix, euler_to_quaternion

from .blueprint import ROBOT_METRICS, quiet_corner, replay_blueprint
from .capture import entity
from .common import diverging_colors, log_colour_key, log_series_style, palette, rgb, send_scalars, sim_indexes
from .recording import TIME, recording

Z_COLORS = ((150, 150, 150), (80, 160, 255), (255, 140, 40))
FORCE_COLORS = ((150, 150, 150), (230, 60, 50))
DISPLAY_DT = 0.002


@dataclass
class RobotRun:
    """What one closed-loop run produced, in SI units (the logging converts to mm).

    time_s (N,); pose (N, 6) actual platform pose [x y z rx ry rz] in {B};
    reference_z, modified_z (N,) m: the reference and the impedance filter's modified reference;
    leg_lengths, leg_forces (N, 6) m and N; force, force_ref (N,) N: contact and reference force;
    contact_z: the environment's surface height z_e (m), None when there is no contact surface;
    contact_point: (3,) the platform's contact point in {T} (m); gain: (N,) the fuzzy-tuned filter gain.
    """

    time_s: np.ndarray
    pose: np.ndarray
    reference_z: np.ndarray
    modified_z: np.ndarray
    leg_lengths: np.ndarray
    leg_forces: np.ndarray
    force: np.ndarray
    force_ref: np.ndarray
    contact_z: float | None = None
    contact_point: np.ndarray | None = None
    gain: np.ndarray | None = None


def robot_run(result, surface=None) -> RobotRun:
    """A RobotRun from a closed-loop run (replay.simulate.RunResult) and its contact surface
    (replay.contact.Surface, or None)."""
    return RobotRun(
        time_s=result.time, pose=result.pose, reference_z=result.pose_ref[:, 2], modified_z=result.pose_mod[:, 2],
        leg_lengths=result.leg_lengths, leg_forces=result.leg_forces, force=result.force, force_ref=result.force_ref,
        contact_z=None if surface is None else float(surface.z),
        contact_point=None if surface is None else np.asarray(surface.point, dtype=float),
        gain=getattr(result, "gain", None),
    )


def _closed(points: np.ndarray) -> np.ndarray:
    return np.vstack([points, points[:1]])


def log_robot_geometry(rec: rr.RecordingStream, base_points: np.ndarray, platform_points: np.ndarray,
                       root: str = "/") -> None:
    """The fixed geometry: the base joint circle in {B} and the platform's joints in {T}."""
    rec.log(entity(root, "robot"), rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    rec.log(entity(root, "robot/base"),
            rr.LineStrips3D([_closed(base_points)], colors=[rgb((160, 160, 170))], radii=[0.002]), static=True)
    rec.log(entity(root, "robot/base/joints"),
            rr.Points3D(base_points, colors=[rgb((160, 160, 170))], radii=[0.005]), static=True)
    rec.log(entity(root, "robot/platform/body"),
            rr.LineStrips3D([_closed(platform_points)], colors=[rgb((90, 200, 120))], radii=[0.002]), static=True)
    rec.log(entity(root, "robot/platform/body/joints"),
            rr.Points3D(platform_points, colors=[rgb((90, 200, 120))], radii=[0.004]), static=True)
    rec.log(entity(root, "robot/platform/axes"), rr.TransformAxes3D(0.04), static=True)


def log_robot_run(rec: rr.RecordingStream, run: RobotRun, base_points: np.ndarray, platform_points: np.ndarray,
                  root: str = "/", display_dt: float = DISPLAY_DT, capture_time_offset: float | None = None,
                  notes: str = "") -> None:
    """One run over simulated time (see the module docstring for the entities); `notes`: the
    run's metrics (markdown) at robot/metrics.

    With `capture_time_offset`, the rows are also placed on the capture's `time`
    timeline at sim_time + offset: the robot then plays in step with the chewing it
    replays (a jaw trajectory that starts at that capture time).
    """
    t = np.asarray(run.time_s, dtype=float)
    legs = [f"leg {k + 1}" for k in range(6)]

    def indexes(sel=slice(None)):
        idx = sim_indexes(t[sel])
        if capture_time_offset is not None:
            idx.append(rr.TimeColumn(TIME, duration=t[sel] + capture_time_offset))
        return idx

    log_robot_geometry(rec, base_points, platform_points, root)
    # 3D, thinned to the display rate.
    dt = float(np.median(np.diff(t))) if len(t) > 1 else display_dt
    stride = max(1, int(round(display_dt / dt))) if dt > 0 else 1
    sel = slice(None, None, stride)
    shown = indexes(sel)
    pose = np.asarray(run.pose, dtype=float)[sel]
    R = euler_to_matrix(pose[:, 3:])
    rec.send_columns(entity(root, "robot/platform"), indexes=shown,
                     columns=rr.Transform3D.columns(translation=pose[:, :3], quaternion=euler_to_quaternion(pose[:, 3:])))
    top = np.einsum("nij,kj->nki", R, platform_points) + pose[:, None, :3]
    n = len(pose)
    strips = np.stack([np.broadcast_to(base_points, top.shape), top], axis=2)  # (n, 6, 2, 3)
    forces = np.asarray(run.leg_forces, dtype=float)
    scale = float(np.nanmax(np.abs(forces))) if np.isfinite(forces).any() else 1.0
    rec.send_columns(entity(root, "robot/legs"), indexes=shown,
                     columns=rr.LineStrips3D.columns(
                         strips=strips.reshape(n * 6, 2, 3),
                         colors=diverging_colors(forces[sel], scale).reshape(n * 6, 4),
                         radii=np.full(n * 6, 0.003, np.float32),
                         labels=np.tile(legs, n).astype(object),
                     ).partition([6] * n))
    rec.log(entity(root, "robot/legs"), rr.LineStrips3D.from_fields(show_labels=False), static=True)
    if run.contact_z is not None:
        span = 3.0 * float(np.max(np.linalg.norm(platform_points[:, :2], axis=1)))
        rec.log(entity(root, "robot/contact_surface"),
                rr.Boxes3D(centers=[[0.0, 0.0, run.contact_z]], half_sizes=[[span / 2, span / 2, 0.0005]],
                           colors=[rgb((200, 120, 255), 70)], fill_mode="solid",
                           labels=["contact surface"]), static=True)
    if run.contact_point is not None:
        rec.log(entity(root, "robot/platform/contact_point"),
                rr.Points3D([run.contact_point], colors=[rgb((200, 120, 255))], radii=[0.004],
                            labels=["contact point"]), static=True)
    # the legs' colour key, beside the base on its +y side (right of the default view), bottom to top
    reach = 1.5 * float(np.max(np.linalg.norm(np.asarray(base_points)[:, :2], axis=1)))
    log_colour_key(rec, entity(root, "robot/leg_force_key"), (0.3 * reach, reach, 0.0), (0.0, 0.0, 0.025), scale,
                   "N", "pulling", "pushing", 0.004)
    # Time series: every step.
    every_step = indexes()
    for path, values, names, colors in robot_series(run):
        log_series_style(rec, entity(root, path), names, colors)
        send_scalars(rec, entity(root, path), every_step, values)
    if notes:
        rec.log(entity(root, ROBOT_METRICS), rr.TextDocument(notes, media_type=rr.MediaType.MARKDOWN), static=True)


def robot_series(run: RobotRun) -> list[tuple[str, np.ndarray, list[str], Sequence]]:
    """The run's time series as logged: (entity, values (N, k) in mm or N, line names, colours)."""
    legs = [f"leg {k + 1}" for k in range(6)]
    series = [
        ("robot/leg_lengths", np.asarray(run.leg_lengths) * 1e3, legs, palette(6)),
        ("robot/leg_forces", np.asarray(run.leg_forces, dtype=float), legs, palette(6)),
        ("robot/z", np.column_stack([run.reference_z, run.modified_z, run.pose[:, 2]]) * 1e3,
         ["reference z", "modified reference z", "actual z"], Z_COLORS),
        ("robot/force", np.column_stack([run.force_ref, run.force]), ["reference force", "contact force"],
         FORCE_COLORS),
    ]
    if run.gain is not None:
        series.append(("robot/gain", run.gain, ["filter gain G"], [(120, 200, 120)]))
    return series


def robot_legend_corners(run: RobotRun) -> dict[str, str]:
    """Each series' legend corner where it hides the fewest samples (blueprint.quiet_corner)."""
    return {path: quiet_corner(run.time_s, values) for path, values, _, _ in robot_series(run)}


def write_replay_recording(path, run: RobotRun, base_points: np.ndarray, platform_points: np.ndarray,
                           name: str = "", notes: str = ""):
    """replay.rrd for one run, complete or absent (see recording.py); `notes`: the run's metrics
    (markdown), shown beside the robot."""
    path = Path(path)
    with recording(path, replay_blueprint(robot_legend_corners(run)), name=f"jawlab replay {name}".strip()) as rec:
        log_robot_run(rec, run, base_points, platform_points, notes=notes)
    return path


def write_sweep_recording(path, table: dict, grid_columns: Sequence[str], figures: Sequence[str],
                          heatmaps: Sequence[Path], name: str = "") -> Path:
    """sweep.rrd: each run's grid values and figures as scalars over a `run` index (fuzzy and pure
    impedance as two series), and the heatmap PNGs; complete or absent (recording.py)."""
    path = Path(path)
    controls = sorted(set(table["control"].tolist()))
    with recording(path, None, name=f"jawlab sweep {name}".strip()) as rec:
        for control in controls:
            mine = table["control"] == control
            index = [rr.TimeColumn("run", sequence=np.arange(int(mine.sum())))]
            for column in list(grid_columns) + list(figures):
                values = np.nan_to_num(np.asarray(table[column][mine], dtype=np.float64), nan=0.0)
                send_scalars(rec, f"sweep/{control}/{column}", index, values)
        for png in heatmaps:
            rec.log(f"sweep/heatmaps/{Path(png).stem}", rr.EncodedImage(path=png), static=True)
    return path
