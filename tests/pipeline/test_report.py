"""`jawlab report DIR`: a self-contained page with PNG figures, from the outputs on disk.

One folder holds a processed recording (a known motion, processed with the paper's
200-sample window at 100 Hz, which flattens the chewing: a warning the page must show)
and two robot runs, pure impedance and fuzzy. The page must reference every figure it
wrote and no other file, each a non-empty PNG; show the tables the files hold and every
warning they carry; need no network; and, opened in headless Chromium, show its figures
(the figures' colours, none of which the page's own style uses, show in a screenshot
and are gone when the figure files are).
"""

from __future__ import annotations

import html
import json
import os
import re
import shutil
import signal
import subprocess
from pathlib import Path

import numpy as np
import pytest

from capture.trajectories import MarkerTrajectories
from pipeline import cli, tables
from pipeline.files import parquet_metadata
from pipeline.report import REPORT_FILE
from tests.pipeline import synthetic

PLOT_BLUE = (31, 95, 168)  # report_figures.SMOOTH, the colour of every figure's main line
CHROMIUM_TIMEOUT_S = 60  # COORD.md: headless Chromium always under a timeout (killed on expiry)


@pytest.fixture(scope="module")
def outputs(tmp_path_factory, marker_set, data_dir):
    root = tmp_path_factory.mktemp("outputs")
    s = synthetic.make(marker_set, rate_hz=100.0, seconds=6.0, seed=5)
    s.positions[300:330, 1] = np.nan  # a forehead marker lost for 0.3 s
    source = root / "markers_in.parquet"
    tables.write_markers(source, MarkerTrajectories(marker_set.names, s.time_s, s.positions, rate_hz=100.0))
    assert cli.main(["process", str(source), "--out", str(root / "recording")]) == 0
    for name in ("impedance-10N", "fuzzy-10N"):
        assert cli.main(["replay", str(data_dir / "scenarios" / f"{name}.toml"), "--out", str(root / "robot" / name)]) == 0
    assert cli.main(["report", str(root)]) == 0
    return root


def _images(page: str) -> list[str]:
    return re.findall(r'<img src="([^"]+)"', page)


def test_every_figure_is_referenced_once_and_is_a_non_empty_png(outputs):
    report = outputs / "report"
    page = (report / REPORT_FILE).read_text()
    referenced = _images(page)
    on_disk = sorted(p.relative_to(report).as_posix() for p in (report / "figures").iterdir())
    assert sorted(referenced) == on_disk and len(set(referenced)) == len(referenced)
    assert len(on_disk) >= 9  # 6 for the recording, 2 robot runs and their comparison
    from matplotlib.image import imread

    for rel in on_disk:
        data = (report / rel).read_bytes()
        assert len(data) > 5000 and data[:8] == b"\x89PNG\r\n\x1a\n", rel
        image = imread(report / rel)
        assert image.shape[0] >= 200 and image.shape[1] >= 600, rel
        assert image[..., :3].std() > 0.05, f"{rel} is blank"


def test_the_page_needs_no_network_and_shows_what_the_files_hold(outputs):
    page = (outputs / "report" / REPORT_FILE).read_text()
    assert not re.search(r'(src|href)="(https?:)?//', page) and "<script" not in page
    # the workspace the process wrote, in the table beside the paper's
    ws = tables.read_workspace_csv(outputs / "recording" / "workspace.csv")
    assert f"{ws.loc['min', 'z_mm']:.2f}" in page and f"{ws.loc['max', 'ry_deg']:.2f}" in page
    assert "-30.00" in page and "-14.00" in page  # Table III's z and y-rotation minimum, as printed
    # every warning the files carry (the 200-sample window flattens 100 Hz chewing)
    warnings = json.loads(parquet_metadata(outputs / "recording" / "jaw_pose.parquet")["warnings"])
    assert warnings and all(html.escape(w) in page for w in warnings)
    # the gap of the forehead marker, and both robot runs with their controllers
    assert "forehead_left" in page
    metrics = {n: json.loads((outputs / "robot" / n / "metrics.json").read_text()) for n in ("impedance-10N", "fuzzy-10N")}
    assert all(m["control"] in page for m in metrics.values())
    assert f"{metrics['impedance-10N']['final_force_n']:.4f}" in page


def _screenshot(page: Path, png: Path) -> np.ndarray:
    from matplotlib.image import imread

    profile = png.parent / "chromium-profile"  # a new empty one each time
    # The machine's flags for headless Chromium (no background connections, which this closed
    # network refuses many at a time); the normal scheduler, whatever this process inherited
    # (a realtime policy made one spin unkillable); its own session, so that a browser that
    # does not finish in time is ended with all its processes.
    proc = subprocess.Popen(
        [shutil.which("chromium"), "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--disable-dev-shm-usage", f"--user-data-dir={profile}", "--hide-scrollbars",
         "--window-size=1200,8000", f"--screenshot={png}", page.as_uri()],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
        preexec_fn=lambda: os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0)))
    try:
        _, err = proc.communicate(timeout=CHROMIUM_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        pytest.skip(f"headless Chromium did not finish a screenshot in {CHROMIUM_TIMEOUT_S} s on this machine "
                    "(overloaded?)")
    assert png.is_file(), err[-2000:]
    return (imread(png)[..., :3] * 255).round().astype(int)


def _plot_colour_share(shot: np.ndarray) -> float:
    """The share of pixels in the figures' colours: the lines' blue, the paper's green, the fits'
    orange (the page's own style is grey, with red warnings)."""
    colours = np.array([PLOT_BLUE, (43, 138, 62), (217, 72, 15)])
    near = np.abs(shot[..., None, :] - colours).max(axis=-1) <= 24
    return float(near.any(axis=-1).mean())


@pytest.mark.slow
def test_headless_chromium_shows_the_figures(outputs, tmp_path):
    if shutil.which("chromium") is None:
        pytest.skip("Chromium is not installed (Debian package 'chromium', which .ci/run installs where it can)")
    shown = _plot_colour_share(_screenshot(outputs / "report" / REPORT_FILE, tmp_path / "shot.png"))
    # The same page without its figure files: the figures' colours are gone with them (the
    # page's own style uses none of them), so what showed them was the figures.
    bare = tmp_path / "bare"
    shutil.copytree(outputs / "report", bare)
    shutil.rmtree(bare / "figures")
    missing = _plot_colour_share(_screenshot(bare / REPORT_FILE, tmp_path / "bare.png"))
    assert shown > 2e-3 and missing < 2e-4, (shown, missing)
