"""Reconstruction in Rerun: skull and mandible frames carrying their bone meshes, the jaw's
six DOF (raw and filtered) over time, the workspace as a box and as a table.

Entities (under `root`):
  world/skull, world/mandible        Transform3D per frame: the body's anatomical frame in the world
  world/<body>/axes                  TransformAxes3D (static)
  world/<body>/mesh/<name>           Mesh3D (static, body coordinates): moves with the transform
  world/skull/workspace              Boxes3D (static): the reference point's range, skull frame
  world/skull/reference_path         LineStrips3D (static): the reference point's path, skull frame
  world/skull/reference_point        Points3D per frame: where the reference point is now
  jaw/translation/{raw,filtered}     Scalars (N, 3) mm: x, y, z
  jaw/rotation/{raw,filtered}        Scalars (N, 3) deg: rx, ry, rz
  workspace/table                    TextDocument (static, markdown)
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import pandas as pd
import rerun as rr
from scipy.spatial.transform import Rotation

from .capture import entity
from .common import (BONE_COLOR, MANDIBLE_COLOR, RAW_ALPHA, SKULL_COLOR, capture_indexes,
                     log_series_style, rgb)
from .meshes import Mesh

TRANSLATION = ("x_mm", "y_mm", "z_mm")
ROTATION = ("rx_deg", "ry_deg", "rz_deg")
DOF = TRANSLATION + ROTATION
AXIS_COLORS = ((220, 50, 50), (50, 170, 50), (50, 90, 220))


def log_body_pose(rec: rr.RecordingStream, body: str, rotation: np.ndarray, translation: np.ndarray,
                  frames: np.ndarray, time_s: np.ndarray, root: str = "/") -> None:
    """A body's pose per frame: R (F, 3, 3), t (F, 3) mapping body coordinates to the world.

    A frame with no pose (NaN) collapses the body to a point (scale 0), so it
    vanishes instead of being drawn where it was last seen.
    """
    rotation = np.asarray(rotation, dtype=float)
    translation = np.asarray(translation, dtype=float)
    ok = np.isfinite(rotation).all(axis=(1, 2)) & np.isfinite(translation).all(axis=1)
    rotation = np.where(ok[:, None, None], rotation, np.eye(3))
    translation = np.where(ok[:, None], translation, 0.0)
    columns = {"translation": translation, "quaternion": Rotation.from_matrix(rotation).as_quat()}  # xyzw
    if not ok.all():
        columns["scale"] = np.where(ok[:, None], 1.0, 0.0) * np.ones((1, 3))
    rec.send_columns(entity(root, "world", body), indexes=capture_indexes(frames, time_s),
                     columns=rr.Transform3D.columns(**columns))
    rec.log(entity(root, "world", body, "axes"), rr.TransformAxes3D(0.03), static=True)


def log_meshes(rec: rr.RecordingStream, body: str, meshes: Sequence[Mesh], root: str = "/",
               color: Sequence[int] = BONE_COLOR) -> None:
    """A body's display meshes, static, in its own coordinates (they move with the body's transform)."""
    for mesh in meshes:
        rec.log(
            entity(root, "world", body, "mesh", mesh.name.removesuffix(".obj")),
            rr.Mesh3D(vertex_positions=mesh.vertices.astype(np.float32),
                      triangle_indices=mesh.triangles.astype(np.uint32),
                      vertex_normals=mesh.vertex_normals().astype(np.float32),
                      albedo_factor=rgb(color, 255)),
            static=True,
        )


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
            rec.log(path, rr.SeriesLines(names=names, colors=[rgb(c, alpha) for c in AXIS_COLORS],
                                         widths=[width] * 3), static=True)
            rec.send_columns(path, indexes=indexes,
                             columns=rr.Scalars.columns(scalars=table[list(cols)].to_numpy(dtype=float)))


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
                  paper: pd.DataFrame | None = None, title: str = "Workspace", root: str = "/",
                  table_path: str = "workspace/table") -> None:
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
    rec.log(entity(root, table_path), rr.TextDocument(workspace_markdown(workspace, paper, title),
                                                      media_type=rr.MediaType.MARKDOWN), static=True)


def workspace_markdown(workspace: pd.DataFrame, paper: pd.DataFrame | None = None, title: str = "Workspace",
                       notes: Sequence[str] = ()) -> str:
    """Table III's layout as markdown: one row per DOF, min and max (and the paper's, if given)."""
    header = "| DOF | min | max |" + (" paper min | paper max |" if paper is not None else "")
    rule = "| --- | ---: | ---: |" + (" ---: | ---: |" if paper is not None else "")
    lines = [f"## {title}", "", header, rule]
    labels = {"x_mm": "x (mm)", "y_mm": "y (mm)", "z_mm": "z (mm)",
              "rx_deg": "rot x (deg)", "ry_deg": "rot y (deg)", "rz_deg": "rot z (deg)"}
    for col in DOF:
        row = f"| {labels[col]} | {workspace.loc['min', col]:.1f} | {workspace.loc['max', col]:.1f} |"
        if paper is not None:
            row += f" {paper.loc['min', col]:g} | {paper.loc['max', col]:g} |"
        lines.append(row)
    lines += [""] + [f"{n}" for n in notes]
    return "\n".join(lines) + "\n"


def log_text(rec: rr.RecordingStream, path: str, text: str, root: str = "/") -> None:
    """A static markdown note (settings used, warnings) at `path`."""
    rec.log(entity(root, path), rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN), static=True)


def body_colors() -> Mapping[str, tuple[int, int, int]]:
    return {"skull": SKULL_COLOR, "mandible": MANDIBLE_COLOR}
