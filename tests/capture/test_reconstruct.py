"""Videos + calibrated rig + marker set -> 3D markers, against the motion the videos were made from."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from capture.camera import Camera, Rig
from capture.reconstruct import load_reconstruct_config, reconstruct, reconstruct_views
from capture.video import write_video
from jawcore.errors import InputError
from tests.capture.synthetic import chewing_motion, make_rig, render_frames

N_FRAMES = 150
RATE = 60.0


@pytest.fixture(scope="module")
def drawn_session(tmp_path_factory, marker_set):
    """Three 1280x720 cameras 0.5 m from a chewing face (drawn here, not by capture.synth),
    AV1 videos, the true marker positions. Each camera's image has two still bright streaks
    (reflections that are not markers)."""
    folder = tmp_path_factory.mktemp("drawn")
    rig = make_rig(3, seed=21)
    truth = chewing_motion(marker_set.positions, marker_set.bodies, N_FRAMES, RATE, rest_s=0.3, seed=21)
    # markers pass behind an occluder in camera 1 for a while: gone from that view
    hidden = truth.copy()
    hidden[60:90, marker_set.names.index("jaw_right")] = np.nan
    videos = {}
    for c, cam in enumerate(rig):
        positions = hidden if c == 1 else truth
        videos[cam.name] = folder / f"{cam.name}.mp4"
        write_video(videos[cam.name], render_frames(cam, positions, seed=c), RATE)
    return rig, videos, truth


def test_reconstructs_the_true_motion(drawn_session, marker_set):
    rig, videos, truth = drawn_session
    result = reconstruct_views(videos, rig, marker_set)
    traj = result.trajectories
    assert traj.names == marker_set.names
    assert traj.positions.shape == (N_FRAMES, len(marker_set), 3)
    assert traj.rate_hz == pytest.approx(RATE)
    np.testing.assert_allclose(traj.time_s, np.arange(N_FRAMES) / RATE, atol=1e-6)
    error = np.linalg.norm(traj.positions - truth, axis=-1)
    # every marker reconstructed in every frame (all are seen by >= 2 cameras) and right
    assert np.isfinite(error).all()
    assert error.max() < 1e-3
    assert np.sqrt(np.mean(error ** 2)) <= 0.2e-3
    jaw_right = marker_set.names.index("jaw_right")
    assert (traj.n_views[60:90, jaw_right] == 2).all() and (traj.n_views >= 2).all()
    # a view is dropped only where it disagrees with the others beyond the data's own noise
    # (capture.robust): rarely on these clean pictures, and it says so
    assert (traj.n_views[:60] == 3).mean() >= 0.95
    counts = result.view_counts()
    assert counts[..., 4:].sum() == (traj.n_views[:60] < 3).sum() + (traj.n_views[60:] < 3).sum() - 30
    assert np.nanmax(traj.reproj_px) < 1.0
    # the labelled 2D detections are each marker's own image in each view
    true_px = rig.project(truth).transpose(1, 0, 2, 3)
    seen = np.isfinite(result.pixels[..., 0])
    assert np.linalg.norm(result.pixels - true_px, axis=-1)[seen].max() < 1.0
    assert not seen[60:90, 1, jaw_right].any()


def test_accepts_paths_in_rig_order(drawn_session, marker_set):
    rig, videos, truth = drawn_session
    short = type(rig)(rig.cameras[:2])
    traj = reconstruct([videos[c.name] for c in short], short, marker_set)
    error = np.linalg.norm(traj.positions - truth, axis=-1)
    jaw_right = marker_set.names.index("jaw_right")
    one = np.zeros_like(error, dtype=bool)
    one[60:90, jaw_right] = True
    # only camera 0 sees it then: a point on that camera's ray, where the mandible's other
    # two (triangulated) markers put it (capture.single_view), worse along the ray
    assert (traj.n_views[one] == 1).all() and (traj.n_views[~one] == 2).all()
    assert error[one].max() < 1e-3 and np.sqrt(np.mean(error[one] ** 2)) <= 0.3e-3
    assert error[~one].max() < 1e-3


def test_one_camera_is_refused(drawn_session, marker_set):
    rig, videos, _ = drawn_session
    one = type(rig)(rig.cameras[:1])
    with pytest.raises(InputError, match="at least two cameras"):
        reconstruct({one[0].name: videos[one[0].name]}, one, marker_set)


def test_calibration_of_another_size_is_refused(drawn_session, marker_set):
    rig, videos, _ = drawn_session
    cams = [Camera(c.name, 1920, 1080, c.K, c.dist, c.R, c.t) for c in rig]
    with pytest.raises(InputError, match="1280x720.*1920x1080"):
        reconstruct(videos, Rig(cams), marker_set)


def test_different_frame_counts_are_refused(drawn_session, marker_set, tmp_path):
    rig, videos, truth = drawn_session
    shorter = dict(videos)
    name = rig[2].name
    shorter[name] = tmp_path / "short.mp4"
    write_video(shorter[name], render_frames(rig[2], truth[:100], seed=2), RATE)
    with pytest.raises(InputError, match="short.mp4: 100 frames"):
        reconstruct(shorter, rig, marker_set)


def test_missing_and_unreadable_videos_are_refused(drawn_session, marker_set, tmp_path):
    rig, videos, _ = drawn_session
    partial = {k: v for k, v in videos.items() if k != rig[1].name}
    with pytest.raises(InputError, match=rig[1].name):
        reconstruct(partial, rig, marker_set)
    broken = dict(videos)
    broken[rig[0].name] = tmp_path / "broken.mp4"
    broken[rig[0].name].write_bytes(os.urandom(5000))
    with pytest.raises(InputError, match="broken.mp4"):
        reconstruct(broken, rig, marker_set)


def test_a_scene_without_the_marker_set_is_refused(drawn_session, marker_set, tmp_path):
    rig, _, _ = drawn_session
    cloud = np.random.default_rng(3).uniform(-0.05, 0.05, (30, 4, 3))
    videos = {}
    for c, cam in enumerate(rig):
        videos[cam.name] = tmp_path / f"{cam.name}.mp4"
        write_video(videos[cam.name], render_frames(cam, np.repeat(cloud[:1], 30, axis=0), seed=c), RATE)
    with pytest.raises(InputError, match="never found"):
        reconstruct(videos, rig, marker_set)


def test_memory_does_not_grow_with_the_length(drawn_session, data_dir, tmp_path):
    # peak traced memory (numpy and Python allocations) of reconstructing the first half of
    # the session vs all of it, each in a fresh interpreter
    rig, videos, truth = drawn_session
    half = {}
    for c, cam in enumerate(rig):
        half[cam.name] = tmp_path / f"{cam.name}.mp4"
        write_video(half[cam.name], render_frames(cam, truth[: N_FRAMES // 2], seed=c), RATE)
    rig_toml = tmp_path / "cameras.toml"
    rig_toml.write_text(rig.to_toml())
    script = textwrap.dedent("""
        import sys, tracemalloc
        from capture.camera import Rig
        from capture.markerset import load_marker_set
        from capture.reconstruct import reconstruct
        rig = Rig.from_toml(sys.argv[1])
        ms = load_marker_set(sys.argv[2])
        videos = dict(zip(rig.names, sys.argv[3:]))
        tracemalloc.start()
        reconstruct(videos, rig, ms)
        print(tracemalloc.get_traced_memory()[1])
    """)
    def peak(v):
        out = subprocess.run([sys.executable, "-c", script, str(rig_toml), str(data_dir / "markers.toml"),
                              *[str(v[n]) for n in rig.names]], capture_output=True, text=True, check=True,
                             cwd=os.path.dirname(os.path.dirname(os.path.dirname(__file__))))
        return int(out.stdout.split()[-1])
    assert peak(videos) <= 1.1 * peak(half)


@pytest.mark.parametrize("text,words", [
    ("[detect]\nmin_contrst = 30\n", "unknown key 'detect.min_contrst' (did you mean 'detect.min_contrast'?)"),
    ("[track]\ngate_px = 'wide'\n", "track.gate_px: must be a finite number"),
    ("[triangulate]\nreweight_iterations = 1.5\n", "triangulate.reweight_iterations: must be an integer"),
    ("detect = 3\n", "'detect' must be a table"),
])
def test_settings_file_errors(tmp_path, text, words):
    # a user's settings file over data/reconstruct.toml, read strictly
    bad = tmp_path / "reconstruct.toml"
    bad.write_text(text)
    with pytest.raises(InputError) as info:
        load_reconstruct_config(bad)
    assert str(info.value).startswith(str(bad)) and words in str(info.value)


def test_settings_file_over_the_shipped_one(tmp_path):
    user = tmp_path / "reconstruct.toml"
    user.write_text("[track]\ngate_px = 9.5\n")
    config = load_reconstruct_config(user)
    assert config.track.gate_px == 9.5
    assert config.detect == load_reconstruct_config().detect


# --- rendered sessions (capture.synth through `jawlab synth`): the rig of data/synth.toml,
# three 1280x720 cameras (f ~ 1400 px) 0.5 m from the face at -35/0/+35 deg, 100 Hz, AV1

HARD_SUBJECT = """
subject = "T2"
seed = 31
[session]
duration_s = 3.0
[motion]
rest_s = 0.6
strokes = ["grind", "clench"]
period_s = 0.7
[render]
occlusions_per_camera = 8
occlusion_s = [0.05, 0.5]
static_reflections = 8
transient_reflections = 30
[calibration]
frames = 12
"""


def rendered_scores(result, truth):
    """Fraction of (frame, marker) seen by >= 2 cameras reconstructed as the right marker,
    3D RMS error there (m), and fraction of labelled 2D detections that are not their marker."""
    error = np.linalg.norm(result.trajectories.positions - truth.markers.positions, axis=-1)
    need = truth.visible.sum(axis=1) >= 2
    correct = ((error < 2e-3) & need).sum() / need.sum()
    rms = np.sqrt(np.nanmean(error[need] ** 2))
    labelled = np.isfinite(result.pixels[..., 0])
    off = np.linalg.norm(result.pixels - truth.pixels, axis=-1)
    wrong = (labelled & (~truth.visible | (off > 1.0))).sum() / labelled.sum()
    return correct, rms, wrong


@pytest.fixture(scope="module")
def hard_session(tmp_path_factory):
    """A session with many occlusions and reflections (8 occlusion events, 8 static and 30
    transient reflections per camera), rendered here."""
    from types import SimpleNamespace

    from pipeline.synth_session import synthesize

    root = tmp_path_factory.mktemp("hard_session")
    (root / "subject.toml").write_text(HARD_SUBJECT)
    truth = synthesize(root / "subject.toml", root / "session")
    return SimpleNamespace(folder=root / "session", truth=truth)


@pytest.mark.parametrize("which", ["rendered_session", "hard_session"])
def test_rendered_sessions_with_the_true_rig(which, request):
    from pipeline.session import load_session

    rendered = request.getfixturevalue(which)
    session = load_session(rendered.folder)
    truth = rendered.truth
    assert truth.occluded.any()           # markers hidden behind occluders in some views
    assert truth.spurious.shape[0] > 0    # reflections in the pictures
    result = reconstruct_views(session.videos, truth.rig, session.marker_set)
    np.testing.assert_allclose(result.trajectories.time_s, truth.time_s, atol=1e-6)
    correct, rms, wrong = rendered_scores(result, truth)
    assert correct >= 0.995
    assert rms <= 0.2e-3
    assert wrong <= 0.005


def test_rendered_session_calibrated_by_the_pipeline(rendered_session, tmp_path):
    # the whole chain: board footage -> cameras.toml (pipeline.calibrate_session) -> markers
    import shutil

    from pipeline.calibrate_session import calibrate
    from pipeline.session import load_session

    folder = tmp_path / "session"
    shutil.copytree(rendered_session.folder, folder)
    calibrate(load_session(folder))
    session = load_session(folder)
    assert session.calibrated
    traj = reconstruct(session)  # a session object: its videos, rig and marker set
    error = np.linalg.norm(traj.positions - rendered_session.truth.markers.positions, axis=-1)
    need = rendered_session.truth.visible.sum(axis=1) >= 2
    assert ((error < 2e-3) & need).sum() / need.sum() >= 0.995
    assert np.sqrt(np.nanmean(error[need] ** 2)) <= 0.2e-3
