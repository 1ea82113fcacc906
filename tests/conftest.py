"""Shared fixtures: paths to the project's data and the shared real data; Rerun strict mode."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SHARED = ROOT.parent / "shared"

# Bad Rerun data must raise in tests, not warn and vanish.
os.environ.setdefault("RERUN_STRICT", "1")


@pytest.fixture(scope="session")
def data_dir() -> Path:
    return ROOT / "data"


@pytest.fixture(scope="session")
def marker_set(data_dir):
    """The default marker set, data/markers.toml."""
    from capture.markerset import load_marker_set

    return load_marker_set(data_dir / "markers.toml")


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """../shared/data: the real recordings and the published jaw model."""
    path = SHARED / "data"
    if not path.is_dir():
        pytest.fail(f"shared data not found at {path}: it must sit beside the project (../shared)")
    return path


# A small synthetic session for everyone's tests (capture.synth through `jawlab synth`'s code):
# the default rig of data/synth.toml (3 cameras, 1280x720, 0.5 m, -35/0/+35 deg), 100 Hz, 2 s
# (rest 0.8 s, then clenching and grinding), 24 board frames. About 5 s to render, once per run.
RENDERED_SUBJECT = """
subject = "T1"
seed = 7
[session]
duration_s = 2.0
[motion]
rest_s = 0.8
strokes = ["clench", "grind"]
period_s = 0.6
[calibration]
frames = 24
"""


@pytest.fixture(scope="session")
def rendered_session(tmp_path_factory):
    """(folder, truth): a rendered session folder and its capture.synth.session.SessionTruth.

    Treat the folder as read-only (it is shared by every test of the run): copy it
    (shutil.copytree) before calibrating or writing into it.
    """
    from types import SimpleNamespace

    from pipeline.synth_session import synthesize

    root = tmp_path_factory.mktemp("rendered_session")
    subject = root / "subject.toml"
    subject.write_text(RENDERED_SUBJECT)
    truth = synthesize(subject, root / "session")
    return SimpleNamespace(folder=root / "session", truth=truth)
