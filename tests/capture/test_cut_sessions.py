"""A rendered session with markers partly hidden in one view (the virtual rig's [[render.cuts]]),
reconstructed with the rig's true cameras and processed, against the rig's truth and against
the same session unhidden: tests/conftest.py's rendered_session, whose subject this one is with
the cuts added (the same seed: the same motion, placement and noise but for the cut discs).

forehead_left is 20 % hidden in cam1 for the whole record (an edge across its disc: plain
triangulation puts it 0.19 mm off, docs/capture.md), the chin 30 % hidden in cam2, on and off
(an intermittent cut). Issue 16 asks: the hidden marker's 3D error at most 0.05 mm above the
unhidden case, and the jaw pose within 0.2 mm / 0.1 deg RMS.
"""

from __future__ import annotations

import html
import re
from dataclasses import replace

import numpy as np
import pytest

from capture.reconstruct import reconstruct_views
from capture.robust import DROP_INCONSISTENT, USED
from tests.conftest import RENDERED_SUBJECT

CUTS = """
[[render.cuts]]
marker = "forehead_left"
camera = "cam1"
fraction = 0.2
angle_deg = -60.0

[[render.cuts]]
marker = "chin"
camera = "cam2"
fraction = 0.3
angle_deg = 120.0
blink_s = [0.3, 0.2]
"""


def _measured(folder, truth):
    """(reconstruction, per-marker 3D RMS error mm, jaw pose RMS error per DOF (mm, deg), frames
    without a pose) of a rendered session, reconstructed with the rig's true cameras."""
    from pipeline.inputs import in_memory
    from pipeline.process import run_stages
    from pipeline.process_config import load_processing_config
    from pipeline.session import load_session

    session = load_session(folder)
    views = reconstruct_views(session.videos, truth.rig, session.marker_set)
    error = np.linalg.norm(views.trajectories.positions - truth.markers.positions, axis=-1) * 1e3
    config = load_processing_config()
    result = run_stages(in_memory(views.trajectories, session.marker_set, str(folder), rest=session.rest_s,
                                  config=config), config)
    pose = result.jaw.pose_raw
    ok = np.isfinite(pose).all(axis=1)
    rms = np.sqrt(np.mean((pose[ok] - truth.jaw_pose[ok]) ** 2, axis=0))
    # as `jawlab process` has it from a session folder: with the reconstruction's views
    result = replace(result, input=replace(result.input, reconstruction=views))
    return (views, np.sqrt(np.nanmean(error ** 2, axis=0)), np.r_[rms[:3] * 1e3, np.degrees(rms[3:])],
            int((~ok).sum()), result)


@pytest.fixture(scope="module")
def cut_and_unhidden(tmp_path_factory, rendered_session):
    from pipeline.synth_session import synthesize

    root = tmp_path_factory.mktemp("cut_session")
    subject = root / "subject.toml"
    subject.write_text(RENDERED_SUBJECT + CUTS)
    truth = synthesize(subject, root / "session")
    assert (truth.cut > 0).any(axis=0).sum() == 2          # the two cut views, nothing else
    return _measured(root / "session", truth), _measured(rendered_session.folder, rendered_session.truth), truth


def test_a_marker_partly_hidden_in_one_view_costs_at_most_50_um(cut_and_unhidden):
    (views, cut_rms, *_), (_, unhidden_rms, *_), truth = cut_and_unhidden
    names = list(views.trajectories.names)
    for name in ("forehead_left", "chin"):
        m = names.index(name)
        assert cut_rms[m] <= unhidden_rms[m] + 0.05, (name, cut_rms[m], unhidden_rms[m])
    # the cut view of forehead_left is the one left out (the others are used)
    fl, cam1 = names.index("forehead_left"), views.camera_names.index("cam1")
    cut_frames = truth.cut[:, cam1, fl] > 0
    assert (views.view_status[cut_frames, cam1, fl] == DROP_INCONSISTENT).mean() > 0.9
    others = [c for c in range(len(views.camera_names)) if c != cam1]
    assert (views.view_status[cut_frames][:, others, fl] == USED).mean() > 0.9


def test_the_jaw_pose_stays_within_the_target(cut_and_unhidden):
    (_, _, pose_rms, no_pose, _), _, _ = cut_and_unhidden
    assert no_pose == 0
    assert (pose_rms[:3] <= 0.2).all() and (pose_rms[3:] <= 0.1).all(), pose_rms


def test_the_report_and_the_recording_say_how_often_each_view_was_dropped_and_why(cut_and_unhidden, tmp_path):
    # issue 16, item 6: per marker and camera, the frames whose view was down-weighted or
    # dropped and why, in the printed report, process.rrd's report panel and report.html
    from pipeline.process_report import report_lines, write_outputs
    from pipeline.report import REPORT_FILE, report
    from pipeline.rerun_log.session import report_markdown

    (views, _, _, _, result), _, truth = cut_and_unhidden
    lines = report_lines(result)
    line = next(x.strip() for x in lines if x.strip().startswith("forehead_left in cam1:"))
    dropped = int(re.search(r"dropped: inconsistent (\d+)", line).group(1))
    cut = int((truth.cut[:, views.camera_names.index("cam1"), views.trajectories.names.index("forehead_left")] > 0).sum())
    assert 0.9 * cut <= dropped <= cut, (line, cut)        # the truth: how many frames the edge cut it
    assert line in report_markdown(result, None, lines)   # process.rrd's report panel
    write_outputs(result, tmp_path / "recording")
    report(tmp_path, tmp_path / "report")
    assert html.escape(line) in (tmp_path / "report" / REPORT_FILE).read_text()
