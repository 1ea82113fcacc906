"""Reconstruction in Rerun: skull and mandible frames carrying their bone meshes, the jaw's
six DOF (raw and filtered) over time, the workspace as a box and as a table.

Entities (under `root`):
  world/skull, world/mandible        Transform3D per frame with a pose: the body's anatomical frame in the world
  world/<body>/axes                  TransformAxes3D (static)
  world/<body>/mesh/<name>           Mesh3D (static, body coordinates): moves with the transform; its
                                     colour (albedo) over time says whether the body has a pose
  world/skull/workspace              Boxes3D (static): the reference point's range, skull frame
  world/skull/reference_path         LineStrips3D (static): the reference point's path, skull frame
  world/skull/reference_point        Points3D per frame: where the reference point is now
  jaw/translation/{raw,filtered}     Scalars (N, 3) mm: x, y, z
  jaw/rotation/{raw,filtered}        Scalars (N, 3) deg: rx, ry, rz
  workspace/table                    TextDocument (static, markdown)
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd
import rerun as rr
from scipy.spatial.transform import Rotation

from ..tables import pose_columns
from .capture import entity
from .common import BONE_COLOR, MANDIBLE_COLOR, RAW_ALPHA, capture_indexes, log_series_style, rgb, send_scalars
from .meshes import Mesh

DOF = pose_columns()
TRANSLATION, ROTATION = DOF[:3], DOF[3:]
AXIS_COLORS = ((220, 50, 50), (50, 170, 50), (50, 90, 220))


def pose_valid(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """(F,) True where a body has a pose (R (F, 3, 3) and t (F, 3) finite)."""
    return np.isfinite(rotation).all(axis=(1, 2)) & np.isfinite(translation).all(axis=1)


def log_body_pose(rec: rr.RecordingStream, body: str, rotation: np.ndarray, translation: np.ndarray,
                  frames: np.ndarray, time_s: np.ndarray, root: str = "/") -> None:
    """A body's pose per frame: R (F, 3, 3), t (F, 3) mapping body coordinates to the world.

    Frames with no pose (NaN) get no row: the body stays where it was last seen, and
    `log_meshes` (given the same validity) tints its meshes there, so the gap shows.
    """
    rotation = np.asarray(rotation, dtype=float)
    translation = np.asarray(translation, dtype=float)
    ok = pose_valid(rotation, translation)
    frames, time_s = np.asarray(frames)[ok], np.asarray(time_s)[ok]
    rec.send_columns(entity(root, "world", body), indexes=capture_indexes(frames, time_s),
                     columns=rr.Transform3D.columns(translation=translation[ok],
                                                    quaternion=Rotation.from_matrix(rotation[ok]).as_quat()))
    rec.log(entity(root, "world", body, "axes"), rr.TransformAxes3D(0.03), static=True)


LOST_COLOR = (255, 90, 90)
LOST_ALPHA = 110


def log_meshes(rec: rr.RecordingStream, body: str, meshes: Sequence[Mesh], root: str = "/",
               color: Sequence[int] = BONE_COLOR, valid: np.ndarray | None = None,
               frames: np.ndarray | None = None, time_s: np.ndarray | None = None) -> None:
    """A body's display meshes, static, in its own coordinates (they move with the body's transform).

    With `valid` (F,) and the frames' `frames` / `time_s`, the colour follows it: bone where
    the body has a pose, translucent red where it has none (drawn at its last pose). Only
    the frames where it changes get a row.
    """
    if valid is not None:  # the same colour rows for each of the body's meshes
        valid = np.asarray(valid, dtype=bool)
        change = np.flatnonzero(np.r_[True, valid[1:] != valid[:-1]])
        colors = np.array([rgb(color, 255) if valid[k] else rgb(LOST_COLOR, LOST_ALPHA) for k in change])
        indexes = capture_indexes(np.asarray(frames)[change], np.asarray(time_s)[change])
    for mesh in meshes:
        path = entity(root, "world", body, "mesh", mesh.name.removesuffix(".obj"))
        rec.log(path, rr.Mesh3D(vertex_positions=mesh.vertices.astype(np.float32),
                                triangle_indices=mesh.triangles.astype(np.uint32),
                                vertex_normals=mesh.vertex_normals().astype(np.float32)), static=True)
        if valid is None:
            rec.log(path, rr.Mesh3D.from_fields(albedo_factor=rgb(color, 255)), static=True)
        else:
            rec.send_columns(path, indexes=indexes, columns=rr.Mesh3D.columns(albedo_factor=colors))


def log_jaw_pose(rec: rr.RecordingStream, raw: pd.DataFrame | None, filtered: pd.DataFrame | None,
                 frames: np.ndarray | None = None, root: str = "/") -> None:
    """The jaw's six DOF as time series, raw and filtered (DataFrames of jaw_pose*.parquet)."""
    for kind, table in (("raw", raw), ("filtered", filtered)):
        if table is None:
            continue
        f = np.arange(len(table)) if frames is None else np.asarray(frames)
        indexes = capture_indexes(f, table["time_s"].to_numpy())
        alpha = RAW_ALPHA if kind == "raw" else 255
        width = 1.0 if kind == "raw" else 2.0
        for group, cols in (("translation", TRANSLATION), ("rotation", ROTATION)):
            path = entity(root, "jaw", group, kind)
            names = [f"{c.split('_')[0]} {kind}" for c in cols]
            log_series_style(rec, path, names, AXIS_COLORS, width, alpha)
            send_scalars(rec, path, indexes, table[list(cols)].to_numpy(dtype=float))


def log_reference_point(rec: rr.RecordingStream, reference_point: np.ndarray, jaw_pose: pd.DataFrame,
                        frames: np.ndarray | None = None, root: str = "/") -> None:
    """The reference point's path and current position in the skull frame (m), from the jaw pose (mm)."""
    offsets = jaw_pose[list(TRANSLATION)].to_numpy(dtype=float) * 1e-3
    path = np.asarray(reference_point, dtype=float) + offsets
    ok = np.isfinite(path).all(axis=1)
    rec.log(entity(root, "world/skull/reference_path"),
            rr.LineStrips3D([path[ok]], colors=[rgb(MANDIBLE_COLOR, 160)], radii=[0.0003]), static=True)
    f = np.arange(len(jaw_pose)) if frames is None else np.asarray(frames)
    counts = ok.astype(int)
    rec.send_columns(entity(root, "world/skull/reference_point"),
                     indexes=capture_indexes(f, jaw_pose["time_s"].to_numpy()),
                     columns=rr.Points3D.columns(positions=path[ok],
                                                 colors=np.tile(rgb(MANDIBLE_COLOR), (int(ok.sum()), 1)),
                                                 radii=np.full(int(ok.sum()), 0.0015, np.float32)).partition(counts))


def log_workspace(rec: rr.RecordingStream, workspace: pd.DataFrame, reference_point: np.ndarray | None = None,
                  title: str = "Workspace", root: str = "/") -> None:
    """The workspace (rows min, max; Table III columns): a box around the reference point's
    translation range in the skull frame (when `reference_point` is given, m) and a table."""
    lo = workspace.loc["min", list(DOF)].to_numpy(dtype=float)
    hi = workspace.loc["max", list(DOF)].to_numpy(dtype=float)
    if reference_point is not None and np.isfinite(lo[:3]).all() and np.isfinite(hi[:3]).all():
        centre = np.asarray(reference_point, dtype=float) + 0.5 * (lo[:3] + hi[:3]) * 1e-3
        rec.log(entity(root, "world/skull/workspace"),
                rr.Boxes3D(centers=[centre], half_sizes=[0.5 * (hi[:3] - lo[:3]) * 1e-3],
                           colors=[rgb((255, 220, 80), 255)], radii=[0.0003],
                           labels=["workspace"]), static=True)
    log_text(rec, "workspace/table", workspace_markdown(workspace, title), root)


def workspace_markdown(workspace: pd.DataFrame, title: str = "Workspace") -> str:
    """Table III's layout as markdown: one row per DOF, min and max."""
    lines = [f"## {title}", "", "| DOF | min | max |", "| --- | ---: | ---: |"]
    labels = {"x_mm": "x (mm)", "y_mm": "y (mm)", "z_mm": "z (mm)",
              "rx_deg": "rot x (deg)", "ry_deg": "rot y (deg)", "rz_deg": "rot z (deg)"}
    for col in DOF:
        lines.append(f"| {labels[col]} | {workspace.loc['min', col]:.1f} | {workspace.loc['max', col]:.1f} |")
    return "\n".join(lines) + "\n\n"


def log_text(rec: rr.RecordingStream, path: str, text: str, root: str = "/") -> None:
    """A static markdown note (settings used, warnings) at `path`; paths in a set being written
    named by their final ones (jawcore.atomic.final_text)."""
    from jawcore.atomic import final_text

    rec.log(entity(root, path), rr.TextDocument(final_text(text), media_type=rr.MediaType.MARKDOWN), static=True)
