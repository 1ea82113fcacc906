"""The fault table: bad inputs a user can cause, over every command.

Each row gives the command line, the files it needs (made from the good inputs with one
thing wrong), the exit code, the words the one error line must contain, and the previous
run's folder that must be byte for byte unchanged afterwards. An error is exactly one
line on stderr (`jawlab CMD: error: ...`), never a traceback.
"""

from __future__ import annotations

import re
import shutil
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from jawcore.paths import data_file
from pipeline import cli
from tests.faults.conftest import snapshot


@dataclass
class Fault:
    id: str
    argv: list[str]                      # {w}: the case's folder; {markers}, {scenario}, {session}, {prev_process}, ...
    make: Callable[[Path, dict], None] | None = None   # writes the bad input under the case's folder
    words: tuple[str, ...] = ()
    code: int = 2
    guard: str | None = None             # the good run's folder that must stay unchanged
    #: a known defect being fixed by its owner (strict: once fixed, the mark must go)
    xfail: str = field(default="")


def text(name: str, content: str):
    def make(w: Path, good: dict) -> None:
        (w / name).parent.mkdir(parents=True, exist_ok=True)
        (w / name).write_text(content)
    return make


def data_text(*parts: str, replace: tuple[str, str] | None = None, append: str = "", name: str | None = None):
    """A shipped file copied into the case's folder with one change."""
    def make(w: Path, good: dict) -> None:
        s = data_file(*parts).read_text()
        if replace is not None:
            assert replace[0] in s, f"{parts}: {replace[0]!r} not found"
            s = s.replace(*replace, 1)
        (w / (name or parts[-1])).write_text(s + append)
    return make


def session_edit(replace: tuple[str, str] | None = None, append: str = "", remove: str | None = None,
                 write: dict[str, bytes] | None = None):
    """A copy of the good session with session.toml changed, a file removed or replaced."""
    def make(w: Path, good: dict) -> None:
        shutil.copytree(good["session"], w / "S", symlinks=True)
        st = w / "S" / "session.toml"
        s = st.read_text()
        if replace is not None:
            assert replace[0] in s, f"session.toml: {replace[0]!r} not found"
            s = s.replace(*replace, 1)
        st.write_text(s + append)
        if remove:
            p = w / "S" / remove
            shutil.rmtree(p) if p.is_dir() else p.unlink()
        for rel, content in (write or {}).items():
            (w / "S" / rel).write_bytes(content)
    return make


def truncated(src_key: str, fraction: float, name: str):
    def make(w: Path, good: dict) -> None:
        data = Path(good[src_key]).read_bytes()
        (w / name).write_bytes(data[: int(len(data) * fraction)])
    return make


def parquet_edit(edit: Callable, name: str = "m.parquet", src_key: str = "markers"):
    """The good markers.parquet with its table changed by `edit(df) -> df` (metadata kept)."""
    def make(w: Path, good: dict) -> None:
        import pyarrow as pa
        import pyarrow.parquet as pq

        t = pq.read_table(good[src_key])
        df = edit(t.to_pandas())
        out = pa.Table.from_pandas(df, preserve_index=False)
        meta = {k: v for k, v in (t.schema.metadata or {}).items() if k != b"pandas"}
        out = out.replace_schema_metadata(meta)
        pq.write_table(out, w / name)
    return make


def parquet_meta(key: bytes, value: bytes | None, name: str = "m.parquet"):
    def make(w: Path, good: dict) -> None:
        import pyarrow.parquet as pq

        t = pq.read_table(good["markers"])
        meta = dict(t.schema.metadata)
        if value is None:
            meta.pop(key, None)
        else:
            meta[key] = value
        pq.write_table(t.replace_schema_metadata(meta), w / name)
    return make


def _text_in_column(df):
    df = df.astype({"x_m": str})
    df.loc[5, "x_m"] = "n/a"
    return df


P = "process"
R = "replay"

FAULTS: list[Fault] = [
    # --- process: the input itself ---------------------------------------------------------
    Fault("process-no-input", [P, "{w}/absent.c3d", "--out", "{prev_process}"], None, ("absent.c3d", "not"),
          guard="prev_process"),
    Fault("process-unknown-kind", [P, "{w}/x.txt", "--out", "{prev_process}"], text("x.txt", "hello"),
          ("x.txt", "not a session folder"), guard="prev_process"),
    Fault("process-empty-folder", [P, "{w}/empty", "--out", "{prev_process}"],
          lambda w, g: (w / "empty").mkdir(), ("empty",), guard="prev_process"),
    Fault("process-parquet-truncated", [P, "{w}/m.parquet", "--out", "{prev_process}"],
          truncated("markers", 0.6, "m.parquet"), ("m.parquet", "Parquet"), guard="prev_process"),
    Fault("process-parquet-not-parquet", [P, "{w}/m.parquet", "--out", "{prev_process}"],
          text("m.parquet", "frame,time_s\n1,2\n"), ("m.parquet", "Parquet"), guard="prev_process"),
    Fault("process-parquet-missing-column", [P, "{w}/m.parquet", "--out", "{prev_process}"],
          parquet_edit(lambda df: df.drop(columns=["z_m"])), ("m.parquet", "z_m"), guard="prev_process"),
    Fault("process-parquet-text-in-numbers", [P, "{w}/m.parquet", "--out", "{prev_process}"],
          parquet_edit(_text_in_column), ("m.parquet", "x_m"), guard="prev_process"),
    Fault("process-parquet-bad-marker-set-meta", [P, "{w}/m.parquet", "--out", "{prev_process}"],
          parquet_meta(b"jawlab.marker_set_toml", b"[[marker]\nname="), ("m.parquet", "marker_set_toml"),
          guard="prev_process"),
    Fault("process-parquet-bad-rest-meta", [P, "{w}/m.parquet", "--out", "{prev_process}"],
          parquet_meta(b"jawlab.rest_s", b"[0.0,"), ("m.parquet", "rest_s"), guard="prev_process"),
    Fault("process-parquet-bad-processing-meta", [P, "{w}/m.parquet", "--out", "{prev_process}"],
          parquet_meta(b"jawlab.processing", b"{\"filter\": 5}"), ("m.parquet", "filter"), guard="prev_process"),
    Fault("process-parquet-rate-not-a-number", [P, "{w}/m.parquet", "--out", "{prev_process}"],
          parquet_meta(b"jawlab.rate_hz", b"abc"), ("m.parquet", "rate_hz", "abc"), guard="prev_process"),
    Fault("process-parquet-rate-contradicts-time", [P, "{w}/m.parquet", "--out", "{prev_process}"],
          parquet_meta(b"jawlab.rate_hz", b"7"), ("m.parquet", "7 Hz", "time column"), guard="prev_process"),
    Fault("process-parquet-marker-never-seen", [P, "{w}/m.parquet", "--out", "{prev_process}"],
          parquet_edit(lambda df: df.assign(x_m=df["x_m"].where(df["marker"] != "chin"))),
          ("m.parquet", "chin", "not seen in the rest segment"), guard="prev_process"),
    Fault("process-parquet-unknown-markers", [P, "{w}/m.parquet", "--out", "{prev_process}"],
          parquet_edit(lambda df: df.assign(marker=df["marker"].str.upper())), ("m.parquet",),
          guard="prev_process"),
    Fault("process-c3d-not-c3d", [P, "{w}/r.c3d", "--out", "{prev_process}"], text("r.c3d", "not a c3d"),
          ("r.c3d",), guard="prev_process"),
    # --- process: the output -----------------------------------------------------------------
    Fault("process-out-is-a-file", [P, "{markers}", "--out", "{w}/f"], text("f", "x"), ("f", "is a file")),
    Fault("process-out-under-a-file", [P, "{markers}", "--out", "{w}/f/sub"], text("f", "x"), ("is a file",)),
    Fault("process-out-foreign-file", [P, "{markers}", "--out", "{w}/o"], text("o/workspace.csv", "mine"),
          ("workspace.csv", "did not write", "--overwrite")),
    # --- replay ------------------------------------------------------------------------------
    Fault("replay-no-scenario", [R, "{w}/absent.toml", "--out", "{prev_replay}"], None, ("absent.toml",),
          guard="prev_replay"),
    Fault("replay-scenario-not-toml", [R, "{w}/s.toml", "--out", "{prev_replay}"], text("s.toml", "name = \n"),
          ("s.toml", "not valid TOML"), guard="prev_replay"),
    Fault("replay-scenario-unknown-key", [R, "{w}/s.toml", "--out", "{prev_replay}"],
          data_text("scenarios", "fuzzy-10N.toml", replace=("duration_s", "duraton_s"), name="s.toml"),
          ("s.toml", "duraton_s"), guard="prev_replay"),
    Fault("replay-scenario-negative-stiffness", [R, "{w}/s.toml", "--out", "{prev_replay}"],
          data_text("scenarios", "fuzzy-10N.toml", replace=("stiffness_n_per_m = 1000.0",
                                                             "stiffness_n_per_m = -1000.0"), name="s.toml"),
          ("s.toml", "stiffness"), guard="prev_replay"),
    Fault("replay-scenario-string-number", [R, "{w}/s.toml", "--out", "{prev_replay}"],
          data_text("scenarios", "fuzzy-10N.toml", replace=("reference_n = 10.0", 'reference_n = "10"'),
                    name="s.toml"), ("s.toml", "reference_n"), guard="prev_replay"),
    Fault("replay-scenario-bad-control", [R, "{w}/s.toml", "--out", "{prev_replay}"],
          data_text("scenarios", "fuzzy-10N.toml", replace=('control = "fuzzy"', 'control = "fuzy"'),
                    name="s.toml"), ("s.toml", "control"), guard="prev_replay"),
    Fault("replay-scenario-table-as-value", [R, "{w}/s.toml", "--out", "{prev_replay}"],
          text("s.toml", 'name = "x"\ncontrol = "fuzzy"\nduration_s = 1.0\nforce = 5\n'),
          ("s.toml", "force"), guard="prev_replay"),
    Fault("replay-out-is-a-file", [R, "{scenario}", "--out", "{w}/f"], text("f", "x"), ("f", "is a file")),
    Fault("replay-trajectory-absent", [R, "{scenario}", "--trajectory", "{w}/absent.parquet", "--out",
                                       "{prev_replay}"], None, ("absent.parquet",), guard="prev_replay"),
    Fault("replay-trajectory-not-parquet", [R, "{scenario}", "--trajectory", "{w}/t.parquet", "--out",
                                            "{prev_replay}"], text("t.parquet", "x"), ("t.parquet",),
          guard="prev_replay"),
    Fault("replay-trajectory-missing-columns", [R, "{scenario}", "--trajectory", "{markers}", "--out",
                                                "{prev_replay}"], None, ("markers_in.parquet",),
          guard="prev_replay"),
    # --- robot -------------------------------------------------------------------------------
    Fault("robot-absent", ["robot", "--robot", "{w}/absent.toml"], None, ("absent.toml",)),
    Fault("robot-not-toml", ["robot", "--robot", "{w}/r.toml"], text("r.toml", "[base\n"), ("r.toml", "TOML")),
    Fault("robot-folder", ["robot", "--robot", "{w}"], None, ("is a folder",)),
    # --- synth -------------------------------------------------------------------------------
    Fault("synth-absent", ["synth", "{w}/absent.toml", "--out", "{w}/S"], None, ("absent.toml",)),
    Fault("synth-not-toml", ["synth", "{w}/s.toml", "--out", "{w}/S"], text("s.toml", "subject = \n"),
          ("s.toml", "TOML")),
    Fault("synth-out-is-a-file", ["synth", "{w}/s.toml", "--out", "{w}/f"],
          lambda w, g: (data_text("sample", "subject_1.toml", name="s.toml")(w, g), text("f", "x")(w, g)),
          ("f", "is a file")),
    Fault("synth-misspelt-key", ["synth", "{w}/s.toml", "--out", "{w}/S"],
          data_text("sample", "subject_1.toml", replace=("period_s", "perod_s"), name="s.toml"),
          ("s.toml", "motion.perod_s", "did you mean 'motion.period_s'")),
    Fault("synth-out-not-empty", ["synth", "{w}/s.toml", "--out", "{w}"],
          data_text("sample", "subject_1.toml", name="s.toml"), ("not empty", "--overwrite")),
    # --- calibrate ---------------------------------------------------------------------------
    Fault("calibrate-absent", ["calibrate", "{w}/absent"], None, ("absent",)),
    Fault("calibrate-no-session-toml", ["calibrate", "{w}/S"], session_edit(remove="session.toml"),
          ("session.toml",)),
    Fault("calibrate-session-not-toml", ["calibrate", "{w}/S"], session_edit(append="\n[[["),
          ("session.toml", "TOML")),
    Fault("calibrate-video-truncated", ["calibrate", "{w}/S"], session_edit(write={"calibration/cam0.mp4": b"\0" * 100}),
          ("cam0.mp4",)),
    Fault("calibrate-one-camera", ["calibrate", "{w}/S"],
          session_edit(replace=('    "cam1",\n    "cam2",\n', '')), ("camera",)),  # tomli-w's arrays
    Fault("calibrate-from-bad-xml", ["calibrate", "{w}/S", "--from", "{w}/c.qca.txt"],
          lambda w, g: (session_edit()(w, g), text("c.qca.txt", "<calibration><cameras>")(w, g)),
          ("c.qca.txt", "not valid XML")),
    Fault("calibrate-from-unknown-format", ["calibrate", "{w}/S", "--from", "{w}/c.yml"],
          lambda w, g: (session_edit()(w, g), text("c.yml", "x")(w, g)), ("c.yml", "not a calibration")),
    Fault("calibrate-from-toml-typo", ["calibrate", "{w}/S", "--from", "{w}/c.toml"],
          lambda w, g: (session_edit()(w, g), text("c.toml", "[cam_1]\nname = 'cam0'\nsize = [1280, 720]\n"
                                                  "matrix = [[1,0,5],[0,1,5],[0,0,1]]\ndistortions = [0,0,0,0]\n"
                                                  "rotation = [0,0,0]\ntranslaton = [0,0,1]\n")(w, g)),
          ("c.toml", "translation", "translaton")),
    Fault("export-calibration-absent", ["export-calibration", "{w}/absent", "--out", "{w}/c.toml"], None,
          ("absent",)),
    # --- export ------------------------------------------------------------------------------
    Fault("export-absent", ["export", "{w}/absent", "--trc"], None, ("absent",)),
    Fault("export-not-processed", ["export", "{w}/d", "--mot"], lambda w, g: (w / "d").mkdir(),
          ("d", "not a processed output folder")),
    Fault("export-out-is-a-file", ["export", "{prev_process}", "--csv", "--out", "{w}/f"], text("f", "x"),
          ("f", "is a file"), guard="prev_process"),
    # --- workspace ---------------------------------------------------------------------------
    Fault("workspace-absent", ["workspace", "{w}/absent"], None, ("absent",)),
    Fault("workspace-no-table", ["workspace", "{w}/d"], lambda w, g: (w / "d").mkdir(), ("workspace.csv",)),
    Fault("workspace-text-in-csv", ["workspace", "{w}/d"], text("d/workspace.csv",
          ",x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg\nmin,abc,0,0,0,0,0\nmax,1,1,1,1,1,1\n"), ("workspace.csv",)),
    Fault("workspace-rows-missing", ["workspace", "{w}/d"], text("d/workspace.csv",
          ",x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg\nmin,0,0,0,0,0,0\n"), ("workspace.csv", "max")),
    Fault("workspace-out-is-folder", ["workspace", "{prev_process}", "--out", "{w}"], None, ("is a folder",)),
    # --- report ------------------------------------------------------------------------------
    Fault("report-absent", ["report", "{w}/absent"], None, ("absent", "no such folder")),
    Fault("report-no-outputs", ["report", "{w}/d"], lambda w, g: (w / "d").mkdir(), ("d", "no jawlab outputs")),
    Fault("report-out-is-a-file", ["report", "{prev_process}", "--out", "{w}/f"], text("f", "x"),
          ("f", "is a file"), guard="prev_process"),
    Fault("report-not-parquet", ["report", "{w}/d"],
          lambda w, g: (text("d/jaw_pose.parquet", "x")(w, g), text("d/workspace.csv", "bound,x_mm\n")(w, g)),
          ("jaw_pose.parquet", "not a readable Parquet")),
    # --- process: per-run settings ------------------------------------------------------------
    Fault("process-set-unknown-key", [P, "{markers}", "--out", "{prev_process}", "--set", "filter.window_sample=9"],
          None, ("filter.window_sample", "did you mean 'filter.window_samples'"), guard="prev_process"),
    Fault("process-set-unknown-table", [P, "{markers}", "--out", "{prev_process}", "--set", "filtr.window_samples=9"],
          None, ("filtr", "did you mean 'filter'"), guard="prev_process"),
    Fault("process-set-no-equals", [P, "{markers}", "--out", "{prev_process}", "--set", "filter.window_samples"],
          None, ("--set", "TABLE.KEY=VALUE"), guard="prev_process"),
    Fault("process-set-wrong-type", [P, "{markers}", "--out", "{prev_process}", "--set", "filter.window_samples=abc"],
          None, ("window_samples",), guard="prev_process"),
    Fault("process-set-zero-window", [P, "{markers}", "--out", "{prev_process}", "--set", "filter.window_samples=0"],
          None, ("window_samples",), guard="prev_process"),
    Fault("process-set-bad-choice", [P, "{markers}", "--out", "{prev_process}", "--set", "filter.method=butterwort"],
          None, ("butterwort", "butterworth"), guard="prev_process"),
    Fault("process-set-table-as-value", [P, "{markers}", "--out", "{prev_process}", "--set", "filter=5"],
          None, ("filter", "table"), guard="prev_process"),
    Fault("process-config-absent", [P, "{markers}", "--out", "{prev_process}", "--config", "{w}/absent.toml"],
          None, ("absent.toml", "no such file"), guard="prev_process"),
    Fault("process-config-typo", [P, "{markers}", "--out", "{prev_process}", "--config", "{w}/c.toml"],
          text("c.toml", "[filter]\nwindow_sample = 9\n"), ("c.toml", "did you mean 'filter.window_samples'"),
          guard="prev_process"),
    Fault("process-config-value-for-table", [P, "{markers}", "--out", "{prev_process}", "--config", "{w}/c.toml"],
          text("c.toml", "filter = 5\n"), ("c.toml", "filter", "table"), guard="prev_process"),
    Fault("process-config-not-toml", [P, "{markers}", "--out", "{prev_process}", "--config", "{w}/c.toml"],
          text("c.toml", "[filter\n"), ("c.toml", "TOML"), guard="prev_process"),
    Fault("process-rest-bad", [P, "{markers}", "--out", "{prev_process}", "--rest", "soon"], None, ("--rest",),
          guard="prev_process"),
    Fault("process-rest-negative", [P, "{markers}", "--out", "{prev_process}", "--rest", "0,-1"], None,
          ("--rest",), guard="prev_process"),
    Fault("process-rest-outside", [P, "{markers}", "--out", "{prev_process}", "--rest", "100,0.5"], None,
          ("rest",), guard="prev_process"),
    Fault("process-markers-absent", [P, "{markers}", "--out", "{prev_process}", "--markers", "{w}/absent.toml"],
          None, ("absent.toml",), guard="prev_process"),
    Fault("process-markers-typo", [P, "{markers}", "--out", "{prev_process}", "--markers", "{w}/m.toml"],
          data_text("markers.toml", replace=('reference_name = "lower incisor"', 'referense_name = "lower incisor"'),
                    name="m.toml"), ("m.toml", "reference_name", "found 'referense_name'"), guard="prev_process"),
    Fault("process-markers-unknown-body", [P, "{markers}", "--out", "{prev_process}", "--markers", "{w}/m.toml"],
          data_text("markers.toml", replace=('body = "skull"', 'body = "skul"'), name="m.toml"),
          ("m.toml", "skul"), guard="prev_process"),
    Fault("process-markers-two-per-body", [P, "{markers}", "--out", "{prev_process}", "--markers", "{w}/m.toml"],
          text("m.toml", 'units = "mm"\nframe = "jaw-model"\nlayout = "nominal"\n'
                         '[[marker]]\nname = "forehead_center"\nbody = "skull"\n'
                         '[[marker]]\nname = "forehead_left"\nbody = "skull"\n'
                         '[[marker]]\nname = "chin"\nbody = "mandible"\n'
                         '[[marker]]\nname = "jaw_left"\nbody = "mandible"\n'
                         '[[marker]]\nname = "jaw_right"\nbody = "mandible"\n'),
          ("m.toml", "skull"), guard="prev_process"),
    Fault("process-labels-absent", [P, "{markers}", "--out", "{prev_process}", "--labels", "{w}/absent.toml"],
          None, ("absent.toml",), guard="prev_process"),
    Fault("process-labels-not-strings", [P, "{w}/r.c3d", "--out", "{prev_process}", "--labels", "{w}/l.toml"],
          lambda w, g: (text("r.c3d", "x")(w, g), text("l.toml", "[labels]\nchin = 5\n")(w, g)),
          ("l.toml", "chin"), guard="prev_process"),
    # --- demo --------------------------------------------------------------------------------
    Fault("demo-out-is-a-file", ["demo", "--out", "{w}/f"], text("f", "x"), ("f", "is a file")),
    Fault("demo-seconds-negative", ["demo", "--out", "{w}/d", "--seconds", "-1"], None, ("--seconds",)),
    Fault("demo-out-foreign-file", ["demo", "--out", "{w}/d"], text("d/demo.rrd", "mine"),
          ("demo.rrd", "did not write")),
    # --- view --------------------------------------------------------------------------------
    Fault("view-not-rrd", ["view", "{w}/x.rrd", "--screenshot", "{w}/s.png"], text("x.rrd", "not a recording"),
          ("x.rrd",)),
    Fault("view-screenshot-is-folder", ["view", "{prev_process}/process.rrd", "--screenshot", "{w}"], None,
          ("is a folder",)),
    # --- export ------------------------------------------------------------------------------
    Fault("export-markers-truncated", ["export", "{w}/o", "--trc"],
          lambda w, g: (shutil.copytree(g["prev_process"], w / "o"),
                        (w / "o" / "markers.parquet").write_bytes((w / "o" / "markers.parquet").read_bytes()[:300])),
          ("markers.parquet",)),
    # --- workspace ---------------------------------------------------------------------------
    Fault("workspace-extra-column-missing", ["workspace", "{w}/d"], text("d/workspace.csv",
          ",x_mm,y_mm,z_mm,rx_deg,ry_deg\nmin,0,0,0,0,0\nmax,1,1,1,1,1\n"), ("workspace.csv", "rz_deg")),
    # --- replay: options ---------------------------------------------------------------------
    Fault("replay-unknown-scenario-name", [R, "fuzzy-10", "--out", "{prev_replay}"], None, ("fuzzy-10",),
          guard="prev_replay"),
    Fault("replay-trajectory-text-in-numbers", [R, "{scenario}", "--trajectory", "{w}/t.parquet", "--out",
                                                "{prev_replay}"],
          lambda w, g: __import__("pandas").DataFrame({"time_s": ["0", "x"], **{c: [0.0, 0.0] for c in (
              "x_mm", "y_mm", "z_mm", "rx_deg", "ry_deg", "rz_deg")}}).to_parquet(w / "t.parquet"),
          ("t.parquet", "column time_s, row 2: 'x'"), guard="prev_replay"),
    # --- sweep -------------------------------------------------------------------------------
    Fault("replay-unstable-gains", [R, "{w}/s.toml", "--out", "{prev_replay}"],
          lambda w, g: (data_text("scenarios", "fuzzy-10N.toml", name="s.toml",
                                  replace=("duration_s = 4.0", 'duration_s = 0.5\ncontrol_file = "c.toml"'))(w, g),
                        text("c.toml", "[pid]\np_n_per_m = 1e9\ni_n_per_m_s = 1e12\n")(w, g)),
          ("s.toml", "diverged", "c.toml", "gains"), guard="prev_replay"),
    Fault("sweep-grid-misspelt-key", ["sweep", "fuzzy-10N", "--grid", "stifness=300:3000:3", "--out", "{w}/o"], None,
          ("--grid", "stifness", "did you mean 'stiffness'")),
    Fault("sweep-grid-no-points", ["sweep", "fuzzy-10N", "--grid", "force=1:20:0", "--out", "{w}/o"], None,
          ("--grid", "N must be >= 1")),
    Fault("sweep-out-is-a-file", ["sweep", "fuzzy-10N", "--grid", "force=1:20:2", "--out", "{w}/f"], text("f", "x"),
          ("f", "is a file")),
    # --- robot: a misspelt key, a table nobody reads -----------------------------------------
    Fault("robot-misspelt-key", ["robot", "--robot", "{w}/r.toml"],
          data_text("robot.toml", replace=("joint_max_angle_deg", "joint_max_angel_deg"), name="r.toml"),
          ("r.toml", "joint_max_angle_deg", "found 'base.joint_max_angel_deg'")),
    Fault("robot-extra-table", ["robot", "--robot", "{w}/r.toml"],
          data_text("robot.toml", append="\n[extra]\nx = 1\n", name="r.toml"), ("r.toml", "unknown table 'extra'")),
    # --- study -------------------------------------------------------------------------------
    Fault("study-absent", ["study", "{w}/absent"], None, ("absent", "no such file or folder")),
    Fault("study-no-inputs", ["study", "{w}/d"], lambda w, g: (w / "d").mkdir(), ("d", "no inputs")),
    Fault("study-toml-typo", ["study", "{w}/s.toml"],
          lambda w, g: text("s.toml", f'[[input]]\npath = "{g["session"]}"\ngrup = "a"\n')(w, g),
          ("s.toml", "grup", "group")),
    Fault("study-setting-typo", ["study", "{w}/s.toml"],
          lambda w, g: text("s.toml", f'[settings.filter]\nwindow_sample = 9\n[[input]]\npath = "{g["session"]}"\n')(w, g),
          ("s.toml", "window_sample", "window_samples")),
    Fault("study-jobs-zero", ["study", "{w}/s.toml", "--jobs", "0"],
          lambda w, g: text("s.toml", f'[[input]]\npath = "{g["session"]}"\n')(w, g), ("--jobs", "at least 1")),
    Fault("study-out-is-a-file", ["study", "{w}/s.toml", "--out", "{w}/f"],
          lambda w, g: (text("s.toml", f'[[input]]\npath = "{g["session"]}"\n')(w, g), text("f", "x")(w, g)),
          ("f", "is a file")),
    # --- view --------------------------------------------------------------------------------
    Fault("view-absent", ["view", "{w}/absent.rrd"], None, ("absent.rrd",)),
]


def _fill(arg: str, w: Path, good: dict) -> str:
    return re.sub(r"\{(\w+)\}", lambda m: str(w) if m.group(1) == "w" else str(good[m.group(1)]), arg)


def _params():
    for f in FAULTS:
        # a known defect whose run costs a whole demo is not run until its owner lifts the mark
        marks = [pytest.mark.xfail(strict=True, reason=f.xfail, run=f.argv[0] != "demo")] if f.xfail else []
        yield pytest.param(f, id=f.id, marks=marks)


@pytest.mark.parametrize("fault", list(_params()))
def test_fault(fault: Fault, good, tmp_path, capsys):
    w = tmp_path
    if fault.make is not None:
        fault.make(w, good)
    before = snapshot(good[fault.guard]) if fault.guard else None
    argv = [_fill(a, w, good) for a in fault.argv]
    capsys.readouterr()
    code = cli.main(argv)
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert code == fault.code, f"exit {code}, stderr:\n{err}"
    assert "Traceback" not in err
    errors = [line for line in lines if ": error: " in line]
    assert len(errors) == 1, f"expected one error line, got:\n{err}"
    for word in fault.words:
        assert word in errors[0], f"{word!r} not in {errors[0]!r}"
    if before is not None:
        assert snapshot(good[fault.guard]) == before, f"{fault.guard} changed"
    # nothing hidden left beside the guard or in the case's folder
    if fault.guard:
        assert not [p for p in Path(good[fault.guard]).parent.iterdir() if ".jawlab-staging" in p.name]


def test_the_table_covers_every_command():
    commands = {f.argv[0] for f in FAULTS}
    assert set(cli.HANDLERS) <= commands | {"demo"}, set(cli.HANDLERS) - commands
