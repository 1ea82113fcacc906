"""One processed session in Rerun: capture, reconstruction, muscles, workspace, notes.

`SessionLog` gathers what `jawlab process` produced for one session (plain arrays and
tables, no Rerun); `log_session` turns it into entities under a root (see the capture,
reconstruction and muscles modules for the entity layout); `write_process_recording`
writes process.rrd with its default blueprint.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import rerun as rr

from capture.camera import Rig
from capture.trajectories import MarkerTrajectories

from . import blueprint as bp
from . import capture as cap
from . import muscles as mus
from . import reconstruction as recon
from .meshes import load_body_meshes
from .recording import recording


@dataclass
class SessionLog:
    """What one processed session shows in the viewer.

    markers: the 3D markers (F frames, marker-set order); bodies: marker name -> body.
    rig / videos / pixels: the cameras, each camera's mp4, and the identified 2D detections
    (F, C, M, 2) distorted px in rig order (all None for a C3D input).
    skull_R, skull_t, mandible_R, mandible_t: (F, 3, 3), (F, 3) world poses of {H}, {M}.
    jaw_raw, jaw_filtered: jaw_pose_raw / jaw_pose tables (time_s, x_mm ... rz_deg).
    workspace: Table III layout (rows min, max); reference_point: (3,) m in {H}.
    muscle_names, muscle_lengths_mm (F, K): the muscles; part_names, part_origins (P, 3) in {H},
    part_insertions (P, 3) in {M}: the lines drawn (one per part of a muscle).
    notes: markdown shown beside the workspace (settings, warnings).
    anatomical: the marker set places the anatomical frames (its markers have positions); without,
    {H} and {M} are the marker clusters' own frames and the bone meshes are not drawn on them.
    """

    name: str
    markers: MarkerTrajectories
    bodies: Mapping[str, str]
    skull_R: np.ndarray
    skull_t: np.ndarray
    mandible_R: np.ndarray
    mandible_t: np.ndarray
    jaw_raw: pd.DataFrame
    jaw_filtered: pd.DataFrame
    workspace: pd.DataFrame
    reference_point: np.ndarray
    rig: Rig | None = None
    videos: Mapping[str, Path] = field(default_factory=dict)
    pixels: np.ndarray | None = None
    muscle_names: Sequence[str] = ()
    muscle_lengths_mm: np.ndarray | None = None
    part_names: Sequence[str] = ()
    part_origins: np.ndarray | None = None
    part_insertions: np.ndarray | None = None
    notes: str = ""
    anatomical: bool = True

    @property
    def frames(self) -> np.ndarray:
        return np.arange(self.markers.n_frames)

    @property
    def time_s(self) -> np.ndarray:
        return self.markers.time_s

    @property
    def camera_names(self) -> list[str]:
        return [] if self.rig is None else self.rig.names

    def legend_corners(self) -> dict[str, str]:
        """Each time series' legend corner where it hides the fewest samples (blueprint.quiet_corner)."""
        t = self.time_s
        series = {"jaw/translation": self.jaw_filtered[list(recon.TRANSLATION)].to_numpy(float),
                  "jaw/rotation": self.jaw_filtered[list(recon.ROTATION)].to_numpy(float),
                  "capture/reprojection_error": self.markers.reproj_px, "capture/n_views": self.markers.n_views}
        if self.muscle_lengths_mm is not None:
            series["muscles/length"] = self.muscle_lengths_mm
            series["muscles/length_change"] = mus.length_change_pct(self.muscle_lengths_mm)
        return {path: bp.quiet_corner(self.jaw_filtered["time_s"].to_numpy(float) if path.startswith("jaw/") else t,
                                      values)
                for path, values in series.items() if values is not None}

    def eye(self) -> bp.Eye:
        seen = self.markers.positions[np.isfinite(self.markers.positions).all(axis=-1)]
        target = seen.mean(axis=0) if len(seen) else np.zeros(3)
        return bp.eye_on_head(self.skull_R, target)


def log_session(rec: rr.RecordingStream, s: SessionLog, root: str = "/") -> None:
    """Every entity of one session under `root`."""
    frames, t = s.frames, s.time_s
    cap.log_world(rec, root, cap.up_axis(s.skull_R))
    if s.rig is not None:
        cap.log_rig(rec, s.rig, root)
        bodies = [s.bodies.get(n, "") for n in s.markers.names]
        for c, camera in enumerate(s.rig):
            if camera.name in s.videos:
                cap.log_video(rec, camera.name, s.videos[camera.name], frames, t, root)
            if s.pixels is not None:
                cap.log_detections(rec, camera.name, s.markers.names, s.pixels[:, c], frames, t, bodies, root)
    cap.log_markers(rec, s.markers, s.bodies, frames, root)
    poses = {"skull": (s.skull_R, s.skull_t), "mandible": (s.mandible_R, s.mandible_t)}
    meshes = load_body_meshes() if s.anatomical else {}
    for body, (R, tr) in poses.items():
        recon.log_body_pose(rec, body, R, tr, frames, t, root)
        if s.anatomical:  # the meshes sit in the anatomical frame: on a cluster's frame they would be wrong
            recon.log_meshes(rec, body, meshes[body], root, valid=recon.pose_valid(R, tr), frames=frames, time_s=t)
    recon.log_jaw_pose(rec, s.jaw_raw, s.jaw_filtered, _frames_of(s.jaw_raw, t), root)
    recon.log_reference_point(rec, s.reference_point, s.jaw_filtered, _frames_of(s.jaw_filtered, t), root)
    recon.log_workspace(rec, s.workspace, s.reference_point, title=f"Workspace {s.name}", root=root)
    recon.log_text(rec, bp.REPORT, s.notes or "No report for this session.", root)
    if s.part_origins is not None:
        # Drawn on the fitted bones (raw poses), so the lines stay on the meshes; coloured by
        # the change of the length drawn. The muscle lengths below are the ones computed.
        endpoints = mus.muscle_endpoints(s.part_origins, s.part_insertions, s.skull_R, s.skull_t,
                                         s.mandible_R, s.mandible_t)
        drawn_mm = np.linalg.norm(endpoints[:, :, 1] - endpoints[:, :, 0], axis=-1) * 1e3
        # the colour key in front of the face on the subject's right (beside the head in the default
        # view, from front-left), bottom to top
        key = np.asarray(s.reference_point, dtype=float) + np.array([0.06, -0.08, -0.024])
        mus.log_muscle_lines(rec, s.part_names, endpoints, drawn_mm, frames, t, root=root, key_anchor=key)
    if s.muscle_lengths_mm is not None:
        mus.log_muscle_lengths(rec, s.muscle_names, s.muscle_lengths_mm, frames, t, root=root)


def _frames_of(table: pd.DataFrame, time_s: np.ndarray) -> np.ndarray:
    """Frame index of each row of a per-frame table (its time matched to the markers' time)."""
    if len(table) == len(time_s):
        return np.arange(len(table))
    return np.searchsorted(time_s, table["time_s"].to_numpy() - 1e-9)


def write_process_recording(path: str | os.PathLike, s: SessionLog) -> Path:
    """process.rrd for one session, complete or absent (see recording.py)."""
    path = Path(path)
    with recording(path, bp.process_blueprint(s.camera_names, s.eye(), s.legend_corners()),
                   name=f"jawlab process {s.name}") as rec:
        log_session(rec, s)
    return path


def session_log(result, session=None, pixels: np.ndarray | None = None, name: str | None = None,
                notes: str = "") -> SessionLog:
    """A SessionLog from what `jawlab process` computed (pipeline.process.ProcessResult).

    `session`: the session folder's description (pipeline.session; None for a C3D input):
    its rig and videos are shown. `pixels`: the identified 2D detections (F, C, M, 2),
    when the reconstruction kept them.
    """
    from .. import tables

    ms = result.marker_set
    rig = getattr(session, "rig", None)
    videos = dict(getattr(session, "videos", None) or {})
    poses, motion, m = result.bodies.poses, result.jaw, result.muscles
    return SessionLog(
        name=name or Path(str(result.source)).name,
        markers=result.markers,
        bodies=dict(zip(ms.names, ms.bodies)),
        skull_R=poses.skull_R, skull_t=poses.skull_t,
        mandible_R=poses.mandible_R, mandible_t=poses.mandible_t,
        jaw_raw=tables.pose_to_frame(motion.time_s, motion.pose_raw),
        jaw_filtered=tables.pose_to_frame(motion.time_s, motion.pose),
        workspace=result.workspace,
        reference_point=result.bodies.templates.reference_point,
        rig=rig, videos=videos, pixels=pixels,
        muscle_names=m.muscle_set.muscle_names if m is not None else (),
        muscle_lengths_mm=np.asarray(m.lengths) * 1e3 if m is not None else None,
        part_names=m.muscle_set.part_names if m is not None else (),
        part_origins=m.muscle_set.origins if m is not None else None,
        part_insertions=m.muscle_set.insertions if m is not None else None,
        notes=notes,
        anatomical=ms.anatomical,
    )


def process_recording(path: str | os.PathLike, result, session=None, pixels: np.ndarray | None = None,
                      report: Sequence[str] = ()) -> Path:
    """`jawlab process`'s recording: process.rrd from its result (see `session_log`), with the
    report (its warnings first, then the calibration's quality, then the report lines) as a
    text panel beside the workspace. Complete or absent."""
    return write_process_recording(path, session_log(result, session, pixels,
                                                     notes=report_markdown(result, session, report)))


def calibration_markdown(rig: Rig | None) -> str:
    """The cameras' calibration quality as a markdown table: image size, focal length, RMS
    reprojection error of the calibration (px), per camera."""
    if rig is None:
        return "No cameras: the markers were read from a file (C3D or markers.parquet).\n"
    lines = ["| camera | image (px) | fx (px) | calibration RMS (px) |", "| --- | --- | ---: | ---: |"]
    for camera in rig:
        rms = f"{camera.rms_px:.3f}" if np.isfinite(camera.rms_px) else "not recorded"
        lines.append(f"| {camera.name} | {camera.width} x {camera.height} | {camera.K[0, 0]:.1f} | {rms} |")
    return "\n".join(lines) + "\n"


#: What process.rrd says for a marker set without anatomical positions (the 3D view has no bones).
NO_ANATOMY_NOTE = ("No bone meshes: the marker set gives no anatomical positions, so the skull and mandible "
                   "frames drawn are the marker clusters' own (from the rest segment), not the bones'. The jaw "
                   "model's meshes, which sit in the anatomical frame, would be drawn in the wrong place and "
                   "orientation on them; the 3D view shows the markers and the two frames only.")


def report_markdown(result, session=None, report: Sequence[str] = ()) -> str:
    """process.rrd's report panel: warnings (pipeline.process.ProcessResult.warnings), the
    calibration (session's rig), then `jawlab process`'s printed report, verbatim."""
    warnings = list(getattr(result, "warnings", []) or [])
    parts = ["## Warnings", "", *(f"- {w}" for w in warnings)] if warnings else ["## Warnings", "", "none"]
    marker_set = getattr(result, "marker_set", None)
    if marker_set is not None and not marker_set.anatomical:
        parts += ["", "## Frames", "", NO_ANATOMY_NOTE]
    parts += ["", "## Calibration", "", calibration_markdown(getattr(session, "rig", None))]
    if report:
        parts += ["## Report", "", "```", *report, "```"]
    return "\n".join(parts) + "\n"
