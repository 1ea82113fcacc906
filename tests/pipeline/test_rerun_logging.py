"""Each stage's results logged to Rerun and read back (rerun.chunk), strict mode on: the
entities exist, with one row per sample of the data they came from, and the values
round-trip. The inputs here are built independently of the logging code (a known rigid
motion, a rig projecting it, videos encoded with PyAV), so every expectation is computed
from the inputs, not from what the logger wrote.
"""

from __future__ import annotations

import av
import cv2
import numpy as np
import pandas as pd
import pytest
import rerun as rr
import rerun.chunk as rrc
from scipy.spatial.transform import Rotation

from capture.camera import Camera, Rig
from capture.markerset import load_marker_set
from capture.synth.rig import look_at
from capture.trajectories import MarkerTrajectories
from pipeline.rerun_log import blueprint as bp
from pipeline.rerun_log import capture as cap
from pipeline.rerun_log import muscles as mus
from pipeline.rerun_log import reconstruction as recon
from pipeline.rerun_log import robot as rob
from pipeline.rerun_log.meshes import MESH_DIR, load_body_meshes, load_obj
from pipeline.rerun_log.readback import read_rrd, timelines, verify
from pipeline.rerun_log.recording import recording

F, FPS, W, H = 45, 30.0, 160, 120
F32 = dict(rtol=1e-6, atol=2e-7)  # Rerun stores positions as float32


def encode_av1(path, images, fps: float = FPS):
    """RGB images (n, H, W, 3) uint8 as an AV1 mp4, encoded with PyAV (not jawlab's writer)."""
    with av.open(str(path), "w") as c:
        s = c.add_stream("libsvtav1", rate=int(fps))
        s.height, s.width = images[0].shape[:2]
        s.pix_fmt = "yuv420p"
        for img in images:
            for p in s.encode(av.VideoFrame.from_ndarray(img, format="rgb24")):
                c.mux(p)
        for p in s.encode():
            c.mux(p)


@pytest.fixture(scope="module")
def session(tmp_path_factory, data_dir):
    """A head moving a little and a jaw opening about the condyles, filmed by two cameras."""
    rr.set_strict_mode(True)
    out = tmp_path_factory.mktemp("rerun_logging")
    ms = load_marker_set(data_dir / "markers.toml")
    t = np.arange(F) / FPS
    opening = np.radians(12.0) * 0.5 * (1 - np.cos(2 * np.pi * t / 1.5))
    Rs = Rotation.from_euler("z", 0.05 * np.sin(t)[:, None]).as_matrix()
    ts = np.stack([0.005 * np.sin(t), np.zeros(F), np.zeros(F)], axis=1)
    hinge = np.array([-0.031, 0.0, 0.080])
    Rj = Rotation.from_euler("y", opening[:, None]).as_matrix()
    tj = hinge - Rj @ hinge
    Rm = Rs @ Rj
    tm = np.einsum("fij,fj->fi", Rs, tj) + ts
    Rs_logged = Rs.copy()
    Rs_logged[20:23] = np.nan  # the skull lost for three frames
    pos = np.empty((F, len(ms), 3))
    for body, R, tt in (("skull", Rs, ts), ("mandible", Rm, tm)):
        idx = ms.index(body)
        pos[:, idx] = np.einsum("fij,mj->fmi", R, ms.positions[idx]) + tt[:, None]
    pos[10:14, 3] = np.nan  # chin unseen
    cams = []
    for i, ang in enumerate((-30.0, 30.0)):
        c = np.array([0.6 * np.cos(np.radians(ang)), 0.6 * np.sin(np.radians(ang)), 0.08])
        R, tt = look_at(c, np.array([0.0, 0.0, 0.08]), np.array([0.0, 0.0, 1.0]))
        cams.append(Camera(f"cam{i}", W, H, [[200, 0, W / 2], [0, 200, H / 2], [0, 0, 1]], R=R, t=tt))
    rig = Rig(cams)
    pixels = rig.project(pos)
    pixels[0, 30:33, 1] = np.nan  # one marker undetected in cam0
    videos = []
    for ci, cam in enumerate(cams):
        frames = []
        for f in range(F):
            img = np.full((H, W, 3), 30, np.uint8)
            for m in range(len(ms)):
                if np.isfinite(pixels[ci, f, m]).all():
                    cv2.circle(img, tuple(int(v) for v in pixels[ci, f, m]), 3, (255, 255, 255), -1)
            frames.append(img)
        path = out / f"{cam.name}.mp4"
        encode_av1(path, frames)
        videos.append(path)
    rng = np.random.default_rng(1)
    markers = MarkerTrajectories(ms.names, t, pos, reproj_px=rng.random((F, 6)) * 0.3,
                                 n_views=np.where(np.isnan(pos[..., 0]), 0, 2))
    raw = pd.DataFrame({"time_s": t, "x_mm": rng.normal(0, 0.1, F), "y_mm": rng.normal(0, 0.1, F),
                        "z_mm": -20 * opening / opening.max(), "rx_deg": 0.0, "ry_deg": np.degrees(opening),
                        "rz_deg": rng.normal(0, 0.05, F)})
    filtered = raw.copy()
    filtered[list(recon.DOF)] = raw[list(recon.DOF)].rolling(5, center=True, min_periods=1).mean()
    workspace = pd.DataFrame({c: [filtered[c].min(), filtered[c].max()] for c in recon.DOF}, index=["min", "max"])
    origins = np.array([[0.02, 0.05, 0.11], [0.02, -0.05, 0.11]])
    insertions = np.array([[-0.01, 0.045, 0.03], [-0.01, -0.045, 0.03]])
    o_w = np.einsum("fij,kj->fki", Rs, origins) + ts[:, None]
    i_w = np.einsum("fij,kj->fki", Rm, insertions) + tm[:, None]
    lengths = np.linalg.norm(i_w - o_w, axis=-1) * 1e3
    frames_idx = np.arange(F)
    path = out / "process.rrd"
    with recording(path, bp.process_blueprint(rig.names, bp.eye_on_head(Rs, pos[0].mean(axis=0)))) as rec:
        cap.log_world(rec)
        cap.log_rig(rec, rig)
        for ci, cam in enumerate(cams):
            cap.log_video(rec, cam.name, videos[ci], frames_idx, t)
            cap.log_detections(rec, cam.name, ms.names, pixels[ci], frames_idx, t, ms.bodies)
        cap.log_markers(rec, markers, dict(zip(ms.names, ms.bodies)))
        recon.log_body_pose(rec, "skull", Rs_logged, ts, frames_idx, t)
        recon.log_body_pose(rec, "mandible", Rm, tm, frames_idx, t)
        meshes = load_body_meshes()
        recon.log_meshes(rec, "skull", meshes["skull"], valid=recon.pose_valid(Rs_logged, ts), frames=frames_idx,
                         time_s=t)
        recon.log_meshes(rec, "mandible", meshes["mandible"])
        recon.log_jaw_pose(rec, raw, filtered, frames_idx)
        recon.log_reference_point(rec, ms.reference_point, filtered, frames_idx)
        recon.log_workspace(rec, workspace, ms.reference_point)
        endpoints = mus.muscle_endpoints(origins, insertions, Rs, ts, Rm, tm)
        mus.log_muscles(rec, ["masseter_left", "masseter_right"], endpoints, lengths, frames_idx, t)
    return dict(path=path, entities=read_rrd(path), ms=ms, t=t, pos=pos, rig=rig, pixels=pixels, videos=videos,
                markers=markers, Rs=Rs, ts=ts, Rm=Rm, tm=tm, raw=raw, filtered=filtered, workspace=workspace,
                o_w=o_w, i_w=i_w, lengths=lengths)


def test_file_verifies_and_has_timelines_and_blueprint(session):
    ok, output = verify(session["path"])
    assert ok, output
    assert timelines(session["path"]) == {"frame": "sequence", "time": "duration"}
    reader = rrc.RrdReader(str(session["path"]))
    assert len(reader.recordings()) == 1 and len(reader.blueprints()) == 1


def test_cameras_are_pinholes_at_their_poses(session):
    e = session["entities"]
    for cam in session["rig"]:
        pose = e[f"/world/cameras/{cam.name}"].static
        np.testing.assert_allclose(pose["Transform3D:translation"][0], -cam.R.T @ cam.t, **F32)
        # mat3x3 is stored column-major: camera-to-world is R^T
        np.testing.assert_allclose(np.reshape(pose["Transform3D:mat3x3"][0], (3, 3)).T, cam.R.T, atol=1e-6)
        pin = e[f"/world/cameras/{cam.name}/image"].static
        np.testing.assert_allclose(np.reshape(pin["Pinhole:image_from_camera"][0], (3, 3)).T, cam.K)
        assert pin["Pinhole:resolution"][0] == [W, H]


def test_video_is_an_asset_with_one_reference_per_frame(session):
    e = session["entities"]
    for cam, path in zip(session["rig"], session["videos"]):
        video = e[f"/world/cameras/{cam.name}/image/video"]
        assert bytes(video.static["AssetVideo:blob"][0]) == path.read_bytes()  # compressed, as written
        with av.open(str(path)) as c:
            stream = c.streams.video[0]
            pts = sorted(round(float(p.pts * p.time_base) * 1e9) for p in c.demux(stream) if p.pts is not None)
        assert video.num_rows == len(pts) == F
        np.testing.assert_array_equal(video.times("frame"), np.arange(F))
        np.testing.assert_allclose(np.array(video.column("VideoFrameReference:timestamp")).ravel(), pts, atol=1)
        np.testing.assert_allclose(video.times("time") * 1e-9, session["t"], atol=1e-9)
    # no per-frame images anywhere
    assert not any(k.startswith(("Image:", "EncodedImage:")) for ent in e.values()
                   for k in (ent.temporal.column_names if ent.temporal is not None else []))


def test_detections_labelled_on_the_video(session):
    e, names = session["entities"], session["ms"].names
    for ci, cam in enumerate(session["rig"]):
        det = e[f"/world/cameras/{cam.name}/image/detections"]
        assert det.num_rows == F
        positions, labels = det.column("Points2D:positions"), det.column("Points2D:labels")
        for f in range(F):
            seen = np.isfinite(session["pixels"][ci, f]).all(axis=1)
            assert labels[f] == [n for n, s in zip(names, seen) if s]
            np.testing.assert_allclose(positions[f], session["pixels"][ci, f][seen], rtol=1e-6)


def test_markers_labelled_with_gaps_left_out(session):
    e, pos, names = session["entities"], session["pos"], session["ms"].names
    markers = e["/world/markers"]
    assert markers.num_rows == F
    for f in (0, 11, F - 1):
        seen = np.isfinite(pos[f]).all(axis=1)
        assert markers.column("Points3D:labels")[f] == [n for n, s in zip(names, seen) if s]
        np.testing.assert_allclose(markers.column("Points3D:positions")[f], pos[f][seen], **F32)
    reproj = e["/capture/reprojection_error"]
    assert reproj.num_rows == F
    np.testing.assert_allclose(reproj.array("Scalars:scalars"), session["markers"].reproj_px)
    assert reproj.static["SeriesLines:names"] == list(names)


def test_bodies_move_and_carry_their_meshes(session):
    e = session["entities"]
    for body, R, t in (("skull", session["Rs"], session["ts"]), ("mandible", session["Rm"], session["tm"])):
        tf = e[f"/world/{body}"]
        ok = np.arange(F) if body == "mandible" else np.r_[0:20, 23:F]  # the skull lost for 3 frames
        assert tf.num_rows == len(ok)
        np.testing.assert_array_equal(tf.times("frame"), ok)
        mats = Rotation.from_quat(np.array(tf.column("Transform3D:quaternion")).reshape(-1, 4)).as_matrix()
        trans = np.array(tf.column("Transform3D:translation")).reshape(-1, 3)
        np.testing.assert_allclose(mats, R[ok], atol=1e-6)
        np.testing.assert_allclose(trans, t[ok], **F32)
    # where the skull has no pose its meshes turn translucent red, and back to bone after
    tint = e["/world/skull/mesh/cranium"]
    np.testing.assert_array_equal(tint.times("frame"), [0, 20, 23])
    alpha = np.array(tint.column("Mesh3D:albedo_factor")).ravel() & 0xFF
    assert alpha.tolist() == [255, recon.LOST_ALPHA, 255]
    assert e["/world/mandible/mesh/mandible"].static["Mesh3D:albedo_factor"]
    mesh = e["/world/mandible/mesh/mandible"].static
    source = load_obj(MESH_DIR / "mandible.obj")
    np.testing.assert_allclose(mesh["Mesh3D:vertex_positions"], source.vertices, **F32)
    assert len(mesh["Mesh3D:triangle_indices"]) == len(source.triangles)
    assert {"/world/skull/mesh/cranium", "/world/skull/mesh/maxilla"} <= set(e)


def test_display_meshes_are_the_jaw_model_in_our_frame(shared_data):
    """Each shipped mesh is its jaw-model source (mm, +x left, +y posterior, +z up) turned into
    jawlab's frame (m, x anterior, y left, z up), within 3 mm both ways after decimation (vertex to vertex)."""
    from scipy.spatial import cKDTree

    for ours, source in (("mandible.obj", "jaw.obj"), ("maxilla.obj", "maxilla.obj"), ("cranium.obj", "cranium.obj")):
        src = load_obj(shared_data / "jaw-model" / "meshes" / source).vertices
        src = np.column_stack([-src[:, 1], src[:, 0], src[:, 2]]) * 1e-3
        mesh = load_obj(MESH_DIR / ours).vertices
        assert cKDTree(src).query(mesh)[0].max() < 3e-3
        assert cKDTree(mesh).query(src)[0].max() < 3e-3


def test_mandible_mesh_lies_under_the_jaw_markers(session):
    mesh = load_obj(MESH_DIR / "mandible.obj").vertices
    ms = session["ms"]
    for i in ms.index("mandible"):
        gap = np.min(np.linalg.norm(mesh - ms.positions[i], axis=1))
        assert gap < 0.02, f"{ms.names[i]} is {gap * 1e3:.1f} mm from the mandible surface"


def test_jaw_pose_series_raw_and_filtered(session):
    e = session["entities"]
    for kind in ("raw", "filtered"):
        table = session[kind]
        for group, cols in (("translation", recon.TRANSLATION), ("rotation", recon.ROTATION)):
            series = e[f"/jaw/{group}/{kind}"]
            assert series.num_rows == F
            np.testing.assert_allclose(series.array("Scalars:scalars"), table[list(cols)].to_numpy())
            np.testing.assert_allclose(series.times("time") * 1e-9, table["time_s"], atol=1e-9)


def test_workspace_box_and_table(session):
    e, ws, ref = session["entities"], session["workspace"], session["ms"].reference_point
    box = e["/world/skull/workspace"].static
    lo, hi = ws.loc["min", list(recon.TRANSLATION)].to_numpy(), ws.loc["max", list(recon.TRANSLATION)].to_numpy()
    np.testing.assert_allclose(box["Boxes3D:half_sizes"][0], (hi - lo) / 2e3, **F32)
    np.testing.assert_allclose(box["Boxes3D:centers"][0], ref + (hi + lo) / 2e3, **F32)
    text = e["/workspace/table"].static["TextDocument:text"][0]
    for col in recon.DOF:
        assert f"{ws.loc['min', col]:.1f}" in text and f"{ws.loc['max', col]:.1f}" in text


def test_muscles_follow_the_bones_and_colour_by_length_change(session):
    e = session["entities"]
    lines = e["/world/muscles"]
    assert lines.num_rows == F
    assert lines.static["LineStrips3D:labels"] == ["masseter_left", "masseter_right"]
    strips = np.array(lines.column("LineStrips3D:strips"))  # (F, 2 muscles, 2 points, 3)
    np.testing.assert_allclose(strips[:, :, 0], session["o_w"], **F32)
    np.testing.assert_allclose(strips[:, :, 1], session["i_w"], **F32)
    lengths = e["/muscles/length"]
    np.testing.assert_allclose(lengths.array("Scalars:scalars"), session["lengths"])
    change = e["/muscles/length_change"].array("Scalars:scalars")
    np.testing.assert_allclose(change, 100 * (session["lengths"] / session["lengths"][0] - 1), atol=1e-9)
    colors = np.array(lines.column("LineStrips3D:colors"))  # packed RGBA u32
    red = (colors >> 24) & 0xFF
    f_max = np.argmax(np.abs(change).max(axis=1))
    assert red[0].tolist() == [200, 200]  # at rest: no change, grey
    k = np.argmax(np.abs(change[f_max]))
    # the largest change gets the full colour: red lengthening, blue shortening
    assert red[f_max, k] == (230 if change[f_max, k] > 0 else 40)


@pytest.fixture(scope="module")
def robot_run(tmp_path_factory, data_dir):
    from replay.kinematics import leg_lengths, pose_to_matrix
    from replay.robot import load_robot

    rr.set_strict_mode(True)
    robot = load_robot(data_dir / "robot.toml")
    n, dt = 3001, 0.0005
    t = np.arange(n) * dt
    pose = np.zeros((n, 6))
    pose[:, 2] = 0.1 + 0.008 * np.sin(2 * np.pi * t)
    pose[:, 4] = 0.05 * np.sin(2 * np.pi * t)
    p, R = pose_to_matrix(pose)
    lengths = leg_lengths(robot.base_points, robot.platform_points, p, R)
    forces = np.cos(3 * t[:, None] + np.arange(6))
    force = np.clip(1000 * (pose[:, 2] - 0.104), 0, None)
    run = rob.RobotRun(t, pose, pose[:, 2] + 0.001, pose[:, 2] + 0.0004, lengths, forces, force, np.full(n, 5.0), 0.104)
    path = tmp_path_factory.mktemp("rerun_robot") / "replay.rrd"
    with recording(path, bp.replay_blueprint()) as rec:
        rob.log_robot_run(rec, run, robot.base_points, robot.platform_points, capture_time_offset=2.0)
    return dict(path=path, entities=read_rrd(path), run=run, robot=robot)


def test_robot_series_have_every_step(robot_run):
    e, run = robot_run["entities"], robot_run["run"]
    n = len(run.time_s)
    for path, expected in (("/robot/leg_lengths", run.leg_lengths * 1e3), ("/robot/leg_forces", run.leg_forces),
                           ("/robot/z", np.column_stack([run.reference_z, run.modified_z, run.pose[:, 2]]) * 1e3),
                           ("/robot/force", np.column_stack([run.force_ref, run.force]))):
        series = e[path]
        assert series.num_rows == n
        np.testing.assert_allclose(series.array("Scalars:scalars"), expected)
        np.testing.assert_allclose(series.times("sim_time") * 1e-9, run.time_s, atol=1e-9)
        np.testing.assert_allclose(series.times("time") * 1e-9, run.time_s + 2.0, atol=1e-9)
    assert timelines(robot_run["path"]) == {"sim_time": "duration", "time": "duration"}
    ok, output = verify(robot_run["path"])
    assert ok, output


def test_drawn_legs_are_as_long_as_the_logged_leg_lengths(robot_run):
    """The 3D legs join the base joints to the platform joints carried by the logged pose."""
    e, run, robot = robot_run["entities"], robot_run["run"], robot_run["robot"]
    legs = e["/robot/legs"]
    stride = round(rob.DISPLAY_DT / 0.0005)
    rows = np.arange(0, len(run.time_s), stride)
    assert legs.num_rows == len(rows)
    strips = np.array(legs.column("LineStrips3D:strips"))  # (rows, 6, 2, 3)
    np.testing.assert_allclose(strips[:, :, 0], np.broadcast_to(robot.base_points, (len(rows), 6, 3)), **F32)
    drawn = np.linalg.norm(strips[:, :, 1] - strips[:, :, 0], axis=-1)
    np.testing.assert_allclose(drawn, run.leg_lengths[rows], atol=1e-6)
    platform = e["/robot/platform"]
    assert platform.num_rows == len(rows)
    np.testing.assert_allclose(np.array(platform.column("Transform3D:translation")).reshape(-1, 3),
                               run.pose[rows, :3], **F32)
    assert "/robot/contact_surface" in e
    np.testing.assert_allclose(e["/robot/contact_surface"].static["Boxes3D:centers"][0][2], 0.104, atol=1e-6)
