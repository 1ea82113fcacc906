"""`jawlab study`: the three sample subjects and a copy of one with a broken video.

The sessions are the demo's (test_demo.demo_output: the three sample subjects of data/sample/,
shortened to DEMO_SECONDS, rendered and calibrated once per test run), listed in a study.toml
with two groups (S2 and S3 in one, so that a group pools two members). One sequence of runs,
each checked here:
1. --jobs 1: the broken copy fails with its one-line reason naming the video, exit 2, the
   others complete; the study's tables pool exactly their members' own tables;
2. the same again: nothing reprocessed, no file rewritten (times and inodes unchanged);
3. one session's settings edited: only it is processed again;
4. --jobs 2, and --scheduler on a 2-worker dask LocalCluster, into fresh folders: the
   outputs equal the --jobs 1 ones in every field but the timing ones (when and how the
   run was started, seconds taken) and the report's naming of its own folder.
The runs are the fewest that check all this (three full runs: one per way of running; the
others process nothing or one input), shared by the tests through module-scoped fixtures,
and the --jobs 1 outputs are read once for both comparisons.
How long each run takes is `make bench`'s (tests/bench/bench_study.py), not a test's.
"""

from __future__ import annotations

import io
import json
import re
import shutil
from contextlib import redirect_stderr, redirect_stdout
from importlib.metadata import version
from pathlib import Path
from types import SimpleNamespace

import pandas as pd
import pytest

from jawcore.provenance import RUN_FIELDS
from pipeline import cli
from pipeline.files import parquet_metadata
from pipeline.rerun_log.readback import read_rrd
from pipeline.study import load_study
from tests.pipeline.test_demo import demo_output

pytestmark = pytest.mark.slow

SUBJECTS = ("S1", "S2", "S3")
STUDY_TOML = """
name = "three sample subjects"

[[input]]
path = "sessions/S1"
group = "clench"

[[input]]
path = "sessions/S1-broken"
group = "clench"

[[input]]
path = "sessions/S2"
group = "grind"

[[input]]
path = "sessions/S3"
group = "grind"
"""


#: Each input's status after a run of the whole study into a fresh folder.
FIRST_RUN = {"S1": "processed", "S1-broken": "failed", "S2": "processed", "S3": "processed"}


def _files(folder: Path) -> dict[str, tuple[int, int]]:
    """Every file below `folder`: (mtime ns, inode)."""
    return {p.relative_to(folder).as_posix(): (p.stat().st_mtime_ns, p.stat().st_ino)
            for p in sorted(folder.rglob("*")) if p.is_file()}


def _study(*args) -> SimpleNamespace:
    """`jawlab study ARGS`: its exit code and what it printed."""
    out, err = io.StringIO(), io.StringIO()
    with redirect_stdout(out), redirect_stderr(err):
        code = cli.main(["study", *map(str, args)])
    return SimpleNamespace(code=code, out=out.getvalue(), err=err.getvalue())


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    demo, _ = demo_output(tmp_path_factory)
    base = tmp_path_factory.mktemp("study")
    for name in SUBJECTS:
        shutil.copytree(demo / "sessions" / name, base / "sessions" / name, ignore=shutil.ignore_patterns("out"))
    shutil.copytree(base / "sessions" / "S1", base / "sessions" / "S1-broken")
    video = base / "sessions" / "S1-broken" / "videos" / "cam1.mp4"
    with open(video, "r+b") as f:  # a copy cut short: 40 % of the file
        f.truncate(video.stat().st_size * 4 // 10)
    (base / "study.toml").write_text(STUDY_TOML)
    return SimpleNamespace(base=base, toml=base / "study.toml", out=base / "out", video=video)


@pytest.fixture(scope="module")
def sequence(runs):
    """Runs 1-3 of the module docstring, in order, and what each left."""
    study = _study
    first = study(runs.toml, "--out", runs.out, "--jobs", "1")
    files_1 = _files(runs.out)
    second = study(runs.toml, "--out", runs.out, "--jobs", "1")
    files_2 = _files(runs.out)
    session = runs.base / "sessions" / "S2" / "session.toml"
    text = session.read_text()
    assert "window_samples = 9" in text
    session.write_text(text.replace("window_samples = 9", "window_samples = 7"))
    third = study(runs.toml, "--out", runs.out, "--jobs", "1")
    files_3 = _files(runs.out)
    return SimpleNamespace(first=first, second=second, third=third, files=(files_1, files_2, files_3))


def _status(text: str) -> dict[str, str]:
    return dict(re.findall(r"^  (\S+)\s+(processed|up to date|failed)", text, re.M))


def test_the_broken_copy_fails_with_its_reason_and_the_others_complete(runs, sequence):
    first = sequence.first
    assert first.code == 2
    assert _status(first.out) == FIRST_RUN
    reason = [line for line in first.err.splitlines() if line.startswith("jawlab study: S1-broken:")]
    assert len(reason) == 1 and str(runs.video) in reason[0] and "video" in reason[0]
    assert not (runs.out / "S1-broken").exists()
    for name in SUBJECTS:
        assert (runs.out / name / "workspace.csv").is_file() and (runs.out / name / "process.rrd").is_file()
    summary = json.loads((runs.out / "study" / "study.json").read_text())
    failed = [i for i in summary["inputs"] if i["status"] == "failed"]
    assert [i["id"] for i in failed] == ["S1-broken"] and str(runs.video) in failed[0]["reason"]
    assert (runs.out / "report" / "report.html").is_file()
    assert "S1-broken" in (runs.out / "report" / "report.html").read_text()


def _workspace(folder: Path) -> pd.DataFrame:
    return pd.read_csv(folder / "workspace.csv", comment="#", index_col=0)


def test_the_tables_pool_exactly_their_members(runs, sequence):
    own = {name: _workspace(runs.out / name) for name in SUBJECTS}
    groups = pd.read_csv(runs.out / "study" / "workspace_groups.csv", comment="#", index_col=[0, 1])
    for group, members in (("clench", ["S1"]), ("grind", ["S2", "S3"])):
        assert groups.loc[(group, "min"), "members"] == ";".join(members)
        for col in own["S1"].columns:
            assert groups.loc[(group, "min"), col] == pytest.approx(min(own[m].loc["min", col] for m in members), abs=1e-4)
            assert groups.loc[(group, "max"), col] == pytest.approx(max(own[m].loc["max", col] for m in members), abs=1e-4)
    pooled = pd.read_csv(runs.out / "study" / "workspace_pooled.csv", comment="#", index_col=[0, 1])
    assert pooled.loc[("pooled", "min"), "members"] == "S1;S2;S3"
    for col in own["S1"].columns:
        assert pooled.loc[("pooled", "min"), col] == pytest.approx(min(t.loc["min", col] for t in own.values()), abs=1e-4)
        assert pooled.loc[("pooled", "max"), col] == pytest.approx(max(t.loc["max", col] for t in own.values()), abs=1e-4)
    assert pooled.loc[("paper Table III, as printed", "min"), "ry_deg"] == -14.0
    subjects = pd.read_csv(runs.out / "study" / "workspace_subjects.csv", comment="#", index_col=[0, 1])
    assert sorted(set(subjects.index.get_level_values(0))) == list(SUBJECTS)
    muscles = pd.read_csv(runs.out / "study" / "muscles_summary.csv", comment="#")
    lengths = pd.read_parquet(runs.out / "S2" / "muscles.parquet")
    row = muscles[(muscles["id"] == "S2") & (muscles["muscle"] == "masseter_left")].iloc[0]
    assert row["range_mm"] == pytest.approx(lengths["masseter_left"].max() - lengths["masseter_left"].min(), abs=1e-3)
    assert row["group"] == "grind"


def test_the_outputs_record_the_installed_version_and_the_study_command(runs, sequence):
    record = json.loads(parquet_metadata(runs.out / "S2" / "jaw_pose.parquet")["provenance"])
    assert record["jawlab_version"] == version("jawlab")
    assert record["command"] == "study" and record["command_line"][:2] == ["jawlab", "study"]
    assert record["settings"]["processing"]["window_samples"] == 7  # after run 3's edit


def test_a_second_run_rewrites_nothing(runs, sequence):
    assert sequence.second.code == 2  # the broken copy is still listed, with its reason
    assert _status(sequence.second.out) == {"S1": "up to date", "S1-broken": "failed", "S2": "up to date", "S3": "up to date"}
    assert "nothing rewritten" in sequence.second.out and str(runs.video) in sequence.second.err
    assert sequence.files[1] == sequence.files[0]


def test_editing_one_sessions_settings_reprocesses_only_it(runs, sequence):
    assert _status(sequence.third.out) == {"S1": "up to date", "S1-broken": "failed", "S2": "processed", "S3": "up to date"}
    before, after = sequence.files[1], sequence.files[2]
    changed = {name.split("/")[0] for name in set(before) | set(after) if before.get(name) != after.get(name)}
    assert changed == {"S2", "study", "report"}
    assert "moving average of 7 samples" in parquet_metadata(runs.out / "S2" / "jaw_pose.parquet")["smoothing"]


# --- the same study elsewhere: equal outputs apart from the timing fields -----------------------

def _without_run_fields(record):
    if isinstance(record, dict):
        return {k: _without_run_fields(v) for k, v in record.items()
                if k not in RUN_FIELDS and k not in ("seconds", "written_at", "wall_seconds", "set_manifest_sha256")}
    if isinstance(record, list):
        return [_without_run_fields(v) for v in record]
    return record


def _json_text(text: str):
    return _without_run_fields(json.loads(text))


def _content(path: Path):
    """What a file holds, its timing fields left out (provenance.RUN_FIELDS, seconds, the
    manifest's written_at and, in the report's sections.json, the digests of the manifests that
    hold it, the recording's start time) and the one location field: the path
    of the folder the report was made from, which its page names. Nothing else: every
    table's every value, metadata, recording and figure byte must be equal."""
    name = path.name
    if name.endswith(".parquet"):
        meta = parquet_metadata(path)
        meta["provenance"] = _json_text(meta["provenance"])
        return pd.read_parquet(path).to_dict("list"), meta
    if name.endswith(".csv"):
        first, _, rest = path.read_text().partition("\n")
        return _json_text(first.removeprefix("# jawlab provenance: ")), rest
    if name == "sections.json":  # the report's sections: their HTML as the page's
        doc = _json_text(path.read_text())
        return {**doc, "sections": [{**sec, "html": _page_text(sec["html"])} for sec in doc["sections"]]}
    if name.endswith(".json"):
        return _json_text(path.read_text())
    if name.endswith(".rrd"):
        entities = {}
        for entity_path, entity in read_rrd(path).items():
            static = {k: v for k, v in entity.static.items() if k != "RecordingInfo:start_time"}
            if "json" in static:
                static = {"json": _json_text(static["json"][0])}
            temporal = entity.temporal.to_pydict() if entity.temporal is not None else None
            entities[entity_path] = (static, temporal)
        return entities
    if name.endswith(".html"):
        return _page_text(path.read_text())
    return path.read_bytes()


def _page_text(text: str) -> str:
    """The report's HTML without the run (command line, time) and where the page is (its folder's path)."""
    text = re.sub(r'<span class="run">.*?</span>', "", text)
    return re.sub(r"Made from the files in <code>.*?</code>", "Made from the files in <code>DIR</code>", text)


def _contents(folder: Path) -> dict[str, str]:
    """Every file's content below `folder` (_content) as text: NaN (a sample without a pose)
    equals NaN there, unlike in a list of floats."""
    return {name: json.dumps(_content(folder / name), sort_keys=True, default=repr) for name in sorted(_files(folder))}


@pytest.fixture(scope="module")
def one_job(runs, sequence):
    """The --jobs 1 outputs (after run 3), read once for both comparisons."""
    return _contents(runs.out)


def _assert_same_outputs(reference: dict[str, str], b: Path) -> None:
    other = _contents(b)
    assert sorted(other) == sorted(reference)
    for name, text in reference.items():
        if other[name] != text:
            pytest.fail(f"{name} differs between the --jobs 1 outputs and {b}")


def test_two_jobs_give_the_outputs_of_one(runs, one_job):
    out = runs.base / "out-jobs2"
    done = _study(runs.toml, "--out", out, "--jobs", "2")
    assert done.code == 2 and _status(done.out) == FIRST_RUN
    _assert_same_outputs(one_job, out)


def test_a_dask_cluster_gives_the_outputs_of_one_job(runs, one_job):
    distributed = pytest.importorskip("distributed")
    out = runs.base / "out-dask"
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                  silence_logs=40) as cluster:
        done = _study(runs.toml, "--out", out, "--scheduler", cluster.scheduler_address)
    assert done.code == 2 and _status(done.out) == FIRST_RUN
    _assert_same_outputs(one_job, out)


def test_a_folder_of_inputs_is_a_study_too(runs, tmp_path):
    study = load_study(runs.base / "sessions")
    assert [i.id for i in study.inputs] == ["S1", "S1-broken", "S2", "S3"]
    assert [i.subject for i in study.inputs] == ["S1", "S1", "S2", "S3"]  # from each session.toml
    assert study.inputs[0].path == (runs.base / "sessions" / "S1").resolve()


@pytest.mark.parametrize("text, words", [
    ('[[input]]\npath = "sessions/S1"\ngrup = "a"\n', ["unknown key 'input[1].grup'", "group"]),
    ('[[input]]\npath = "sessions/none"\n', ["input[1].path", "no such file or folder"]),
    ('[[input]]\npath = "sessions/S1"\n[[input]]\npath = "sessions/S1"\n', ["input[2]", "same id"]),
    ('nme = "x"\n[[input]]\npath = "sessions/S1"\n', ["unknown key 'nme'", "name"]),
])
def test_a_bad_study_file_is_one_clear_error(runs, tmp_path, capsys, text, words):
    bad = runs.base / "bad.toml"
    bad.write_text(text)
    code = cli.main(["study", str(bad), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert all(w in err for w in words), err
    assert not (tmp_path / "out").exists()
