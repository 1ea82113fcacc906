"""Capture in Rerun: the camera rig as pinholes, each video as a video asset with the
labelled 2D detections drawn on it, the 3D markers and their reprojection errors.

Entities (under `root`, default "/"):
  world                                  view coordinates of the capture's world frame
  world/cameras/<cam>                    camera pose in the world (static Transform3D)
  world/cameras/<cam>/image              Pinhole (K, resolution; OpenCV axes)
  world/cameras/<cam>/image/video        AssetVideo (static) + VideoFrameReference per frame
  world/cameras/<cam>/image/detections   Points2D per frame, labelled by marker name
  world/markers                          Points3D per frame, labelled, coloured by body
  capture/reprojection_error             Scalars (F, M) px, one line per marker
  capture/n_views                        Scalars (F, M), views used per marker
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import rerun as rr

from .common import (MANDIBLE_COLOR, SKULL_COLOR, capture_indexes, log_series_style, palette,
                     ragged, rgb, send_scalars)
from .recording import FRAME, TIME

if TYPE_CHECKING:  # the capture modules are imported where used: the robot's logging (entity) needs none of them
    from capture.camera import Camera, Rig
    from capture.trajectories import MarkerTrajectories


def entity(root: str, *parts: str) -> str:
    """Join `root` and entity path parts into one path."""
    root = root.strip("/")
    return "/" + "/".join([p.strip("/") for p in (root, *parts) if p.strip("/")])


def camera_part(camera: str) -> str:
    """A camera's name as one entity path part ("Miqus 1" -> "Miqus\\ 1"; a name may hold any character)."""
    return rr.escape_entity_path_part(camera)


def camera_entity(root: str, camera: str) -> str:
    return entity(root, "world/cameras", camera_part(camera), "image")


def up_axis(skull_R: np.ndarray) -> str:
    """The world axis ("+z", "-y", ...) closest to the head's superior direction (skull z), from
    the skull poses (F, 3, 3); "+z" when there is none. The capture's world frame is the
    calibration board's, whose z is rarely up."""
    ok = np.isfinite(skull_R).all(axis=(1, 2))
    if not ok.any():
        return "+z"
    superior = np.mean(np.asarray(skull_R)[ok][:, :, 2], axis=0)
    k = int(np.argmax(np.abs(superior)))
    return ("+" if superior[k] > 0 else "-") + "xyz"[k]


def log_world(rec: rr.RecordingStream, root: str = "/", up: str = "+z") -> None:
    """The world frame's axes: right-handed, `up` the vertical axis ("+z", "-y", ...)."""
    vc = rr.ViewCoordinates
    coords = {"+z": vc.RIGHT_HAND_Z_UP, "-z": vc.RIGHT_HAND_Z_DOWN, "+y": vc.RIGHT_HAND_Y_UP,
              "-y": vc.RIGHT_HAND_Y_DOWN, "+x": vc.RIGHT_HAND_X_UP, "-x": vc.RIGHT_HAND_X_DOWN}[up]
    rec.log(entity(root, "world"), coords, static=True)


def log_camera(rec: rr.RecordingStream, camera: Camera, root: str = "/") -> None:
    """One calibrated camera: its pose in the world and its pinhole (distortion is not drawn)."""
    # Camera maps world to camera (x_c = R X + t); the entity holds camera-to-world.
    rec.log(
        entity(root, "world/cameras", camera_part(camera.name)),
        rr.Transform3D(translation=camera.center, mat3x3=camera.R.T),
        static=True,
    )
    rec.log(
        camera_entity(root, camera.name),
        rr.Pinhole(image_from_camera=camera.K, resolution=[camera.width, camera.height],
                   camera_xyz=rr.ViewCoordinates.RDF, image_plane_distance=0.05),
        static=True,
    )


def log_rig(rec: rr.RecordingStream, rig: Rig, root: str = "/") -> None:
    for camera in rig:
        log_camera(rec, camera, root)


def log_video(rec: rr.RecordingStream, camera: str, video: str | Path, frames: np.ndarray | None = None,
              time_s: np.ndarray | None = None, root: str = "/") -> int:
    """The camera's mp4 as a video asset, and one frame reference per video frame.

    The video stays compressed in the recording. Frame k of the video is shown at
    `frames[k]` / `time_s[k]` (default: k and its presentation time). Returns the
    number of video frames.
    """
    path = camera_entity(root, camera) + "/video"
    from capture.video import mp4_for_viewer

    source = mp4_for_viewer(video)  # an AVI or MOV of the lab's, as an MP4 the viewer plays
    asset = (rr.AssetVideo(path=source) if isinstance(source, Path)
             else rr.AssetVideo(contents=source, media_type="video/mp4"))
    rec.log(path, asset, static=True)
    pts_ns = np.asarray(asset.read_frame_timestamps_nanos(), dtype=np.int64)
    n = len(pts_ns)
    if frames is None:
        frames = np.arange(n)
    if time_s is None:
        time_s = (pts_ns - pts_ns[0]) * 1e-9
    m = min(n, len(frames))
    rec.send_columns(path, indexes=capture_indexes(np.asarray(frames)[:m], np.asarray(time_s)[:m]),
                     columns=rr.VideoFrameReference.columns_nanos(pts_ns[:m]))
    return m


def log_detections(rec: rr.RecordingStream, camera: str, names: Sequence[str], pixels: np.ndarray,
                   frames: np.ndarray, time_s: np.ndarray, bodies: Sequence[str] | None = None,
                   root: str = "/") -> None:
    """Identified 2D detections of one camera: pixels (F, M, 2) distorted (x, y), NaN where not seen."""
    pixels = np.asarray(pixels, dtype=float)
    valid = np.isfinite(pixels).all(axis=-1)
    kept, inst, counts = ragged(pixels, valid)
    labels = np.asarray(names, dtype=object)[inst]
    colors = _marker_colors(names, bodies)[inst]
    rec.send_columns(
        camera_entity(root, camera) + "/detections",
        indexes=capture_indexes(frames, time_s),
        columns=rr.Points2D.columns(positions=kept, labels=labels, colors=colors).partition(counts),
    )
    rec.log(camera_entity(root, camera) + "/detections", rr.Points2D.from_fields(show_labels=True, radii=[4.0]),
            static=True)


def _marker_colors(names: Sequence[str], bodies: Sequence[str] | None) -> np.ndarray:
    if bodies is None:
        return np.array([rgb(c) for c in palette(len(names))])
    return np.array([rgb(SKULL_COLOR if b == "skull" else MANDIBLE_COLOR) for b in bodies])


def log_markers(rec: rr.RecordingStream, markers: MarkerTrajectories, bodies: Mapping[str, str] | None = None,
                frames: np.ndarray | None = None, root: str = "/") -> None:
    """3D markers per frame (labelled, NaN ones left out), their reprojection errors and views used.

    `bodies` maps marker name to "skull"/"mandible" for the colours.
    """
    frames = np.arange(markers.n_frames) if frames is None else np.asarray(frames)
    indexes = capture_indexes(frames, markers.time_s)
    valid = np.isfinite(markers.positions).all(axis=-1)
    kept, inst, counts = ragged(markers.positions, valid)
    body_list = None if bodies is None else [bodies.get(n, "") for n in markers.names]
    colors = _marker_colors(markers.names, body_list)[inst]
    rec.send_columns(
        entity(root, "world/markers"),
        indexes=indexes,
        columns=rr.Points3D.columns(positions=kept, labels=np.asarray(markers.names, dtype=object)[inst],
                                    colors=colors).partition(counts),
    )
    rec.log(entity(root, "world/markers"), rr.Points3D.from_fields(show_labels=True, radii=[0.003]), static=True)
    path = entity(root, "capture/reprojection_error")
    log_series_style(rec, path, markers.names, palette(len(markers.names)))
    send_scalars(rec, path, indexes, markers.reproj_px)
    path = entity(root, "capture/n_views")
    log_series_style(rec, path, markers.names, palette(len(markers.names)))
    send_scalars(rec, path, indexes, markers.n_views)


__all__ = ["FRAME", "TIME", "camera_entity", "entity", "log_camera", "log_detections", "log_markers",
           "log_rig", "log_video", "log_world"]
