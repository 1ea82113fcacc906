"""Provenance: what produced a result, recorded in every file jawlab writes.

One record per run of a command (`Provenance`): the jawlab version (importlib.metadata)
and the git commit when run from a checkout, the versions of the libraries jawlab
depends on, the command line, the time, the effective settings in full with their hash,
and the content hashes of the input files.

One way for every writer to attach it: the command layer opens a `scope` (cli.main for
every command: version, libraries, command line, time; then the command itself, once it
knows them: settings and inputs), and the writers read `current()`:
  - Parquet: the schema metadata key `jawlab.provenance` (pipeline.files.write_parquet);
  - JSON results (metrics.json, summaries): a top-level "provenance" object (write_json);
  - CSV: a first line `# jawlab provenance: {...}` (`csv_header`; readers skip '#' lines);
  - Rerun: the recording property `provenance` (pipeline.rerun_log.recording);
  - a result set's manifest `.jawlab-set.json` (jawcore.atomic.ResultSet.commit).
Outside any scope the writers attach nothing (a library call that opened none).

`resume_key` is the hash that decides whether a result is still current (jawlab study):
the version and commit, the settings' hash and the inputs' content, and nothing about
when or how the run was started (RUN_FIELDS).
"""

from __future__ import annotations

import contextlib
import contextvars
import dataclasses
import hashlib
import json
import os
import platform
import re
import subprocess
import sys
import time
from collections.abc import Iterable, Iterator, Mapping
from functools import lru_cache
from pathlib import Path

#: The fields that say when and how a run was started: two runs of the same work differ
#: only there (and in timing figures), never in what decides a result.
RUN_FIELDS = ("started_at", "command_line")
#: Where a folder input's outputs of an earlier jawlab run sit: never part of its content.
_MANIFEST = ".jawlab-set.json"
_CHUNK = 1 << 20
_ROOT = Path(__file__).resolve().parent.parent


@lru_cache(maxsize=1)
def jawlab_version() -> str:
    """The installed jawlab's version (importlib.metadata), or 'unknown (not installed)'."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("jawlab")
    except PackageNotFoundError:
        return "unknown (not installed)"


@lru_cache(maxsize=1)
def git_commit() -> tuple[str | None, bool | None]:
    """(commit, dirty) of the checkout jawlab runs from; (None, None) for an installed copy."""
    if not (_ROOT / ".git").exists():
        return None, None
    try:
        top = subprocess.run(["git", "-C", str(_ROOT), "rev-parse", "--show-toplevel", "HEAD"],
                             capture_output=True, text=True, timeout=10)
        if top.returncode != 0:
            return None, None
        where, commit = top.stdout.split()[:2]
        if Path(where).resolve() != _ROOT:
            return None, None
        status = subprocess.run(["git", "-C", str(_ROOT), "status", "--porcelain", "--untracked-files=no"],
                                capture_output=True, text=True, timeout=10)
        return commit, bool(status.stdout.strip()) if status.returncode == 0 else None
    except (OSError, ValueError, subprocess.SubprocessError):
        return None, None


@lru_cache(maxsize=1)
def library_versions() -> dict[str, str]:
    """Python and the version of each library jawlab requires (its own metadata names them)."""
    from importlib.metadata import PackageNotFoundError, requires, version

    out = {"python": platform.python_version()}
    try:
        wanted = requires("jawlab") or []
    except PackageNotFoundError:
        wanted = []
    for spec in wanted:
        if "extra ==" in spec:
            continue
        name = re.match(r"[A-Za-z0-9._-]+", spec).group(0)
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = "not installed"
    return out


def canonical_json(value) -> str:
    """`value` as JSON text with sorted keys and no spaces: equal documents, equal text."""
    return json.dumps(_plain(value), sort_keys=True, separators=(",", ":"), ensure_ascii=False)


def digest(value) -> str:
    """'sha256:<hex>' of `value`'s canonical JSON."""
    return "sha256:" + hashlib.sha256(canonical_json(value).encode()).hexdigest()


def file_hash(path: str | os.PathLike) -> str:
    """'sha256:<hex>' of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(_CHUNK):
            h.update(block)
    return "sha256:" + h.hexdigest()


def _input_files(root: Path) -> Iterator[Path]:
    """The files of a folder input: hidden names and folders holding a jawlab result set
    (an earlier run's outputs) left out."""
    for folder, dirs, files in os.walk(root):
        here = Path(folder)
        dirs[:] = sorted(d for d in dirs if not d.startswith(".") and not (here / d / _MANIFEST).exists())
        for name in sorted(files):
            if not name.startswith("."):
                yield here / name


def input_record(path: str | os.PathLike) -> dict:
    """An input's content: {"path": absolute path, "files": {relative name: hash}} (a folder:
    every file in it; a file: itself)."""
    path = Path(path).absolute()
    if path.is_dir():
        files = {p.relative_to(path).as_posix(): file_hash(p) for p in _input_files(path)}
    else:
        files = {path.name: file_hash(path)}
    return {"path": str(path), "files": files}


def _plain(value):
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        value = dataclasses.asdict(value)
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, set, frozenset)):
        items = [_plain(v) for v in value]
        return sorted(items, key=repr) if isinstance(value, (set, frozenset)) else items
    if isinstance(value, Path):
        return str(value)
    if hasattr(value, "tolist"):  # numpy arrays and scalars
        return _plain(value.tolist())
    return value


@dataclasses.dataclass(frozen=True)
class Provenance:
    """What produced a result. `settings` is the effective settings in full (what the code
    read after layering), `inputs` a list of input_record()s."""

    jawlab_version: str
    git_commit: str | None
    git_dirty: bool | None
    libraries: dict
    command: str = ""
    command_line: tuple[str, ...] = ()
    started_at: str = ""
    settings: dict = dataclasses.field(default_factory=dict)
    inputs: tuple = ()

    @classmethod
    def now(cls, command: str = "", command_line: Iterable[str] | None = None) -> Provenance:
        commit, dirty = git_commit()
        line = tuple(command_line) if command_line is not None else (Path(sys.argv[0]).name, *sys.argv[1:])
        return cls(jawlab_version(), commit, dirty, dict(library_versions()), command, line,
                   time.strftime("%Y-%m-%dT%H:%M:%S%z"))

    @property
    def settings_hash(self) -> str:
        return digest(self.settings)

    @property
    def resume_key(self) -> str:
        """The hash of everything that decides the result: version, commit, settings, input content."""
        return resume_key(self.jawlab_version, self.git_commit, self.settings_hash,
                          [i["files"] for i in self.inputs])

    def replace(self, **fields) -> Provenance:
        if "inputs" in fields:
            fields["inputs"] = tuple(fields["inputs"])
        if "settings" in fields:
            fields["settings"] = _plain(fields["settings"])
        if "command_line" in fields:
            fields["command_line"] = tuple(fields["command_line"])
        return dataclasses.replace(self, **fields)

    def to_dict(self) -> dict:
        return {"jawlab_version": self.jawlab_version, "git_commit": self.git_commit, "git_dirty": self.git_dirty,
                "command": self.command, "command_line": list(self.command_line), "started_at": self.started_at,
                "libraries": self.libraries, "settings_hash": self.settings_hash, "settings": self.settings,
                "inputs": list(self.inputs), "resume_key": self.resume_key}

    def to_json(self) -> str:
        """As every writer records it: paths in a set being written named by their final ones."""
        from .atomic import final_text  # (atomic imports this module)

        return final_text(json.dumps(_plain(self.to_dict()), separators=(",", ":"), ensure_ascii=False))


def resume_key(version: str, commit: str | None, settings_hash: str, input_files: Iterable[Mapping]) -> str:
    return digest({"jawlab_version": version, "git_commit": commit, "settings_hash": settings_hash,
                   "inputs": list(input_files)})


def key_of(record: Mapping) -> str | None:
    """The resume key recomputed from a recorded provenance (a manifest's), None if it is not one."""
    try:
        return resume_key(record["jawlab_version"], record["git_commit"], digest(record["settings"]),
                          [i["files"] for i in record["inputs"]])
    except (KeyError, TypeError):
        return None


# --- the context the command layer sets and the writers read -----------------------------------

_CURRENT: contextvars.ContextVar[Provenance | None] = contextvars.ContextVar("jawlab_provenance", default=None)


def current() -> Provenance | None:
    """The provenance of the run in progress, or None outside any scope."""
    return _CURRENT.get()


@contextlib.contextmanager
def scope(provenance: Provenance | None = None, **fields) -> Iterator[Provenance]:
    """Within the block, `current()` is `provenance` (default: the current one, or a new one
    for this process's command line) with `fields` replaced, e.g. settings=..., inputs=[...]."""
    base = provenance or current() or Provenance.now()
    token = _CURRENT.set(base.replace(**fields) if fields else base)
    try:
        yield _CURRENT.get()
    finally:
        _CURRENT.reset(token)


def inputs(*paths: str | os.PathLike) -> list[dict]:
    """input_record() of each path (for scope(inputs=...))."""
    return [input_record(p) for p in paths]


# --- what each writer attaches -----------------------------------------------------------------

def as_dict() -> dict | None:
    """The current provenance as a JSON-ready dict (manifests, JSON results), or None."""
    p = current()
    return None if p is None else json.loads(p.to_json())


def metadata() -> dict[str, str]:
    """{"provenance": JSON text} for a file's key/value metadata (Parquet), or {}."""
    p = current()
    return {} if p is None else {"provenance": p.to_json()}


def csv_header() -> str:
    """The first line of a CSV result ('# jawlab provenance: {...}' and a newline), or ''."""
    p = current()
    return "" if p is None else f"# jawlab provenance: {p.to_json()}\n"


def from_csv(path: str | os.PathLike) -> dict | None:
    """The provenance in a CSV result's header comment, or None."""
    with open(path, encoding="utf-8") as f:
        first = f.readline()
    prefix = "# jawlab provenance: "
    return json.loads(first[len(prefix):]) if first.startswith(prefix) else None
