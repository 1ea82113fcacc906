"""One recording from several: demo.rrd holds each session's process.rrd under its own root,
the robot's replay of the chewing, and the pooled workspace table.

A session is copied chunk by chunk from its process.rrd (rerun.chunk, entity paths
prefixed), so demo.rrd shows exactly what `jawlab process` recorded, without logging
it again. The robot is logged from the replay's table (replay.parquet) so that it also
sits on the capture's `time` timeline, in step with the chewing it replays.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import rerun as rr
import rerun.chunk as rrc
from scipy.spatial.transform import Rotation

from . import blueprint as bp
from .capture import entity
from .recording import recording
from .reconstruction import log_text
from .robot import RobotRun, log_robot_run


@dataclass
class CopiedSession:
    """What the blueprint needs to know of a copied session: its root, cameras and a 3D eye."""

    label: str
    root: str
    cameras: list[str]
    eye: bp.Eye | None


def _first_row(chunk, component: str):
    batch = chunk.to_record_batch()
    if component not in batch.schema.names:
        return None
    for value in batch.column(component).to_pylist():
        if value:
            return value
    return None


def copy_recording(rec: rr.RecordingStream, source: str | os.PathLike, root: str, label: str) -> CopiedSession:
    """Re-emit every chunk of `source`'s recording under `root` (its properties excepted)."""
    cameras: list[str] = []
    skull = markers = None
    chunks = []
    for chunk in rrc.RrdReader(str(source)).stream():
        path = chunk.entity_path
        if path.startswith("/__properties"):
            continue
        parts = path.strip("/").split("/")
        if len(parts) == 3 and parts[:2] == ["world", "cameras"] and parts[2] not in cameras:
            cameras.append(parts[2])
        if path == "/world/skull" and not chunk.is_static and skull is None:
            skull = (_first_row(chunk, "Transform3D:quaternion"), _first_row(chunk, "Transform3D:translation"))
        if path == "/world/markers" and not chunk.is_static and markers is None:
            markers = _first_row(chunk, "Points3D:positions")
        chunks.append(chunk.with_entity_path(entity(root, path)))
    rec.send_chunks(chunks)
    eye = None
    if skull is not None and skull[0] is not None and markers:
        R = Rotation.from_quat(np.reshape(skull[0][0], 4)).as_matrix()  # xyzw
        eye = bp.eye_on_head(R[None], np.reshape(skull[1][0], (1, 3)), np.mean(np.asarray(markers), axis=0))
    return CopiedSession(label, root, cameras, eye)


def robot_run_from_table(table: pd.DataFrame, contact_z: float | None = None,
                         contact_point: np.ndarray | None = None) -> RobotRun:
    """A RobotRun from replay.parquet's columns (DESIGN.md): time_s, the actual, reference and
    modified-reference platform poses, leg lengths and forces, force_n, force_ref_n."""
    def cols(*names):
        missing = [n for n in names if n not in table.columns]
        if missing:
            raise KeyError(f"replay table lacks columns {missing}")
        return table[list(names)].to_numpy(dtype=float)

    pose = _pose_columns(table, "")
    ref = _pose_columns(table, "ref")
    mod = _pose_columns(table, "mod")
    leg_lengths = cols(*[c for c in table.columns if c.startswith("leg_length")][:6])
    leg_forces = cols(*[c for c in table.columns if c.startswith("leg_force")][:6])
    scale_len = 1e-3 if any(c.endswith("_mm") for c in table.columns if c.startswith("leg_length")) else 1.0
    gain = table["gain"].to_numpy(float) if "gain" in table.columns else None
    return RobotRun(table["time_s"].to_numpy(float), pose, ref[:, 2], mod[:, 2], leg_lengths * scale_len,
                    leg_forces, table["force_n"].to_numpy(float), table["force_ref_n"].to_numpy(float),
                    contact_z, contact_point, gain)


def _pose_columns(table: pd.DataFrame, kind: str) -> np.ndarray:
    """(N, 6) SI pose from columns named like x_m / ref_x_m / x_mm / rx_rad / rx_deg (any of these)."""
    out = np.empty((len(table), 6))
    for k, axis in enumerate(("x", "y", "z", "rx", "ry", "rz")):
        names = [f"{kind}_{axis}" if kind else axis, f"{axis}_{kind}" if kind else axis]
        found = None
        for base in names:
            for unit, scale in (("_m", 1.0), ("_mm", 1e-3), ("_rad", 1.0), ("_deg", np.pi / 180)):
                if base + unit in table.columns:
                    found = table[base + unit].to_numpy(float) * scale
                    break
            if found is not None:
                break
        if found is None:
            raise KeyError(f"replay table has no {kind or 'actual'} {axis} column")
        out[:, k] = found
    return out


def write_demo_recording(path: str | os.PathLike, sessions: Sequence[tuple[str, Path]], run: RobotRun | None,
                         base_points: np.ndarray | None, platform_points: np.ndarray | None,
                         workspace_text: str, capture_time_offset: float | None = None) -> Path:
    """demo.rrd: the sessions (label, process.rrd) under /subjects/<label>, the robot under /robot
    (on sim_time and, with `capture_time_offset`, on the capture's time), the pooled table."""
    path = Path(path)
    copied: list[CopiedSession] = []
    with recording(path, None, name="jawlab demo") as rec:
        for label, source in sessions:
            copied.append(copy_recording(rec, source, f"subjects/{label}", label))
        if run is not None:
            log_robot_run(rec, run, base_points, platform_points, "/", capture_time_offset=capture_time_offset)
        log_text(rec, "workspace/pooled", workspace_text)
        rec.send_blueprint(bp.demo_blueprint([(c.label, c.root, c.cameras, c.eye) for c in copied],
                                             robot_root="/", workspace_origin="/workspace/pooled"),
                           make_active=False, make_default=True)
    return path
