"""`jawlab study STUDY [--out DIR] [--jobs N] [--scheduler ADDRESS] [--config FILE] [--set ...]`.

Many recordings at once. STUDY is a folder of inputs (session folders and marker files,
found at any depth; a session folder's own subfolders are its own) or a study.toml that
lists them with subject ids, groups and the settings for the whole study (docs/study.md).
Each input is processed as `jawlab process` would (pipeline.process) into DIR/<id>/, as
one result set; then the study's own tables go to DIR/study/ (pipeline.study_tables) and
its report to DIR/report/ (pipeline.report). DIR defaults to STUDY/out (a folder) or
out/ beside study.toml.

- Parallel: `--jobs N` worker processes (default: the cores), or the workers of a Dask
  cluster (`--scheduler ADDRESS`); the same task function runs everywhere
  (pipeline.study_jobs), so the outputs are the same.
- Past failures: a failed input does not stop the others; the summary lists each failure
  with its one-line reason and the exit code is 2 when any failed.
- Resumable: an input whose content, effective settings and jawlab version (and commit,
  from a checkout) are those its outputs record is skipped, nothing rewritten; an input
  that failed on bad input is not tried again while all of that is unchanged
  (`--retry-failed` tries it). With nothing changed, nothing at all is rewritten.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from jawcore import provenance
from jawcore.atomic import ResultSet, check_output_folder, read_manifest
from jawcore.errors import InputError
from jawcore.settings import Section, read_toml

from .progress import stage
from .study_jobs import Outcome, Task, current_key, runner

STUDY_FOLDER = "study"      # DIR/study/: the study's own tables and study.json
REPORT_FOLDER = "report"    # DIR/report/: the report (pipeline.report)
SUMMARY = "study.json"


@dataclass(frozen=True, kw_only=True)
class StudyInput:
    """One recording of a study: its id (the name of its output folder), where it is, whose it
    is and in which group, and its own settings over the study's (process's `overrides`)."""

    id: str
    path: Path
    subject: str
    group: str
    session: str
    settings: dict = field(default_factory=dict)


@dataclass(frozen=True, kw_only=True)
class Study:
    name: str
    source: Path                          # the folder or study.toml
    inputs: tuple[StudyInput, ...]
    config: Path | None = None            # a processing TOML for every input (process's --config)
    settings: dict = field(default_factory=dict)   # [settings] of study.toml, over every recording's own
    ignored: tuple[str, ...] = ()         # files of a study folder that are no input jawlab reads


@dataclass(frozen=True, kw_only=True)
class InputResult:
    input: StudyInput
    status: str                           # "processed", "up to date", "failed"
    reason: str = ""
    seconds: float = 0.0
    folder: Path | None = None
    key: str = ""
    internal: bool = False
    detail: str = ""


@dataclass(frozen=True, kw_only=True)
class StudyResult:
    """What `jawlab study` did: each input's result, the study's folder, whether its own files
    were rewritten, and the seconds it took."""

    study: Study
    out: Path
    inputs: tuple[InputResult, ...]
    rewritten: bool
    seconds: float
    report: Path | None = None

    @property
    def failed(self) -> list[InputResult]:
        return [r for r in self.inputs if r.status == "failed"]


# --- what a study is -----------------------------------------------------------------------------

def _session_subject(folder: Path) -> str:
    try:
        doc = read_toml(folder / "session.toml", "session TOML file")
    except InputError:
        return ""
    value = doc.get("subject", "")
    return value.strip() if isinstance(value, str) else ""


def _is_input_file(path: Path) -> bool:
    from .inputs import READERS

    suffix = path.suffix.lower()
    return suffix in READERS or suffix == ".parquet"


def _discover(folder: Path, skip: Path | None) -> tuple[list[Path], list[str]]:
    """Session folders (a session.toml) and marker files at any depth below `folder`; a session's
    own subfolders, hidden names, jawlab's result sets and `skip` are not searched."""
    found, ignored = [], []
    for entry in sorted(folder.iterdir()):
        if entry.name.startswith(".") or (skip is not None and entry.resolve() == skip.resolve()):
            continue
        if entry.is_dir():
            if (entry / "session.toml").is_file():
                found.append(entry)
            elif read_manifest(entry) is None:
                more, more_ignored = _discover(entry, skip)
                found += more
                ignored += more_ignored
        elif _is_input_file(entry):
            found.append(entry)
        else:
            ignored.append(str(entry))
    return found, ignored


def _unique_ids(paths: list[Path], root: Path) -> list[str]:
    """Output folder names: each input's path below the study folder, '/' kept as sub-folders."""
    return [p.relative_to(root).with_suffix("").as_posix() if p.is_file() else p.relative_to(root).as_posix()
            for p in paths]


def _folder_study(folder: Path, out: Path | None) -> Study:
    paths, ignored = _discover(folder, out if out is not None else folder / "out")
    if not paths:
        raise InputError(f"{folder}: no inputs in it (session folders with a session.toml, or marker files)")
    inputs = []
    for path, id_ in zip(paths, _unique_ids(paths, folder)):
        subject = (_session_subject(path) if path.is_dir() else "") or id_.split("/")[0]
        inputs.append(StudyInput(id=id_, path=path.resolve(), subject=subject, group="all", session=id_))
    return Study(name=folder.resolve().name, source=folder, inputs=tuple(inputs), ignored=tuple(ignored))


def _toml_study(path: Path) -> Study:
    doc = Section(path, read_toml(path, "study TOML file"))
    base = path.parent
    # Optional keys are read with None for "not given" (so that a misspelt one gets its suggestion).
    name = doc.string("name", None) or path.parent.resolve().name
    config = base / doc.string("config") if doc.string("config", None) is not None else None
    if config is not None and not config.is_file():
        raise doc.fail("config", f"no such file: {config}")
    settings = _table(doc, "settings")
    inputs, seen = [], {}
    for entry in doc.sections("input"):
        source = base / entry.string("path")
        if not source.exists():
            raise entry.fail("path", f"no such file or folder: {source}")
        default_id = source.with_suffix("").name if source.is_file() else source.name
        given_id = entry.string("id", None)
        id_ = given_id if given_id is not None else default_id
        if id_ in seen or not id_ or id_.startswith(".") or id_ in (STUDY_FOLDER, REPORT_FOLDER):
            why = (f"the same id as {seen[id_]} (give each an 'id')" if id_ in seen
                   else f"'{id_}' cannot name an output folder")
            raise entry.fail("id" if given_id is not None else "path", why)
        seen[id_] = entry.prefix
        subject = entry.string("subject", None) or (_session_subject(source) if source.is_dir() else "") or id_
        inputs.append(StudyInput(id=id_, path=source.resolve(), subject=subject,
                                 group=entry.string("group", None) or "all",
                                 session=entry.string("session", None) or id_,
                                 settings=_table(entry, "settings")))
    if not inputs:
        raise InputError(f"{path}: lists no [[input]] (each with a path)")
    doc.finish()
    return Study(name=name, source=path, inputs=tuple(inputs), config=config, settings=settings)


def _table(section: Section, name: str) -> dict:
    """A settings table taken as given (checked key by key by process's layering)."""
    value = section.raw(name, None)
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise section.fail(name, f"must be a table of processing settings, got {value!r}")
    return value


def load_study(source: str | Path, out: str | Path | None = None) -> Study:
    """A study from a folder of inputs or a study.toml (checked strictly)."""
    source = Path(source)
    if source.is_dir():
        return _folder_study(source, Path(out) if out is not None else None)
    if source.is_file() and source.suffix.lower() == ".toml":
        return _toml_study(source)
    if not source.exists():
        raise InputError(f"{source}: no such file or folder")
    raise InputError(f"{source}: not a folder of inputs or a study .toml file")


def default_out(study: Study) -> Path:
    return study.source / "out" if study.source.is_dir() else study.source.parent / "out"


# --- what is already done ------------------------------------------------------------------------

def _merge(a: dict, b: dict) -> dict:
    out = dict(a)
    for k, v in b.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def _task(study: Study, item: StudyInput, out: Path, config: Path | None, set_: tuple[str, ...],
          threads: int | None, record: provenance.Provenance) -> Task:
    return Task(id=item.id, source=item.path, out=out / item.id, config=config or study.config,
                overrides=_merge(study.settings, item.settings), set=set_, threads=threads, provenance=record)


def recorded_key(folder: Path) -> str | None:
    """The resume key of the outputs in `folder` (from its manifest's provenance), None when
    there are none or a file the manifest lists is missing."""
    manifest = read_manifest(folder)
    if manifest is None or not isinstance(manifest.get("provenance"), dict):
        return None
    if any(not (folder / f).exists() for f in manifest["files"]):
        return None
    return provenance.key_of(manifest["provenance"])


def _previous(out: Path) -> dict[str, dict]:
    """Each input's entry in the study.json of the last run, by id ({} when there is none)."""
    try:
        summary = json.loads((out / STUDY_FOLDER / SUMMARY).read_text())
        return {i["id"]: i for i in summary["inputs"]}
    except (OSError, ValueError, KeyError, TypeError):
        return {}


def _check_study_settings(study: Study, config: Path | None, set_: tuple[str, ...]) -> None:
    """The study's own settings (its [settings], each input's, --config, --set) checked before any
    work: a mistake there is the study's, not one input's."""
    from .process_settings import process_settings

    for where, overrides in [("[settings]", study.settings)] + [
            (f"the settings of input {i.id}", _merge(study.settings, i.settings)) for i in study.inputs if i.settings]:
        try:
            process_settings(None, config=config or study.config, overrides=overrides, set=set_)
        except InputError as exc:
            raise InputError(f"{study.source} {where}: {exc}") from None


# --- the study -----------------------------------------------------------------------------------

def study(source: str | Path, *, out: str | Path | None = None, jobs: int | None = None,
          scheduler: str | None = None, config: str | Path | None = None, set: tuple[str, ...] = (),
          retry_failed: bool = False, report: bool = True, command_line: tuple[str, ...] | None = None) -> StudyResult:
    """Process every input of the study that is not up to date, then write its tables and report."""
    t_start = time.perf_counter()
    definition = load_study(source, out)
    out = check_output_folder(Path(out) if out is not None else default_out(definition))
    jobs = jobs if jobs is not None else (os.cpu_count() or 1)
    if jobs < 1:
        raise InputError(f"--jobs {jobs}: must be at least 1")
    config = Path(config) if config is not None else None
    if config is not None and not config.is_file():
        raise InputError(f"--config {config}: no such file")
    record = provenance.current() or provenance.Provenance.now("study", command_line)
    threads = None if scheduler else max(1, (os.cpu_count() or 1) // min(jobs, len(definition.inputs)))
    _check_study_settings(definition, config, tuple(set))
    tasks = [_task(definition, item, out, config, tuple(set), threads, record) for item in definition.inputs]

    previous = _previous(out)
    results: dict[str, InputResult] = {}
    todo, keys = [], {}
    for item, task in zip(definition.inputs, tasks):
        before = previous.get(item.id, {})
        try:
            key = current_key(task)
        except InputError as exc:  # the recording's own settings are wrong: this input fails
            results[item.id] = InputResult(input=item, status="failed", reason=str(exc))
            continue
        if recorded_key(task.out) == key:
            results[item.id] = InputResult(input=item, status="up to date", folder=task.out, key=key,
                                           seconds=float(before.get("seconds", 0.0)))
        elif (not retry_failed and before.get("status") == "failed" and not before.get("internal")
              and before.get("key") == key):
            results[item.id] = InputResult(input=item, status="failed", reason=before["reason"], key=key,
                                           seconds=float(before.get("seconds", 0.0)))
        else:
            todo.append(task)
            keys[item.id] = key
    # Each task draws its input's part of the report; while any input is processed (the report is
    # then written anew), the up-to-date ones' parts that the last report cannot lend are drawn
    # by the workers too, after the rest.
    todo = [dataclasses.replace(t, report_part=report) for t in todo]
    drawn = []
    if report and todo:
        from .report import previous_parts

        kept = previous_parts(out, out / REPORT_FOLDER)
        drawn = [dataclasses.replace(_task_of(tasks, i), process_input=False, report_part=True)
                 for i, r in results.items() if r.status == "up to date" and i not in kept]
    by_id = {i.id: i for i in definition.inputs}
    parts = {}
    n = 0
    for outcome in runner(jobs, scheduler)(todo + drawn):
        if outcome.part is not None:
            parts[outcome.id] = outcome.part
        if outcome.status == "drawn":
            continue
        n += 1
        stage(f"study: {n}/{len(todo)} {outcome.id} {outcome.status} {outcome.reason}")
        results[outcome.id] = _result(by_id[outcome.id], outcome, out, keys[outcome.id])
    ordered = tuple(results[i.id] for i in definition.inputs)

    from .study_tables import write_study_set

    rewritten = write_study_set(out / STUDY_FOLDER, definition, ordered, record)
    report_path = None
    if report and (rewritten or not (out / REPORT_FOLDER / "report.html").is_file()):
        from .report import report as write_report

        with provenance.scope(record):
            report_path = write_report(out, out / REPORT_FOLDER, parts=parts).html
    elif report:
        report_path = out / REPORT_FOLDER / "report.html"
    return StudyResult(study=definition, out=out, inputs=ordered, rewritten=rewritten or bool(todo),
                       seconds=time.perf_counter() - t_start, report=report_path)


def _task_of(tasks: list[Task], id_: str) -> Task:
    return next(t for t in tasks if t.id == id_)


def _result(item: StudyInput, outcome: Outcome, out: Path, key: str) -> InputResult:
    if outcome.status == "failed":
        return InputResult(input=item, status="failed", reason=outcome.reason, seconds=outcome.seconds,
                           key=key, internal=outcome.internal, detail=outcome.detail)
    return InputResult(input=item, status="processed", seconds=outcome.seconds, folder=out / item.id, key=outcome.key)


def summary_lines(result: StudyResult) -> list[str]:
    counts = {s: sum(r.status == s for r in result.inputs) for s in ("processed", "up to date", "failed")}
    lines = [f"study {result.study.name}: {len(result.inputs)} inputs: {counts['processed']} processed, "
             f"{counts['up to date']} up to date, {counts['failed']} failed ({result.seconds:.1f} s)"]
    for r in result.inputs:
        tail = f" ({r.seconds:.1f} s)" if r.status == "processed" else ""
        lines.append(f"  {r.input.id:<24} {r.status}{tail}")
    for r in result.failed:
        lines.append(f"failed: {r.input.id}: {r.reason}")
    for name in result.study.ignored:
        lines.append(f"ignored: {name} (not an input jawlab reads)")
    lines.append(f"study tables: {result.out / STUDY_FOLDER}" + ("" if result.rewritten else " (unchanged, nothing rewritten)"))
    if result.report is not None:
        lines.append(f"report: {result.report}")
    return lines


def run(args) -> int:
    result = study(args.study, out=args.out, jobs=args.jobs, scheduler=args.scheduler, config=args.config,
                   set=tuple(args.set or ()), retry_failed=args.retry_failed)
    for line in summary_lines(result):
        print(line)
    for r in result.failed:
        if r.internal:
            print(r.detail, file=sys.stderr)
        print(f"jawlab study: {r.input.id}: {r.reason}", file=sys.stderr)
    sys.stdout.flush()
    if any(r.internal for r in result.failed):
        return 1
    return 2 if result.failed else 0
