"""Markers seen by one camera (capture.single_view) against the true markers they were seen from.

Observations are the true markers projected through capture.camera (tests/capture/synthetic.py)
with 0.1 px noise, labelled with their true names (tracking is tested elsewhere); some
markers are hidden from all cameras but one for a while, one from every camera. The
rendered-session test runs the whole chain (capture.synth videos -> reconstruct -> the
pipeline's jaw pose and workspace) and compares the workspace with the truth's.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from capture.camera import Camera, Rig
from capture.reconstruct import load_reconstruct_config, triangulate_labelled
from capture.single_view import body_single_views
from capture.triangulate import triangulate, undistort
from tests.capture.synthetic import chewing_motion, make_rig

NOISE_PX = 0.1


def seen_pixels(rig, truth, seed):
    """(F, C, M, 2) true projections plus NOISE_PX Gaussian noise."""
    px = rig.project(truth).transpose(1, 0, 2, 3)
    return px + np.random.default_rng(seed).normal(0, NOISE_PX, px.shape)


def along_and_across(rig, cameras, points, truth):
    """Error components (m) of points along the ray of the camera that saw each, and across it."""
    centres = np.stack([cam.center for cam in rig])[cameras]
    d = truth - centres
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    err = points - truth
    along = (err * d).sum(axis=1)
    return along, np.linalg.norm(err - along[:, None] * d, axis=1)


def test_one_view_points_against_the_truth(config, marker_set):
    n_frames = 300
    rig = make_rig(3, seed=31)
    truth = chewing_motion(marker_set.positions, marker_set.bodies, n_frames, 60.0, seed=31)
    pixels = seen_pixels(rig, truth, 31)
    name = marker_set.names.index
    jaw_right, forehead_left, chin = name("jaw_right"), name("forehead_left"), name("chin")
    seen_by = np.full((n_frames, len(marker_set)), 3)
    pixels[100:200, 1:, jaw_right] = np.nan      # jaw_right: camera 0 only
    pixels[150:250, :2, forehead_left] = np.nan  # forehead_left: camera 2 only
    pixels[120:130, :, chin] = np.nan            # chin: no camera at all
    seen_by[100:200, jaw_right] = seen_by[150:250, forehead_left] = 1
    seen_by[120:130, chin] = 0
    tri = triangulate_labelled(rig, pixels, config, marker_set.body_indices())
    positions, reproj, n_views = tri.positions, tri.reproj_px, tri.n_views
    # jaw_right in frames 120-129 has one triangulated body-mate (jaw_left) and its own ray:
    # 3 + 2 equations for the pose's 6 unknowns: not fixed, no point
    fixed = seen_by == 1
    fixed[120:130, jaw_right] = False
    assert (n_views[fixed] == 1).all()
    assert np.isnan(positions[~fixed & (seen_by < 2)]).all() and (n_views[~fixed & (seen_by < 2)] == 0).all()
    assert (n_views[seen_by == 3] == 3).all()

    error = np.linalg.norm(positions - truth, axis=-1)
    two_view_rms = np.sqrt(np.mean(error[seen_by == 3] ** 2))
    cams = np.where(np.arange(len(marker_set)) == jaw_right, 0, 2)[np.nonzero(fixed)[1]]
    along, across = along_and_across(rig, cams, positions[fixed], truth[fixed])
    # across its ray a one-view point is as good as its one detection; along it, as good as
    # the body's geometry lets it be (here about the same: 0.07-0.08 mm RMS each way, against
    # 0.07 mm for three-view points); within the 3D target either way
    assert np.sqrt(np.mean(across ** 2)) <= 1.5 * two_view_rms
    assert np.sqrt(np.mean(along ** 2)) <= 2.0 * two_view_rms
    assert np.sqrt(np.mean(error[fixed] ** 2)) <= 0.2e-3
    assert error[fixed].max() < 0.6e-3
    # its reprojection error: its detection against the fitted body's marker, of the noise's size
    assert np.nanmax(reproj[fixed]) < 5 * NOISE_PX


def test_depth_uncertainty_matches_the_spread_of_the_error(config, marker_set):
    # one pose, 400 frames of independent detection noise (after 50 with every marker
    # triangulated: the body's shape): the spread of the one-view point along its ray is
    # what the fit's covariance says (the basis of the criterion)
    rig = make_rig(3, seed=32)
    truth = np.repeat(chewing_motion(marker_set.positions, marker_set.bodies, 1, 60.0, seed=32), 450, axis=0)
    pixels = seen_pixels(rig, truth, 32)
    jaw_left = marker_set.names.index("jaw_left")
    pixels[50:, 1:, jaw_left] = np.nan
    found = single_view_fit(rig, pixels, marker_set, config.single_view, "mandible")
    assert len(found.frame) == 400
    along, _ = along_and_across(rig, found.camera, found.positions, truth[found.frame, found.marker])
    predicted = np.median(found.depth_sd)
    assert np.std(along) == pytest.approx(predicted, rel=0.2)
    assert abs(np.mean(along)) < 3 * predicted / np.sqrt(400) + 5e-6  # no bias beyond noise


def single_view_fit(rig, pixels, marker_set, sv_config, body):
    n_frames, n_cams, n_markers = pixels.shape[:3]
    flat = pixels.transpose(1, 0, 2, 3).reshape(n_cams, -1, 2)
    xn = undistort(rig, flat)
    tri = triangulate(rig, flat, load_reconstruct_config().triangulate, normalized=xn)
    return body_single_views(rig, pixels, xn.reshape(n_cams, n_frames, n_markers, 2).transpose(1, 0, 2, 3),
                             tri.points.reshape(n_frames, n_markers, 3), tri.n_views.reshape(n_frames, n_markers),
                             tri.used.reshape(n_cams, n_frames, n_markers).transpose(1, 0, 2),
                             marker_set.index(body), sv_config)


def looking_at(name, position, target):
    """A 1280x720 pinhole camera at `position` whose optical axis passes through `target`."""
    z = (target - position) / np.linalg.norm(target - position)
    x = np.cross(z, [0.0, 0.0, 1.0] if abs(z[2]) < 0.9 else [1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z])
    return Camera(name, 1280, 720, [[1400, 0, 640], [0, 1400, 360], [0, 0, 1]], np.zeros(5), R, -R @ position)


@pytest.mark.parametrize("direction,kept", [("radial", True), ("tangent", False)])
def test_a_ray_that_does_not_fix_the_point_gives_none(config, marker_set, direction, kept):
    # chin and jaw_left triangulated by three cameras; jaw_right seen only by a fourth camera.
    # The body's pose is fixed but for a rotation about the chin-jaw_left axis, on which
    # jaw_right runs round a circle: a ray across the circle fixes it, a ray along the
    # circle's tangent hardly does.
    base = make_rig(3, seed=33)
    truth = np.repeat(chewing_motion(marker_set.positions, marker_set.bodies, 1, 60.0, seed=33), 350, axis=0)
    name = marker_set.names.index
    a, b, c = truth[0, name("chin")], truth[0, name("jaw_left")], truth[0, name("jaw_right")]
    axis = (b - a) / np.linalg.norm(b - a)
    radial = c - (a + ((c - a) @ axis) * axis)
    radial /= np.linalg.norm(radial)
    towards = radial if direction == "radial" else np.cross(axis, radial)
    rig = Rig(base.cameras + [looking_at("extra", c + 0.5 * towards, c)])
    pixels = seen_pixels(rig, truth, 33)
    pixels[:, 3, :name("jaw_right")] = np.nan     # the extra camera sees jaw_right only,
    pixels[:, 3, name("jaw_right") + 1:] = np.nan
    pixels[:50, 3] = np.nan                       # and only from frame 50
    pixels[50:, :3, name("jaw_right")] = np.nan   # which the others do not see after frame 50
    loose = dataclasses.replace(config.single_view, max_depth_sd_mm=np.inf)
    every = single_view_fit(rig, pixels, marker_set, loose, "mandible")
    along, across = along_and_across(rig, every.camera, every.positions, truth[every.frame, every.marker])
    spread = np.sqrt(np.mean(along ** 2))
    found = single_view_fit(rig, pixels, marker_set, config.single_view, "mandible")
    limit = config.single_view.max_depth_sd_mm * 1e-3
    if kept:
        # the true error along the ray is small, and the point kept in every frame
        assert spread < limit / 3 and len(found.frame) == 300
    else:
        # the true error along the ray is large: a point there would be made up
        assert spread > limit and len(found.frame) == 0


# A short rendered session (capture.synth through `jawlab synth`'s code) with long
# one-camera stretches: two cameras (sample subject 2's pair, 1280x720, 0.5 m), 100 Hz, 3 s,
# three occluder events of 0.3-0.6 s per camera (each hides one marker from one camera).
ONE_CAMERA_SUBJECT = """
subject = "T3"
seed = 1
[session]
duration_s = 3.0
[motion]
rest_s = 0.8
strokes = ["grind", "clench"]
period_s = 0.7
[render]
occlusions_per_camera = 3
occlusion_s = [0.3, 0.6]
[calibration]
frames = 4
[rig]
cameras = ["left", "right"]
azimuth_deg = [8.0, -15.0]
elevation_deg = [12.0, -6.0]
focal_px = [1395.0, 1408.0]
principal_offset_px = [[-3.0, 4.0], [5.0, -2.0]]
distortion = [[-0.11, 0.08, 0.0003, -0.0002, 0.0], [-0.12, 0.10, -0.0004, 0.0003, 0.0]]
"""


def test_rendered_session_with_one_camera_stretches(tmp_path, data_dir):
    from pipeline import filters, muscles, workspace
    from pipeline.process import process_markers
    from pipeline.process_config import load_processing_config
    from pipeline.session import load_session
    from pipeline.synth_session import synthesize
    from capture.reconstruct import reconstruct_views

    (tmp_path / "subject.toml").write_text(ONE_CAMERA_SUBJECT)
    truth = synthesize(tmp_path / "subject.toml", tmp_path / "session")
    session = load_session(tmp_path / "session")
    result = reconstruct_views(session.videos, truth.rig, session.marker_set)
    traj = result.trajectories
    one = truth.visible.sum(axis=1) == 1
    assert one[:, session.marker_set.index("skull")].any() and one[:, session.marker_set.index("mandible")].any()

    # every one-view point has its one true observation behind it, and is near the truth
    single = traj.n_views == 1
    assert single.sum() >= 0.95 * one.sum()
    labelled = np.isfinite(result.pixels[..., 0])
    assert (labelled.sum(axis=1)[single] == 1).all()
    assert ((truth.visible & labelled).sum(axis=1)[single] == 1).all()
    error = np.linalg.norm(traj.positions - truth.markers.positions, axis=-1)
    assert np.sqrt(np.mean(error[single] ** 2)) <= 0.2e-3 and error[single].max() < 1e-3
    assert np.isnan(traj.positions[truth.visible.sum(axis=1) == 0]).all()

    # the pipeline's workspace against the table of the complete truth under the same filter:
    # within 0.5 mm and 0.3 deg (issue 5), with the paper's 200-sample moving average
    # (processing.toml) and with the 9 samples the sample sessions use at 100 Hz
    muscle_set = muscles.load_muscles(data_dir / "muscles.toml")
    for window in (load_processing_config().window_samples, 9):
        config = dataclasses.replace(load_processing_config(), window_samples=window)
        processed = process_markers(traj, session.marker_set, muscle_set, config, "one-camera session",
                                    session.rest_s)
        expected = workspace.workspace(filters.moving_average(truth.jaw_pose, window)).to_numpy()
        got = processed.workspace.to_numpy()
        assert np.isfinite(processed.jaw.pose_raw).all()
        assert np.abs(got - expected)[:, :3].max() <= 0.5 and np.abs(got - expected)[:, 3:].max() <= 0.3
        # (without the one-view points those frames would have no pose, and the table would miss)
        holes = np.where(one.any(axis=1)[:, None], np.nan, truth.jaw_pose)
        without = workspace.workspace(filters.moving_average(holes, window)).to_numpy()
        assert np.abs(without - expected)[:, :3].max() > 0.5 or np.abs(without - expected)[:, 3:].max() > 0.3
