"""Default layouts stored in the recordings, so a file opens on the views that matter.

`process_blueprint` (process.rrd), `replay_blueprint` (replay.rrd) and `demo_blueprint`
(demo.rrd) are built from the same view builders; entity paths follow the logging
modules (`root` prefixes a session's entities, "/" in process.rrd).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import rerun.blueprint as rrb

from .capture import camera_entity, entity
from .recording import SIM_TIME, TIME


@dataclass(frozen=True)
class Eye:
    """Where the 3D view's camera starts: position, target and up vector (world frame, m)."""

    position: tuple[float, float, float]
    look_target: tuple[float, float, float]
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)

    def controls(self) -> rrb.EyeControls3D:
        return rrb.EyeControls3D(kind="Orbital", position=self.position, look_target=self.look_target,
                                 eye_up=self.up)


def eye_on_head(skull_R: np.ndarray, target: np.ndarray, distance: float = 0.45) -> Eye:
    """A view of the head from front-left and a little above, from the skull's orientation (F, 3, 3)
    (first valid frame: its x anterior, y left, z up) and a target point (world, m)."""
    ok = np.isfinite(skull_R).all(axis=(1, 2))
    if not ok.any():
        return Eye((distance, distance, distance), tuple(map(float, target)))
    R = skull_R[np.argmax(ok)]
    anterior, left, up = R[:, 0], R[:, 1], R[:, 2]
    direction = 0.8 * anterior + 0.55 * left + 0.3 * up
    direction /= np.linalg.norm(direction)
    position = np.asarray(target) + distance * direction
    return Eye(tuple(map(float, position)), tuple(map(float, target)), tuple(map(float, up)))


ROBOT_EYE = Eye((0.26, -0.20, 0.19), (0.0, 0.0, 0.06))


def _ts(name: str, origin: str, unit: str | None = None) -> rrb.TimeSeriesView:
    return rrb.TimeSeriesView(name=f"{name} ({unit})" if unit else name, origin=origin,
                              plot_legend=rrb.PlotLegend(corner="LeftTop", visible=True))


def scene_view(root: str, name: str, eye: Eye | None, origin: str = "world") -> rrb.Spatial3DView:
    kwargs = {}
    if eye is not None:
        kwargs["eye_controls"] = eye.controls()
    return rrb.Spatial3DView(name=name, origin=entity(root, origin), **kwargs)


def camera_views(root: str, cameras: Sequence[str], limit: int | None = None) -> list[rrb.Spatial2DView]:
    shown = list(cameras) if limit is None else list(cameras)[:limit]
    return [rrb.Spatial2DView(name=f"camera {c}", origin=camera_entity(root, c)) for c in shown]


def jaw_views(root: str) -> list[rrb.TimeSeriesView]:
    return [_ts("jaw translation", entity(root, "jaw/translation"), "mm"),
            _ts("jaw rotation", entity(root, "jaw/rotation"), "deg")]


def session_tabs(root: str, cameras: Sequence[str], eye: Eye | None, label: str = "") -> list[rrb.Container]:
    """The tabs of one processed session: overview, muscles, capture quality, workspace."""
    sfx = f" {label}" if label else ""
    overview = rrb.Horizontal(
        scene_view(root, f"3D{sfx}", eye),
        rrb.Vertical(rrb.Horizontal(*camera_views(root, cameras, 2)), *jaw_views(root), row_shares=[2, 1, 1]),
        column_shares=[1, 1], name=f"Session{sfx}",
    )
    muscles = rrb.Horizontal(
        scene_view(root, f"muscles 3D{sfx}", eye),
        rrb.Vertical(_ts("muscle length", entity(root, "muscles/length"), "mm"),
                     _ts("muscle length change", entity(root, "muscles/length_change"), "% of rest")),
        name=f"Muscles{sfx}",
    )
    quality = rrb.Vertical(
        rrb.Horizontal(*camera_views(root, cameras)),
        _ts("reprojection error", entity(root, "capture/reprojection_error"), "px"),
        _ts("views per marker", entity(root, "capture/n_views")),
        name=f"Capture{sfx}",
    )
    workspace = rrb.Horizontal(
        rrb.TextDocumentView(name=f"workspace{sfx}", origin=entity(root, "workspace")),
        rrb.Spatial3DView(name=f"skull frame{sfx}", origin=entity(root, "world/skull"),
                          contents=["$origin/**", f"- {entity(root, 'world/skull/mesh')}/**"]),
        name=f"Workspace{sfx}",
    )
    return [overview, muscles, quality, workspace]


def robot_views(root: str = "/") -> tuple[rrb.Spatial3DView, list[rrb.TimeSeriesView]]:
    scene = rrb.Spatial3DView(name="robot", origin=entity(root, "robot"), eye_controls=ROBOT_EYE.controls())
    series = [_ts("platform z", entity(root, "robot/z"), "mm"),
              _ts("contact force", entity(root, "robot/force"), "N"),
              _ts("leg lengths", entity(root, "robot/leg_lengths"), "mm"),
              _ts("leg forces", entity(root, "robot/leg_forces"), "N"),
              _ts("filter gain", entity(root, "robot/gain"))]
    return scene, series


def robot_tab(root: str = "/", name: str = "Robot") -> rrb.Container:
    scene, series = robot_views(root)
    return rrb.Horizontal(scene, rrb.Vertical(*series), name=name)


def _panels(timeline: str) -> list:
    return [rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"),
            rrb.TimePanel(state="collapsed", timeline=timeline)]


def process_blueprint(cameras: Sequence[str], eye: Eye | None = None) -> rrb.Blueprint:
    return rrb.Blueprint(rrb.Tabs(*session_tabs("/", cameras, eye)), *_panels(TIME))


def replay_blueprint() -> rrb.Blueprint:
    return rrb.Blueprint(robot_tab("/"), *_panels(SIM_TIME))


def demo_blueprint(subjects: Sequence[tuple[str, str, Sequence[str], Eye | None]], robot_root: str = "/",
                   workspace_origin: str = "/workspace", overview: str | None = None) -> rrb.Blueprint:
    """The whole chain. `subjects`: (label, root, cameras, eye) per session; `overview`: the label
    of the one shown beside the robot (default the first).

    The overview shows that subject's 3D scene and video beside the robot replaying its
    chewing, all on the capture's `time` timeline.
    """
    label, root, cameras, eye = next((s for s in subjects if s[0] == overview), subjects[0])
    scene, series = robot_views(robot_root)
    tabs = [rrb.Horizontal(
        scene_view(root, f"3D {label}", eye),
        rrb.Vertical(*camera_views(root, cameras, 1), jaw_views(root)[0]),
        rrb.Vertical(scene, series[0], series[1]),
        column_shares=[1.1, 1, 1], name="Overview",
    )]
    for label, root, cameras, eye in subjects:
        tabs.append(rrb.Tabs(*session_tabs(root, cameras, eye, label), name=f"Subject {label}"))
    tabs.append(robot_tab(robot_root))
    tabs.append(rrb.TextDocumentView(name="Workspace, pooled", origin=workspace_origin))
    return rrb.Blueprint(rrb.Tabs(*tabs), *_panels(TIME))
