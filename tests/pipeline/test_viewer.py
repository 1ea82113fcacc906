"""The real native Rerun viewer opens our recordings headless and draws them.

The viewer runs off-screen on Mesa's software Vulkan (Debian `mesa-vulkan-drivers`;
`.ci/run` installs it). A screenshot at a time in the middle of the recording is checked
from its pixels: the 3D view shows the bones, a time series shows its lines across the
plot, and the camera view shows the video frame of that time (matched against the frame
decoded independently with PyAV), not a blank or loading screen.
Skipped, with the reason, where no software Vulkan driver is installed.
"""

from __future__ import annotations

import time
from pathlib import Path

import av
import cv2
import numpy as np
import pandas as pd
import pytest
import rerun as rr

from pipeline.view import headless_viewer, open_and_wait, patiently, show_tab, software_vulkan, tab_name, tab_paths
from tests.pipeline.test_rerun_logging import encode_av1

F, FPS, W, H = 60, 30.0, 320, 240


@pytest.fixture
def viewer():
    """A fresh headless viewer per test (it starts in under a second): one recording each."""
    reason = software_vulkan()
    if reason:
        pytest.skip(reason)
    try:
        with headless_viewer() as client:
            yield client
    except RuntimeError as exc:
        if "adapter" in str(exc) or "exited" in str(exc):
            pytest.skip(f"the headless viewer cannot render here: {exc}")
        raise


# ---- pixels -------------------------------------------------------------------------

def decode_png(png: bytes) -> np.ndarray:
    return cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)[:, :, ::-1].copy()


def frame_at(video: Path, t: float) -> np.ndarray:
    """The RGB frame of `video` shown at time t (the last one starting at or before t)."""
    shown = None
    with av.open(str(video)) as c:
        for frame in c.decode(video=0):
            if frame.time is not None and frame.time <= t + 1e-6:
                shown = frame.to_ndarray(format="rgb24")
    return shown


def video_match(view: np.ndarray, frame: np.ndarray) -> float:
    """Best normalised cross-correlation of the frame, scaled to fit, anywhere in the view."""
    g = cv2.cvtColor(view, cv2.COLOR_RGB2GRAY).astype(np.float32)
    f = cv2.cvtColor(frame, cv2.COLOR_RGB2GRAY).astype(np.float32)
    fit = min(g.shape[0] / f.shape[0], g.shape[1] / f.shape[1])
    best = -1.0
    for s in np.linspace(0.6, 1.0, 41) * fit:
        tpl = cv2.resize(f, (max(8, int(f.shape[1] * s)), max(8, int(f.shape[0] * s))), interpolation=cv2.INTER_AREA)
        if tpl.shape[0] > g.shape[0] or tpl.shape[1] > g.shape[1]:
            continue
        best = max(best, float(cv2.matchTemplate(g, tpl, cv2.TM_CCOEFF_NORMED).max()))
    return best


def colour_span(img: np.ndarray, colours, tol: float = 45.0) -> tuple[int, float]:
    """Pixels within `tol` of any colour, and the fraction of the image's columns they cover."""
    d = np.min([np.linalg.norm(img[..., :3].astype(float) - np.array(c, float), axis=-1) for c in colours], axis=0)
    hit = d < tol
    return int(hit.sum()), float(hit.any(axis=0).mean())


def bone_pixels(img: np.ndarray) -> float:
    """Fraction of pixels with the shaded bone colour (warm light grey)."""
    rgb = img[..., :3].astype(int)
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    return float(((r > 70) & (r >= g) & (g >= b) & (r - b > 8) & (r - b < 70)).mean())


def not_blank(img: np.ndarray) -> float:
    """Fraction of pixels that differ from the most common colour by more than 30."""
    flat = img[..., :3].reshape(-1, 3).astype(int)
    values, counts = np.unique(flat // 8, axis=0, return_counts=True)
    bg = values[np.argmax(counts)] * 8 + 4
    return float((np.abs(flat - bg).max(axis=1) > 30).mean())


def screenshots(client, names, timeline: str, seconds: float) -> dict[str, np.ndarray]:
    """Screenshots of the visible views called `names`, with the time cursor at `seconds`."""
    client.set_time(timeline, duration=seconds, play_state="paused")
    state = client.get_state()
    shots = {}
    for name in names:
        for view in (v for v in state.views if v.name == name):
            try:
                shots[name] = decode_png(client.take_screenshot(view.view_id))
                break
            except ConnectionError:  # that view is on a tab not shown
                continue
        assert name in shots, f"no visible view called {name!r}: {[v.name for v in state.views]}"
    return shots


# ---- a recording with a structured video ----------------------------------------------

def _structured_video(path: Path) -> None:
    """A gradient background with a bright square that crosses the frame: easy to recognise."""
    yy, xx = np.mgrid[0:H, 0:W]
    images = []
    for k in range(F):
        img = np.stack([40 + 100 * xx / W, 40 + 80 * yy / H, np.full_like(xx, 60.0)], -1)
        x0 = int(10 + (W - 70) * k / (F - 1))
        img[90:150, x0:x0 + 60] = (250, 240, 80)
        images.append(img.astype(np.uint8))
    encode_av1(path, images, FPS)


@pytest.fixture(scope="module")
def small_recording(tmp_path_factory, data_dir):
    from scipy.spatial.transform import Rotation

    from capture.camera import Camera
    from pipeline.rerun_log import blueprint as bp
    from pipeline.rerun_log import capture as cap
    from pipeline.rerun_log import reconstruction as recon
    from pipeline.rerun_log.meshes import load_body_meshes
    from pipeline.rerun_log.recording import recording

    rr.set_strict_mode(True)
    out = tmp_path_factory.mktemp("viewer")
    video = out / "cam0.mp4"
    _structured_video(video)
    t = np.arange(F) / FPS
    opening = np.radians(10) * 0.5 * (1 - np.cos(2 * np.pi * t))
    Rs = np.broadcast_to(np.eye(3), (F, 3, 3))
    ts = np.zeros((F, 3))
    Rm = Rotation.from_euler("y", opening[:, None]).as_matrix()
    tm = np.array([-0.031, 0, 0.08]) - Rm @ np.array([-0.031, 0, 0.08])
    cam = Camera("cam0", W, H, [[300, 0, W / 2], [0, 300, H / 2], [0, 0, 1]],
                 R=[[0, -1, 0], [0, 0, -1], [1, 0, 0]], t=[0.0, 0.06, 0.5])
    jaw = pd.DataFrame({"time_s": t, "x_mm": -3 * np.sin(np.pi * t) ** 2, "y_mm": np.sin(2 * np.pi * t),
                        "z_mm": -20 * opening / opening.max(), "rx_deg": 0.0, "ry_deg": np.degrees(opening),
                        "rz_deg": 0.0})
    path = out / "small.rrd"
    eye = bp.eye_on_head(np.array(Rs), np.array([0.0, 0.0, 0.07]))
    with recording(path, bp.process_blueprint(["cam0"], eye)) as rec:
        cap.log_world(rec)
        cap.log_camera(rec, cam)
        cap.log_video(rec, "cam0", video, np.arange(F), t)
        recon.log_body_pose(rec, "skull", Rs, ts, np.arange(F), t)
        recon.log_body_pose(rec, "mandible", Rm, tm, np.arange(F), t)
        for body, meshes in load_body_meshes().items():
            recon.log_meshes(rec, body, meshes)
        recon.log_jaw_pose(rec, jaw, jaw)
    return path, video


def check_views(client, timeline: str, seconds: float, checks: dict, tries: int = 20) -> dict[str, str]:
    """Screenshot the named views until every check passes (the viewer decodes video and loads
    chunks in the background, so the first frames may still be empty); return the failures."""
    failures = {}
    for _ in range(tries):
        shots = screenshots(client, list(checks), timeline, seconds)
        failures = {name: msg for name, check in checks.items() if (msg := check(shots[name]))}
        if not failures:
            return {}
        time.sleep(0.3)
    return failures


def bones_check(img) -> str:
    frac = bone_pixels(img)
    return "" if frac > 0.02 else f"no bones drawn in the 3D view ({frac:.1%} bone pixels)"


def series_check(colours):
    def check(img) -> str:
        n, span = colour_span(img, colours)
        # A blank or loading view has none of these colours; a drawn one has them over most of its
        # width. Not all of it: where several series lie flat on one another (the jaw at rest) the
        # 1-px antialiased line on top blends below the colour tolerance (seen: 55 % of the width).
        return "" if n > 200 and span > 0.45 else f"lines not drawn ({n} px over {span:.0%} of the width)"
    return check


def video_check(video: Path, seconds: float, other: float):
    right_frame, wrong_frame = frame_at(video, seconds), frame_at(video, other)

    def check(img) -> str:
        right, wrong = video_match(img, right_frame), video_match(img, wrong_frame)
        if right < 0.8:
            return f"the video frame is not shown (correlation {right:.2f})"
        if right < wrong + 0.05:
            return f"the frame shown is not the one at {seconds} s ({right:.2f} vs {wrong:.2f} at {other} s)"
        return ""
    return check


JAW_COLOURS = [(220, 50, 50), (50, 170, 50), (50, 90, 220)]


def viewer_complaints(client) -> list[str]:
    """Warnings and errors the viewer logged, and what its views failed to show (the software
    rasterizer's notice aside): an invalid transform or undecodable video shows up here."""
    logs = [f"{e.level}: {e.message[:200]}" for e in client.get_logs()
            if e.level.upper() in ("WARN", "WARNING", "ERROR") and "rasterizer" not in e.message.lower()
            and "not found for screenshot" not in e.message]  # our probing of views on hidden tabs
    reports = [f"view {v.name}: {v.reports}" for v in client.get_state().views if v.reports]
    return logs + reports


def test_viewer_draws_3d_series_and_video(viewer, small_recording):
    path, video = small_recording
    open_and_wait(viewer, path)
    failures = check_views(viewer, "time", 1.0, {
        "3D": bones_check,
        "jaw translation (mm)": series_check(JAW_COLOURS),
        "camera cam0": video_check(video, 1.0, 0.0),
    })
    assert not failures, failures
    assert viewer_complaints(viewer) == []
    # The checks can fail: the frame of another time is told apart from the one shown.
    wrong = check_views(viewer, "time", 1.0, {"camera cam0": video_check(video, 0.0, 1.0)}, tries=1)
    assert "camera cam0" in wrong


# ---- jawlab view ---------------------------------------------------------------------

def _replace_view_popen(monkeypatch, view, popen) -> None:
    """Popen replaced for pipeline.view alone (the subprocess module itself stays whole: the
    command layer runs git for the provenance record before the viewer starts)."""
    import subprocess
    import types

    monkeypatch.setattr(view, "subprocess", types.SimpleNamespace(
        Popen=popen, TimeoutExpired=subprocess.TimeoutExpired, DEVNULL=subprocess.DEVNULL,
        STDOUT=subprocess.STDOUT, PIPE=subprocess.PIPE))


def test_view_without_a_display_says_what_to_do(small_recording, monkeypatch, capsys):
    from pipeline import view
    from pipeline.cli import main

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    _replace_view_popen(monkeypatch, view, lambda *a, **k: pytest.fail("no viewer may start headless"))
    path, _ = small_recording
    assert main(["view", str(path)]) == 0
    out = capsys.readouterr().out
    assert "No display" in out and f"rerun {path.name}" in out and "--screenshot" in out


def test_view_with_a_display_starts_the_viewer_on_the_file(small_recording, monkeypatch, capsys):
    from pipeline import view
    from pipeline.cli import main

    started = []
    monkeypatch.setenv("DISPLAY", ":99")
    _replace_view_popen(monkeypatch, view, lambda cmd, **k: started.append(cmd))
    path, _ = small_recording
    assert main(["view", str(path)]) == 0
    assert len(started) == 1 and started[0][-1] == str(path) and Path(started[0][0]).name.startswith("rerun")


def test_view_refuses_a_truncated_or_missing_file(small_recording, tmp_path, capsys):
    from pipeline.cli import main

    path, _ = small_recording
    cut = tmp_path / "cut.rrd"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    assert main(["view", str(cut)]) == 2
    assert "cut.rrd" in capsys.readouterr().err
    assert main(["view", str(tmp_path / "absent.rrd")]) == 2
    assert "absent.rrd: no such file" in capsys.readouterr().err


# ---- the demo's recording -------------------------------------------------------------

def video_shown(video: Path, seconds: float):
    frame = frame_at(video, seconds)

    def check(img) -> str:
        score = video_match(img, frame)
        return "" if score > 0.8 else f"the video frame is not shown (correlation {score:.2f})"
    return check


def drawn(min_fraction: float):
    def check(img) -> str:
        frac = not_blank(img)
        return "" if frac > min_fraction else f"next to nothing drawn ({frac:.1%} of the pixels)"
    return check


@pytest.mark.slow  # runs the demo (shortened) unless test_demo.py already did
def test_viewer_renders_the_demo_in_the_middle_of_the_recording(viewer, tmp_path_factory):
    """demo.rrd opens on its overview: the first subject's bones in 3D, its jaw translation over
    time, its first camera's video frame, and the robot."""
    from tests.pipeline.test_demo import demo_output

    import re

    out, printed = demo_output(tmp_path_factory)
    state = open_and_wait(viewer, out / "demo.rrd")
    subject = re.search(r"\[replay of (\S+)'s chewing", printed).group(1)  # the one beside the robot
    (timeline,) = [t for t in state.recordings[0].timelines if t.name == "time"]
    mid = 0.5 * (timeline.start + timeline.end) * 1e-9
    video = sorted((out / "sessions" / subject / "videos").glob("*.mp4"))[0]
    failures = check_views(viewer, "time", mid, {
        f"3D {subject}": bones_check,
        "jaw translation (mm)": series_check(JAW_COLOURS),
        f"camera {video.stem}": video_shown(video, mid),
        "robot": drawn(0.02),
        # reference (grey) and contact force (red): where they agree, one hides the other
        "contact force (N)": series_check([(150, 150, 150), (230, 60, 50)]),
    })
    assert not failures, failures
    assert viewer_complaints(viewer) == []


def test_view_screenshot_renders_without_a_display(small_recording, tmp_path, monkeypatch, capsys):
    """`jawlab view FILE --screenshot PNG`: the whole window, off-screen, at the asked time."""
    from pipeline.cli import main

    reason = software_vulkan()
    if reason:
        pytest.skip(reason)
    monkeypatch.delenv("DISPLAY", raising=False)
    path, _ = small_recording
    png = tmp_path / "shot.png"
    assert main(["view", str(path), "--screenshot", str(png), "--time", "1.0"]) == 0
    img = decode_png(png.read_bytes())
    assert bone_pixels(img) > 0.01 and not_blank(img) > 0.05
    n, span = colour_span(img, JAW_COLOURS)
    assert n > 200
    assert "at 1.000 s" in capsys.readouterr().out


# ---- every tab of every recording ------------------------------------------------------

#: The background of the box a view draws instead of its content when it cannot show it (e.g.
#: "Can only show one text document at a time; was given 2"): measured on rerun 0.41's viewer.
ERROR_BOX = (56, 10, 25)


def error_box_pixels(img: np.ndarray) -> int:
    return int((np.abs(img[..., :3].astype(int) - np.array(ERROR_BOX)).max(axis=-1) <= 3).sum())


def walk_tabs(client, path: Path) -> tuple[list[str], dict[str, str]]:
    """Show every tab of `path`'s own layout in turn: the tabs' names, and what went wrong on
    each (a view's error box in the screenshot, a view's reports)."""
    state = open_and_wait(client, path)
    doc = patiently(client.get_blueprint).blueprint
    names, failures = [], {}
    for tab in tab_paths(doc):
        name = tab_name(doc, tab)
        names.append(name)
        show_tab(client, doc, tab, state.active_recording)
        patiently(client.take_screenshot)  # the first paint after switching may still show the last tab
        img = decode_png(patiently(client.take_screenshot))
        problems = []
        if (n := error_box_pixels(img)) > 300:
            problems.append(f"a view shows an error ({n} px of error box)")
        problems += [f"view {v.name}: {[r.summary for r in v.reports]}" for v in patiently(client.get_state).views
                     if v.reports]
        if problems:
            failures[name] = "; ".join(problems)
    return names, failures


@pytest.fixture(scope="module")
def step_replay(tmp_path_factory):
    """The fuzzy 10 N step (Fig. 13) replayed: replay.rrd and replay.parquet."""
    from pipeline.cli import main
    from pipeline.paths import data_file

    out = tmp_path_factory.mktemp("step") / "r"
    assert main(["replay", str(data_file("scenarios", "fuzzy-10N.toml")), "--out", str(out)]) == 0
    return out


def test_the_tab_walk_sees_a_view_error(tmp_path):
    """The check can fail: two text documents under one text view's origin (the Workspace tab's
    defect before) is seen."""
    import rerun.blueprint as rrb

    from pipeline.rerun_log.recording import recording

    reason = software_vulkan()
    if reason:
        pytest.skip(reason)
    path = tmp_path / "two.rrd"
    layout = rrb.Blueprint(rrb.Tabs(rrb.TextDocumentView(name="fine", origin="/a/one", contents=["$origin"]),
                                    rrb.TextDocumentView(name="two documents", origin="/a")))
    with recording(path, layout) as rec:
        for name in ("one", "two"):
            rec.log(f"/a/{name}", rr.TextDocument(f"document {name}"), static=True)
    with headless_viewer(window_size="640x360") as client:
        names, failures = walk_tabs(client, path)
    assert names == ["fine", "two documents"]
    assert list(failures) == ["two documents"], failures


@pytest.mark.slow  # the demo (shared), then about 20 tabs drawn by a software rasterizer
@pytest.mark.parametrize("which", ["process.rrd", "replay.rrd", "demo.rrd"])
def test_every_tab_renders_without_a_view_error(which, tmp_path_factory, step_replay):
    from tests.pipeline.test_demo import demo_output

    reason = software_vulkan()
    if reason:
        pytest.skip(reason)
    out, _ = demo_output(tmp_path_factory)
    path = {"process.rrd": sorted((out / "processed").glob("*/process.rrd"))[0],
            "replay.rrd": step_replay / "replay.rrd", "demo.rrd": out / "demo.rrd"}[which]
    with headless_viewer(window_size="800x450") as client:
        names, failures = walk_tabs(client, path)
        complaints = viewer_complaints(client)
    assert len(names) >= {"process.rrd": 4, "replay.rrd": 1, "demo.rrd": 15}[which], names
    assert failures == {}
    assert complaints == []


def test_legends_hide_no_part_of_the_step_response(viewer, step_replay):
    """In replay.rrd of the 10 N step, no sample of the first 0.8 s (contact, rise, settling)
    lies under a legend, in any plot: a legend covers about 40 % of the width and 50 % of the
    height at its corner (measured on these plots at 800x450 to 1280x720)."""
    import json

    from pipeline.rerun_log.compose import robot_run_from_table
    from pipeline.rerun_log.robot import robot_series

    open_and_wait(viewer, step_replay / "replay.rrd")
    doc = patiently(viewer.get_blueprint).blueprint
    corners = {doc[k]["ViewBlueprint"]["space_origin"]: doc[f"{k}/PlotLegend"]["PlotLegend"]["corner"]
               for k in doc if k.count("/") == 2 and k.startswith("/view/") and f"{k}/PlotLegend" in doc}
    run = robot_run_from_table(pd.read_parquet(step_replay / "replay.parquet"))
    metrics = json.loads((step_replay / "metrics.json").read_text())
    assert metrics["first_contact_s"] < 0.8
    t = run.time_s
    hidden = {}
    for path, values, _, _ in robot_series(run):
        corner = corners["/" + path]
        u = np.broadcast_to(((t - t.min()) / np.ptp(t))[:, None], values.reshape(len(t), -1).shape)
        v = values.reshape(len(t), -1)
        w = (v - np.nanmin(v)) / max(np.nanmax(v) - np.nanmin(v), 1e-12)
        box_u = u >= 0.6 if corner.startswith("Right") else u <= 0.4
        box_w = w >= 0.5 if corner.endswith("Top") else w <= 0.5
        early = (t <= 0.8)[:, None]
        if (n := int((box_u & box_w & early).sum())):
            hidden[path] = f"{n} samples of the first 0.8 s under the {corner} legend"
    assert len(corners) == 5 and hidden == {}
