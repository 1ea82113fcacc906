"""The jaw pose from a QTM 6DOF export of skull and mandible (pipeline.six_dof), against the
virtual rig's truth: the truth's skull and mandible poses written as QTM writes a 6D TSV
(column-major Rot[0..8], Roll/Pitch/Yaw as Rx Ry Rz, mm, CRLF, a tab at each line's end)."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from capture.formats import read_marker_file
from capture.markerset import load_marker_set
from pipeline import tables
from pipeline.jaw import pose_to_transform, rest_mask
from pipeline.paths import DEFAULT_MARKER_SET
from pipeline.six_dof import jaw_pose_from_bodies


def qtm_6d_tsv(time_s: np.ndarray, bodies: dict[str, tuple[np.ndarray, np.ndarray]], rate_hz: float) -> str:
    """A QTM 6D TSV export of body-to-world poses (R (F, 3, 3), t (F, 3) m) per body name."""
    n = len(time_s)
    lines = [f"NO_OF_FRAMES\t{n}", "NO_OF_CAMERAS\t3", f"NO_OF_BODIES\t{len(bodies)}", f"FREQUENCY\t{rate_hz:g}",
             "NO_OF_ANALOG\t0", "ANALOG_FREQUENCY\t0", "DESCRIPTION\t--",
             "TIME_STAMP\t2026-01-01, 12:00:00\t100.0", "DATA_INCLUDED\t6D", "BODY_NAMES\t" + "\t".join(bodies)]
    cols = ["Frame", "Time"]
    for name in bodies:
        cols += [f"{name} X", "Y", "Z", "Roll", "Pitch", "Yaw", "Residual"] + [f"Rot[{k}]" for k in range(9)]
    lines.append("\t".join(cols))
    for f in range(n):
        cells = [str(f + 1), f"{time_s[f]:.5f}"]
        for R, t in bodies.values():
            angles = Rotation.from_matrix(R[f]).as_euler("XYZ", degrees=True)
            cells += [f"{v:.9f}" for v in t[f] * 1e3] + [f"{v:.6f}" for v in angles] + ["0.5"]
            cells += [f"{v:.12f}" for v in R[f].ravel(order="F")]  # column by column
        lines.append("\t".join(cells))
    return "".join(line + "\t\r\n" for line in lines)


def test_qtm_6dof_of_the_truth_gives_the_truths_jaw_pose(rendered_session, tmp_path):
    truth_dir = rendered_session.folder / "truth"
    time_s, jaw = tables.read_jaw_pose(truth_dir / "jaw_pose.parquet")
    _, head = tables.read_jaw_pose(truth_dir / "head_pose.parquet")
    reference = load_marker_set(DEFAULT_MARKER_SET).reference_point  # the rig's truth is about it
    R_H = Rotation.from_euler("xyz", head[:, 3:]).as_matrix()
    t_H = head[:, :3]
    R_J, t_J = pose_to_transform(jaw, reference)             # {M} in {H}
    R_M, t_M = R_H @ R_J, t_H + np.einsum("fij,fj->fi", R_H, t_J)
    path = tmp_path / "take_6D.tsv"
    path.write_bytes(qtm_6d_tsv(time_s, {"Skull": (R_H, t_H), "Mandible": (R_M, t_M)}, 100.0).encode("latin-1"))

    f = read_marker_file(path)
    assert f.format == "qtm-tsv-6d" and f.bodies.names == ("Skull", "Mandible")
    rest = rest_mask(f.bodies.time_s, 0.0, 0.8)
    assert np.abs(jaw[rest]).max() < 1e-12  # the truth's rest: mouth closed
    pose = jaw_pose_from_bodies(f.bodies, "Skull", "Mandible", rest, reference, str(path))
    err = np.abs(pose - jaw)
    assert err[:, :3].max() * 1e3 < 1e-6 and np.degrees(err[:, 3:]).max() < 1e-6, \
        (err[:, :3].max() * 1e3, np.degrees(err[:, 3:]).max())
    # and the jaw really moves: the check is not of zeros
    assert np.degrees(np.abs(jaw[:, 4]).max()) > 1.0


def test_untracked_frames_have_no_pose(rendered_session, tmp_path):
    n = 50
    t = np.arange(n) / 100.0
    R = np.repeat(np.eye(3)[None], n, 0)
    text = qtm_6d_tsv(t, {"Skull": (R, np.zeros((n, 3))), "Mandible": (R, np.full((n, 3), 0.01))}, 100.0)
    lines = text.split("\r\n")
    cells = lines[11 + 30].split("\t")
    cells[2 + 16:2 + 32] = ["NaN"] * 16  # QTM's untracked body in frame 31
    lines[11 + 30] = "\t".join(cells)
    path = tmp_path / "u_6D.tsv"
    path.write_text("\r\n".join(lines))
    f = read_marker_file(path)
    pose = jaw_pose_from_bodies(f.bodies, "Skull", "Mandible", t < 0.2, np.zeros(3), str(path))
    assert np.isnan(pose[30]).all() and np.isfinite(np.delete(pose, 30, axis=0)).all()
    assert np.abs(np.delete(pose, 30, axis=0)).max() < 1e-12


def _write_6d_export_of_the_truth(rendered_session, path, skull: str, mandible: str):
    """A QTM 6D export at `path` of the rendered session's true head and mandible poses, the bodies
    named `skull` and `mandible`, the mandible body's frame not the anatomical one (any frame fixed
    to the mandible); returns the truth's time_s (F,) s and jaw pose (F, 6)."""
    truth_dir = rendered_session.folder / "truth"
    time_s, jaw = tables.read_jaw_pose(truth_dir / "jaw_pose.parquet")
    _, head = tables.read_jaw_pose(truth_dir / "head_pose.parquet")
    marker_set = load_marker_set(DEFAULT_MARKER_SET)
    R_H, t_H = Rotation.from_euler("xyz", head[:, 3:]).as_matrix(), head[:, :3]
    R_J, t_J = pose_to_transform(jaw, marker_set.reference_point)
    off_R, off_t = Rotation.from_rotvec([0.3, -0.2, 0.5]).as_matrix(), np.array([0.01, -0.02, 0.03])
    R_M = R_H @ R_J @ off_R
    t_M = t_H + np.einsum("fij,fj->fi", R_H, t_J + np.einsum("fij,j->fi", R_J, off_t))
    path.write_bytes(qtm_6d_tsv(time_s, {skull: (R_H, t_H), mandible: (R_M, t_M)}, 100.0).encode("latin-1"))
    return time_s, jaw


def test_the_stages_on_the_bodies_virtual_markers_give_the_truths_jaw_pose(rendered_session, tmp_path):
    """`jawlab process`'s route for a 6DOF file: the bodies' virtual markers through the stages."""
    from pipeline import muscles
    from pipeline.process import process_markers
    from pipeline.process_config import load_processing_config
    from pipeline.six_dof import virtual_markers

    marker_set = load_marker_set(DEFAULT_MARKER_SET)
    path = tmp_path / "take_6D.tsv"
    time_s, jaw = _write_6d_export_of_the_truth(rendered_session, path, "Skull", "Mandible")
    bodies = read_marker_file(path).bodies
    rest = rest_mask(time_s, 0.0, 0.8)
    markers = virtual_markers(bodies, "Skull", "Mandible", marker_set, rest, str(path))
    muscle_set = muscles.load_muscles(DEFAULT_MARKER_SET.parent / "muscles.toml")
    result = process_markers(markers, marker_set, muscle_set, load_processing_config(), str(path), (0.0, 0.8))
    pose_raw = result.pose_raw if hasattr(result, "pose_raw") else result.jaw.pose_raw  # the result's two layouts
    err = np.abs(pose_raw - jaw)
    assert err[:, :3].max() * 1e3 < 1e-6 and np.degrees(err[:, 3:]).max() < 1e-6, \
        (err[:, :3].max() * 1e3, np.degrees(err[:, 3:]).max())


def test_jawlab_process_on_a_qtm_6dof_export_gives_the_truths_jaw_pose(rendered_session, tmp_path, capsys):
    """`jawlab process take_6D.tsv --labels ... --rest 0,0.8`: the bodies' poses through the stages (their
    virtual markers), with a mandible body whose frame is not the anatomical one."""
    from pipeline import cli

    path = tmp_path / "take_6D.tsv"
    time_s, jaw = _write_6d_export_of_the_truth(rendered_session, path, "Head", "Jaw")
    labels = tmp_path / "labels.toml"
    labels.write_text('[labels]\nskull = "Head"\nmandible = "Jaw"\n')
    out = tmp_path / "out"
    assert cli.main(["process", str(path), "--labels", str(labels), "--rest", "0,0.8", "--out", str(out)]) == 0
    _, pose = tables.read_jaw_pose(out / "jaw_pose_raw.parquet")
    err = np.abs(pose - jaw)
    assert err[:, :3].max() * 1e3 < 1e-6 and np.degrees(err[:, 3:]).max() < 1e-6, \
        (err[:, :3].max() * 1e3, np.degrees(err[:, 3:]).max())
    # without the label map the bodies are not found: one line naming the file and the bodies
    capsys.readouterr()
    assert cli.main(["process", str(path), "--rest", "0,0.8", "--out", str(tmp_path / "o2")]) == 2
    err_line = capsys.readouterr().err.strip().splitlines()
    assert len(err_line) == 1 and str(path) in err_line[0] and "Head, Jaw" in err_line[0]
