"""The tables on disk (DESIGN.md "Command line and files") and the arrays they hold.

One place for the conversions both ways, used by `jawlab process` and by the virtual
rig's truth/ tables alike:

- markers.parquet: frame, time_s, marker, x_m, y_m, z_m, reproj_px, n_views (long
  format, one row per frame and marker; NaN where not seen) <-> MarkerTrajectories;
- jaw_pose_raw.parquet / jaw_pose.parquet: time_s, x_mm, y_mm, z_mm, rx_deg, ry_deg,
  rz_deg <-> time (F,) s and pose (F, 6) m, rad;
- muscles.parquet: time_s and one column per muscle (mm) <-> lengths (F, K) m;
- workspace.csv: rows min, max; columns x_mm ... rz_deg.
Units go into the Parquet schema (pipeline.files.write_parquet); SI inside, mm and
degrees on disk.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from capture.trajectories import MarkerTrajectories, check_rate
from jawcore import provenance
from jawcore.errors import InputError

from .files import atomic_path, parquet_metadata, read_parquet, write_parquet

if TYPE_CHECKING:  # pandas is imported where a table is built or read: `jawlab replay` writes without it
    import pandas as pd

MARKER_COLUMNS = ("frame", "time_s", "marker", "x_m", "y_m", "z_m", "reproj_px", "n_views", "confidence")
MARKER_UNITS = {"frame": "1", "time_s": "s", "marker": "1", "x_m": "m", "y_m": "m", "z_m": "m",
                "reproj_px": "px", "n_views": "1", "confidence": "1"}
#: A markers table needs these; one without `confidence` (written before it was kept) has 1 where seen.
MARKER_REQUIRED = MARKER_COLUMNS[:-1]
#: A pose's six DOF in the order of its (N, 6) arrays: translations (m; mm in tables), then
#: rotations (rad; degrees in tables).
DOF = ("x", "y", "z", "rx", "ry", "rz")


def pose_columns(prefix: str = "") -> tuple[str, ...]:
    """A pose's table columns: <prefix>x_mm, y_mm, z_mm, rx_deg, ry_deg, rz_deg."""
    return tuple(f"{prefix}{d}_mm" for d in DOF[:3]) + tuple(f"{prefix}{d}_deg" for d in DOF[3:])


POSE_COLUMNS = ("time_s", *pose_columns())
POSE_UNITS = {"time_s": "s"} | {c: c.rsplit("_", 1)[1] for c in pose_columns()}
WORKSPACE_COLUMNS = POSE_COLUMNS[1:]
WORKSPACE_ROWS = ("min", "max")


# --- markers -------------------------------------------------------------------------------

def markers_to_frame(markers: MarkerTrajectories) -> pd.DataFrame:
    """MarkerTrajectories -> the long markers table (rows ordered by frame, then marker)."""
    import pandas as pd
    n_frames, n_markers = markers.positions.shape[:2]
    frame = np.repeat(np.arange(n_frames), n_markers)
    return pd.DataFrame({
        "frame": frame.astype(np.int64),
        "time_s": np.repeat(markers.time_s, n_markers),
        "marker": np.tile(np.asarray(markers.names, dtype=object), n_frames),
        "x_m": markers.positions[..., 0].ravel(),
        "y_m": markers.positions[..., 1].ravel(),
        "z_m": markers.positions[..., 2].ravel(),
        "reproj_px": np.asarray(markers.reproj_px, dtype=float).ravel(),
        "n_views": np.asarray(markers.n_views).astype(np.int64).ravel(),
        "confidence": np.asarray(markers.confidence, dtype=float).ravel(),
    })


def markers_from_frame(table: pd.DataFrame, source: str = "markers table") -> MarkerTrajectories:
    """The long markers table -> MarkerTrajectories (markers in order of first appearance)."""
    import pandas as pd
    absent = [c for c in MARKER_REQUIRED if c not in table.columns]
    if absent:
        raise InputError(f"{source}: missing columns {', '.join(absent)}")
    kept = "confidence" in table.columns
    for column in ("frame", "time_s", "x_m", "y_m", "z_m", "reproj_px", "n_views") + (("confidence",) if kept else ()):
        if not pd.api.types.is_numeric_dtype(table[column]):
            raise InputError(f"{source}: column {column} holds {table[column].dtype} values, not numbers")
    names = tuple(pd.unique(table["marker"]).tolist())
    frames = np.sort(pd.unique(table["frame"]))
    n_frames, n_markers = len(frames), len(names)
    if len(table) != n_frames * n_markers:
        raise InputError(f"{source}: {len(table)} rows is not {n_frames} frames x {n_markers} markers")
    fi = np.searchsorted(frames, table["frame"].to_numpy())
    mi = pd.Index(names).get_indexer(table["marker"])
    if len(set(zip(fi.tolist(), mi.tolist()))) != len(table):
        raise InputError(f"{source}: a (frame, marker) pair appears twice")
    positions = np.full((n_frames, n_markers, 3), np.nan)
    positions[fi, mi] = table[["x_m", "y_m", "z_m"]].to_numpy(dtype=float)
    reproj = np.full((n_frames, n_markers), np.nan)
    reproj[fi, mi] = table["reproj_px"].to_numpy(dtype=float)
    views = np.zeros((n_frames, n_markers), dtype=int)
    views[fi, mi] = table["n_views"].to_numpy()
    time_s = np.full(n_frames, np.nan)
    time_s[fi] = table["time_s"].to_numpy(dtype=float)
    confidence = None
    if kept:
        confidence = np.zeros((n_frames, n_markers))
        confidence[fi, mi] = table["confidence"].to_numpy(dtype=float)
    return MarkerTrajectories(names, time_s, positions, reproj, views, confidence=confidence)


def write_markers(path: str | os.PathLike, markers: MarkerTrajectories,
                  metadata: Mapping[str, str] | None = None) -> None:
    meta = {"frame": "capture world frame, metres", "rate_hz": f"{markers.rate_hz:.9g}", **(metadata or {})}
    write_parquet(path, markers_to_frame(markers), MARKER_UNITS, meta)


def read_markers(path: str | os.PathLike) -> MarkerTrajectories:
    """markers.parquet -> MarkerTrajectories: positions (F, M, 3) m (NaN where not seen), time_s (F,) s,
    reproj_px (F, M) px, n_views (F, M), confidence (F, M) (a file without it: 1 where seen), the file's rate_hz."""
    table = read_parquet(path, MARKER_REQUIRED)
    markers = markers_from_frame(table, str(path))
    rate = parquet_metadata(path).get("rate_hz")
    if rate:
        try:
            markers.rate_hz = float(rate)
        except ValueError:
            raise InputError(f"{path}: its rate_hz metadata {rate!r} is not a number") from None
        check_rate(markers.rate_hz, markers.time_s, str(path))
    return markers


# --- jaw pose ------------------------------------------------------------------------------

def pose_to_columns(pose: np.ndarray, prefix: str = "") -> dict[str, np.ndarray]:
    """Pose (F, 6) m, rad -> its table columns (pose_columns(prefix)), mm and degrees."""
    pose = np.asarray(pose, dtype=float)
    values = np.hstack([pose[:, :3] * 1e3, np.degrees(pose[:, 3:])])
    return dict(zip(pose_columns(prefix), values.T))


def pose_from_columns(table: pd.DataFrame, prefix: str = "") -> np.ndarray:
    """A table's pose_columns(prefix) (mm, degrees) -> pose (F, 6) m, rad (KeyError if absent)."""
    v = table[list(pose_columns(prefix))].to_numpy(dtype=float)
    return np.hstack([v[:, :3] * 1e-3, np.radians(v[:, 3:])])


def pose_to_frame(time_s: np.ndarray, pose: np.ndarray) -> pd.DataFrame:
    """time (F,) s and pose (F, 6) m, rad -> the jaw-pose table (mm, degrees)."""
    import pandas as pd
    return pd.DataFrame({"time_s": np.asarray(time_s, dtype=float), **pose_to_columns(pose)})


def pose_from_frame(table: pd.DataFrame, source: str = "jaw pose table") -> tuple[np.ndarray, np.ndarray]:
    """The jaw-pose table -> time (F,) s and pose (F, 6) m, rad."""
    absent = [c for c in POSE_COLUMNS if c not in table.columns]
    if absent:
        raise InputError(f"{source}: missing columns {', '.join(absent)}")
    for column in POSE_COLUMNS:
        check_numbers(table[column], source)
    return table["time_s"].to_numpy(dtype=float), pose_from_columns(table)


def check_numbers(column: pd.Series, source: str) -> None:
    """InputError naming `source`, the column and the first cell (row from 1) that is not a number."""
    import pandas as pd
    if pd.api.types.is_numeric_dtype(column) and not pd.api.types.is_bool_dtype(column):
        return
    parsed = pd.to_numeric(column, errors="coerce")
    bad = np.flatnonzero(parsed.isna().to_numpy() & column.notna().to_numpy())
    row = int(bad[0]) if bad.size else 0
    raise InputError(f"{source}: column {column.name}, row {row + 1}: {column.iloc[row]!r} is "
                     f"{'text' if isinstance(column.iloc[row], str) else column.dtype}, not a number")


def write_jaw_pose(path: str | os.PathLike, time_s: np.ndarray, pose: np.ndarray,
                   metadata: Mapping[str, str] | None = None) -> None:
    write_parquet(path, pose_to_frame(time_s, pose), POSE_UNITS, metadata)


def read_jaw_pose(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """time (F,) s and pose (F, 6) m, rad from a jaw_pose*.parquet file."""
    return pose_from_frame(read_parquet(path, POSE_COLUMNS), str(path))


# --- muscles -------------------------------------------------------------------------------

def write_muscles(path: str | os.PathLike, time_s: np.ndarray, names: Sequence[str], lengths_m: np.ndarray,
                  metadata: Mapping[str, str] | None = None) -> None:
    """time (F,) s, lengths (F, K) m -> muscles.parquet (one column per muscle, mm)."""
    import pandas as pd
    table = pd.DataFrame({"time_s": np.asarray(time_s, dtype=float)})
    for k, name in enumerate(names):
        table[name] = np.asarray(lengths_m, dtype=float)[:, k] * 1e3
    write_parquet(path, table, {"time_s": "s", **{n: "mm" for n in names}}, metadata)


def read_muscles(path: str | os.PathLike) -> tuple[np.ndarray, tuple[str, ...], np.ndarray]:
    """muscles.parquet -> time (F,) s, names, lengths (F, K) m."""
    table = read_parquet(path, ("time_s",))
    names = tuple(c for c in table.columns if c != "time_s")
    return table["time_s"].to_numpy(float), names, table[list(names)].to_numpy(float) * 1e-3


# --- workspace -----------------------------------------------------------------------------

def workspace_to_frame(lower: np.ndarray, upper: np.ndarray) -> pd.DataFrame:
    """Per-DOF bounds (6,) in m, rad -> the workspace table (rows min, max; mm, degrees)."""
    import pandas as pd
    scale = np.array([1e3, 1e3, 1e3, 180 / np.pi, 180 / np.pi, 180 / np.pi])
    return pd.DataFrame([np.asarray(lower) * scale, np.asarray(upper) * scale],
                        index=pd.Index(WORKSPACE_ROWS, name="bound"), columns=list(WORKSPACE_COLUMNS))


def write_workspace_csv(path: str | os.PathLike, table: pd.DataFrame) -> None:
    """The workspace table as CSV, its first line the run's provenance as a '#' comment."""
    with atomic_path(path) as tmp:
        with open(tmp, "w", newline="") as f:
            f.write(provenance.csv_header())
            table.loc[list(WORKSPACE_ROWS), list(WORKSPACE_COLUMNS)].to_csv(f, float_format="%.4f",
                                                                             index_label="bound")


def read_workspace_csv(path: str | os.PathLike) -> pd.DataFrame:
    """workspace.csv -> the table: rows min, max; columns x_mm y_mm z_mm (mm), rx_deg ry_deg rz_deg (deg)."""
    import pandas as pd
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such file")
    try:
        table = pd.read_csv(path, index_col=0, comment="#")
    except Exception as exc:
        raise InputError(f"{path}: not a readable CSV file ({exc.__class__.__name__}: {exc})") from None
    absent = [c for c in WORKSPACE_COLUMNS if c not in table.columns]
    rows = [r for r in WORKSPACE_ROWS if r not in table.index]
    if absent or rows:
        raise InputError(f"{path}: not a workspace table (missing {', '.join(absent + rows)})")
    table = table.loc[list(WORKSPACE_ROWS), list(WORKSPACE_COLUMNS)]
    try:
        return table.astype(float)
    except (TypeError, ValueError):
        bad = [c for c in WORKSPACE_COLUMNS if not pd.api.types.is_numeric_dtype(table[c])]
        raise InputError(f"{path}: column {', '.join(bad)} holds text, not numbers") from None
