"""Compare `jawlab process` output with a synthetic session's truth (a tool, not a test).

    .venv/bin/python -m tests.pipeline.compare_truth SESSION [OUT]

prints the raw jaw pose's RMS error per DOF (mm, deg) over the frames with a pose, the
workspace table's largest differences against the truth smoothed by the same moving
average as the process's (on all frames, and on the frames where the pipeline has a pose), and the
markers' 3D error.
"""

from __future__ import annotations

import sys
import tomllib
from pathlib import Path

import numpy as np

from pipeline import filters, tables, workspace
from pipeline.process_config import load_processing_config, with_overrides


def main(argv: list[str]) -> int:
    session = Path(argv[0])
    out = Path(argv[1]) if len(argv) > 1 else session / "out"
    _, truth = tables.read_jaw_pose(session / "truth/jaw_pose.parquet")
    _, raw = tables.read_jaw_pose(out / "jaw_pose_raw.parquet")
    ok = np.isfinite(raw).all(axis=1)
    rms = np.sqrt(np.mean((raw[ok] - truth[ok]) ** 2, axis=0))
    print(f"jaw pose RMS error (x, y, z mm; rx, ry, rz deg): {np.round(rms[:3] * 1e3, 3).tolist()} "
          f"{np.round(np.degrees(rms[3:]), 3).tolist()}; {int((~ok).sum())} of {ok.size} frames without a pose")
    # the session's own [processing] table over processing.toml, as `jawlab process` used it
    overrides = tomllib.loads((session / "session.toml").read_text()).get("processing", {})
    window = with_overrides(load_processing_config(), overrides, session / "session.toml").window_samples
    got = tables.read_workspace_csv(out / "workspace.csv").to_numpy()
    for label, t in (("all truth frames", truth), ("the frames with a pose", np.where(ok[:, None], truth, np.nan))):
        diff = np.abs(got - workspace.workspace(filters.moving_average(t, window)).to_numpy())
        print(f"workspace vs the truth's (same {window}-sample moving average, {label}): largest difference "
              f"{diff[:, :3].max():.3f} mm, {diff[:, 3:].max():.3f} deg")
    m, mt = tables.read_markers(out / "markers.parquet"), tables.read_markers(session / "truth/markers.parquet")
    err = np.linalg.norm(m.positions - mt.positions, axis=-1) * 1e3
    print("marker 3D error median (mm): " + ", ".join(f"{n} {e:.3f}" for n, e in zip(m.names, np.nanmedian(err, 0))))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
