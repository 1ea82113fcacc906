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


def errors(session: Path, out: Path) -> dict:
    """`out` (a `jawlab process` folder of `session`) against the session's truth: "pose_rms"
    (6,) raw jaw pose RMS per DOF over the frames with a pose (m, rad), "frames", "no_pose"
    (frames without one), "window" (samples), "workspace" {label: (mm, deg) largest
    differences of the workspace table against the truth's smoothed alike}, "marker_mm"
    {name: median 3D error}."""
    _, truth = tables.read_jaw_pose(session / "truth/jaw_pose.parquet")
    _, raw = tables.read_jaw_pose(out / "jaw_pose_raw.parquet")
    ok = np.isfinite(raw).all(axis=1)
    rms = np.sqrt(np.mean((raw[ok] - truth[ok]) ** 2, axis=0))
    # the session's own [processing] table over processing.toml, as `jawlab process` used it
    overrides = tomllib.loads((session / "session.toml").read_text()).get("processing", {})
    window = with_overrides(load_processing_config(), overrides, session / "session.toml").window_samples
    got = tables.read_workspace_csv(out / "workspace.csv").to_numpy()
    space = {}
    for label, t in (("all truth frames", truth), ("the frames with a pose", np.where(ok[:, None], truth, np.nan))):
        diff = np.abs(got - workspace.workspace(filters.moving_average(t, window)).to_numpy())
        space[label] = (float(diff[:, :3].max()), float(diff[:, 3:].max()))
    m, mt = tables.read_markers(out / "markers.parquet"), tables.read_markers(session / "truth/markers.parquet")
    err = np.linalg.norm(m.positions - mt.positions, axis=-1) * 1e3
    return {"pose_rms": rms, "frames": int(ok.size), "no_pose": int((~ok).sum()), "window": window,
            "workspace": space, "marker_mm": dict(zip(m.names, np.nanmedian(err, 0).tolist()))}


def main(argv: list[str]) -> int:
    session = Path(argv[0])
    out = Path(argv[1]) if len(argv) > 1 else session / "out"
    e = errors(session, out)
    rms = e["pose_rms"]
    print(f"jaw pose RMS error (x, y, z mm; rx, ry, rz deg): {np.round(rms[:3] * 1e3, 3).tolist()} "
          f"{np.round(np.degrees(rms[3:]), 3).tolist()}; {e['no_pose']} of {e['frames']} frames without a pose")
    for label, (mm, deg) in e["workspace"].items():
        print(f"workspace vs the truth's (same {e['window']}-sample moving average, {label}): largest difference "
              f"{mm:.3f} mm, {deg:.3f} deg")
    print("marker 3D error median (mm): " + ", ".join(f"{n} {v:.3f}" for n, v in e["marker_mm"].items()))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
