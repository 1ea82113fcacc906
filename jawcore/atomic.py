"""Files and sets of files that appear whole or not at all.

One file: `atomic_path` writes a hidden temporary beside the destination and renames it
into place once written.

A set of files (everything one command writes into one folder): `ResultSet` stages the
set in a hidden sibling folder and swaps it in with one atomic rename (Linux
`renameat2(RENAME_EXCHANGE)`), so a reader sees the previous set or the new one, whole,
whatever moment the command is interrupted at (SIGINT, SIGTERM or SIGKILL). Files in the
destination that the command does not write (a user's notes, another command's outputs)
are kept: they are hard-linked into the staged folder before the swap, so they never
leave the destination. Each set carries a manifest (`.jawlab-set.json`) naming its files;
files of the previous set that the new one does not write are the only ones dropped, and
a file jawlab did not write is never replaced unless the command is told `--overwrite`.

A set is written under a staging name, but what its files record (a `source` path in
metadata, the provenance's inputs, a report's text) must name where the files will be:
while a set is being written, `final_path` and `final_text` name its staged paths by their
final ones (nested sets too: a command writing into another's staging folder), and the
writers (this module's, pipeline.files, the provenance, the Rerun text panels) pass what
they record through them.

Temporaries are created with the mode a plain `open(path, "w")` (or `mkdir`) would give,
0o666 (0o777) less the umask, so results are readable as any other file the user writes.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import json
import os
import re
import secrets
import shutil
import sys
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path

from . import provenance
from .errors import InputError

MANIFEST = ".jawlab-set.json"
STAGING = ".jawlab-staging"   # suffix of a set being written (or an old set being removed)
OLD = ".jawlab-old"           # suffix of the previous set while swapping without RENAME_EXCHANGE
_PID_FILE = ".jawlab-pid"
_RENAME_EXCHANGE = 2


def temporary_beside(path: str | os.PathLike, suffix: str = ".part", directory: bool = False) -> Path:
    """A new empty hidden file (or folder) `.NAME.<random>SUFFIX` beside `path`, whose parent
    is created if needed; the caller renames it onto `path` or removes it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    while True:
        tmp = path.with_name(f".{path.name}.{secrets.token_hex(4)}{suffix}")
        try:
            if directory:
                os.mkdir(tmp, 0o777)
            else:
                os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
            return tmp
        except FileExistsError:
            continue


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str = ".part") -> Iterator[Path]:
    """Yield a temporary path beside `path`; rename it onto `path` only if the block succeeds."""
    tmp = temporary_beside(path, suffix)
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_text(path: str | os.PathLike, text: str) -> None:
    """Write a text file atomically (staged paths in `text` named by their final ones)."""
    with atomic_path(path) as tmp:
        tmp.write_text(final_text(text))


# --- staged paths named by their final ones ----------------------------------------------------

#: The sets being written in this process: each staging root (as given, and absolute) -> its
#: destination (likewise).
_STAGED: dict[str, str] = {}


def _stage(root: Path, dest: Path) -> None:
    _STAGED[str(root)] = str(dest)
    _STAGED[str(root.absolute())] = str(dest.absolute())


def _unstage(root: Path) -> None:
    _STAGED.pop(str(root), None)
    _STAGED.pop(str(root.absolute()), None)


def final_text(text: str) -> str:
    """`text` with every staged path of a set being written named by its final path (the
    innermost set first, so a set staged inside another's staging folder maps through both)."""
    if not _STAGED or STAGING not in text:
        return text
    for root in sorted(_STAGED, key=len, reverse=True):
        if root in text:  # a staging root is a hidden, random name: no other path contains it
            text = re.sub(re.escape(root) + r"(?![\w.-])", lambda _, dest=_STAGED[root]: dest, text)
    return text


def final_path(path: str | os.PathLike) -> str:
    """`path` (as text) named by its final path if it lies in a set being written."""
    return final_text(str(path))


# --- checking a destination before the work starts --------------------------------------------

def _existing_ancestor(path: Path) -> Path:
    p = path
    while not p.exists():
        if p.parent == p:
            break
        p = p.parent
    return p


def check_output_folder(path: str | os.PathLike, option: str = "--out") -> Path:
    """`path` as an output folder: InputError (naming `option` and the path) when it is a file,
    sits under a file, or cannot be created or written. Creates nothing."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise InputError(f"{option} {path}: is a file, not a folder")
    anchor = _existing_ancestor(path.parent if not path.exists() else path)
    if anchor.exists() and not anchor.is_dir():
        raise InputError(f"{option} {path}: {anchor} is a file, not a folder")
    where = path.parent if path.exists() else anchor
    if not os.access(where, os.W_OK | os.X_OK):
        raise InputError(f"{option} {path}: {where} is not writable")
    return path


def check_output_file(path: str | os.PathLike, option: str = "--out") -> Path:
    """`path` as an output file: InputError when it is a folder or its folder cannot be written."""
    path = Path(path)
    if path.is_dir():
        raise InputError(f"{option} {path}: is a folder, not a file")
    anchor = _existing_ancestor(path.parent)
    if not anchor.is_dir():
        raise InputError(f"{option} {path}: {anchor} is a file, not a folder")
    if not os.access(anchor, os.W_OK | os.X_OK):
        raise InputError(f"{option} {path}: {anchor} is not writable")
    return path


_USER_ERRNOS = {errno.ENOSPC: "no space left on the device", errno.EDQUOT: "disk quota exceeded",
                errno.EROFS: "read-only file system", errno.EACCES: "permission denied",
                errno.EPERM: "operation not permitted"}


def user_os_error(exc: BaseException, where: str | os.PathLike) -> InputError | None:
    """An InputError for an OSError the user's machine caused (no space, read-only, permission),
    naming `where`; None for any other error (a bug)."""
    if isinstance(exc, OSError) and exc.errno in _USER_ERRNOS:
        return InputError(f"{where}: cannot write ({_USER_ERRNOS[exc.errno]})")
    return None


# --- sets of files -----------------------------------------------------------------------------

def _now_text() -> str:
    """The local time as ISO 8601 with microseconds and the UTC offset (2026-12-17T13:52:06.123456+0000)."""
    from datetime import datetime

    return datetime.now().astimezone().strftime("%Y-%m-%dT%H:%M:%S.%f%z")


@contextlib.contextmanager
def _signals_held() -> Iterator[None]:
    """Hold SIGINT and SIGTERM back for the block (they are delivered right after it), so a
    commit or an abort is never cut in the middle by a signal the command catches."""
    import signal

    held = {signal.SIGINT, signal.SIGTERM}
    try:
        previous = signal.pthread_sigmask(signal.SIG_BLOCK, held)
    except (AttributeError, OSError, ValueError):  # no pthread_sigmask (Windows)
        yield
        return
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _rmtree(path: Path) -> None:
    shutil.rmtree(path, ignore_errors=True)
    if path.exists() or path.is_symlink():
        with contextlib.suppress(OSError):
            path.unlink()


def recover(dest: str | os.PathLike) -> None:
    """Tidy what an interrupted set left beside `dest`: put back a previous set that a swap
    without RENAME_EXCHANGE had moved aside (when `dest` is absent), and remove staged sets
    whose process has ended. Only jawlab's own hidden names are touched."""
    dest = Path(dest)
    parent = dest.parent
    if not parent.is_dir():
        return
    prefix = f".{dest.name}."
    for entry in sorted(parent.iterdir()):
        name = entry.name
        if not name.startswith(prefix):
            continue
        if name.endswith(OLD) and entry.is_dir():
            if not dest.exists():
                os.rename(entry, dest)
            else:
                _rmtree(entry)
        elif name.endswith(STAGING) and entry.is_dir():
            pid_file = entry / _PID_FILE
            try:
                pid = int(pid_file.read_text().split()[0])
            except (OSError, ValueError, IndexError):
                pid = -1
            if pid != os.getpid() and (pid < 0 or not _pid_alive(pid)):
                _rmtree(entry)


def read_manifest(folder: str | os.PathLike) -> dict | None:
    """The manifest of the set in `folder` (its command, files, provenance), or None."""
    try:
        doc = json.loads((Path(folder) / MANIFEST).read_text())
    except (OSError, ValueError):
        return None
    return doc if isinstance(doc, dict) and isinstance(doc.get("files"), list) else None


def _files_under(root: Path) -> list[str]:
    """Relative paths (posix) of every file and symlink under `root`, and of empty folders with a
    trailing '/'."""
    out = []
    for folder, dirs, files in os.walk(root):
        rel = Path(folder).relative_to(root)
        for name in files:
            out.append((rel / name).as_posix())
        for name in dirs:
            p = Path(folder) / name
            if p.is_symlink():
                out.append((rel / name).as_posix())
        dirs[:] = [d for d in dirs if not (Path(folder) / d).is_symlink()]
        if not files and not dirs and folder != str(root):
            out.append(rel.as_posix() + "/")
    return out


def _carry(src: Path, dst: Path) -> None:
    """Put `src` (a file, a symlink or an empty folder) at `dst` without copying where a hard
    link can do."""
    dst.parent.mkdir(parents=True, exist_ok=True)
    if src.is_symlink():
        os.symlink(os.readlink(src), dst)
    elif src.is_dir():
        dst.mkdir(exist_ok=True)
    else:
        try:
            os.link(src, dst)
        except OSError:
            shutil.copy2(src, dst)


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths atomically (Linux renameat2 RENAME_EXCHANGE); False where unsupported."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        renameat2 = libc.renameat2
    except (OSError, AttributeError):
        return False
    at_fdcwd = -100
    if renameat2(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.ENOTSUP):
        return False
    raise OSError(err, os.strerror(err), str(a))


class ResultSet:
    """Everything one command writes into the folder `dest`, made visible together.

    Write the set's files under `.root` (a hidden sibling of `dest`), then `commit()`; or use
    it as a context manager, which commits when the block succeeds and removes the staged
    set otherwise (an exception, Ctrl-C, SIGTERM). Creating it checks the destination (a
    folder or absent, writable) before any work is done.

    `expected`: names the set will hold, checked against the destination up front: a file of
    that name that jawlab did not write (no manifest lists it) is refused unless `overwrite`.
    `refuse_nonempty`: refuse a destination with anything in it unless `overwrite` (synth).
    """

    def __init__(self, dest: str | os.PathLike, command: str, *, overwrite: bool = False,
                 refuse_nonempty: bool = False, expected: Iterable[str] = (), option: str = "--out"):
        dest = Path(dest)
        if dest.is_symlink():
            dest = dest.resolve()
        self.dest = check_output_folder(dest, option)
        self.command = command
        self.overwrite = overwrite
        self.option = option
        recover(self.dest)
        self.previous = read_manifest(self.dest) if self.dest.is_dir() else None
        if self.dest.is_dir() and not overwrite:
            if refuse_nonempty and any(True for _ in self.dest.iterdir()):
                raise InputError(f"{option} {self.dest}: the folder is not empty; pass --overwrite to replace "
                                 f"what jawlab wrote there (nothing else in it is removed)")
            self._refuse_foreign(expected)
        try:
            self.root = temporary_beside(self.dest, suffix=STAGING, directory=True)
            (self.root / _PID_FILE).write_text(f"{os.getpid()}\n")
        except OSError as exc:
            raise user_os_error(exc, self.dest) or InputError(f"{option} {self.dest}: cannot write ({exc})") from None
        _stage(self.root, self.dest)
        self.committed = False
        self.files: list[str] = []

    def _ours(self) -> set[str]:
        return set(self.previous["files"]) if self.previous else set()

    def _refuse_foreign(self, names: Iterable[str]) -> None:
        ours = self._ours()
        clash = [n for n in names if (self.dest / n).exists() and n not in ours
                 and not (n.endswith("/") or (self.dest / n).is_dir())]
        if clash:
            raise InputError(f"{self.option} {self.dest}: holds {', '.join(sorted(clash)[:3])}"
                             f"{' ...' if len(clash) > 3 else ''}, which jawlab did not write there; pass "
                             f"--overwrite to replace them, or choose another folder")

    def path(self, name: str) -> Path:
        """Where to write the set's file `name` (relative; folders made as needed)."""
        p = self.root / name
        p.parent.mkdir(parents=True, exist_ok=True)
        return p

    def __enter__(self) -> ResultSet:
        return self

    def __exit__(self, kind, exc, tb) -> bool:
        if kind is None:
            self.commit()
            return False
        self.abort()
        converted = user_os_error(exc, self.dest) if exc is not None else None
        if converted is not None:
            raise converted from None
        return False

    def abort(self) -> None:
        if not self.committed:
            with _signals_held():
                _rmtree(self.root)
            _unstage(self.root)

    def commit(self, manifest: Mapping | None = None) -> list[Path]:
        """Swap the staged set in; returns the paths of its files in `dest`. SIGINT and SIGTERM
        wait until it is done (SIGKILL cannot: see the module docstring). The manifest gets
        `manifest`'s fields and, unless given there, the run's provenance (jawcore.provenance)."""
        try:
            with _signals_held():
                return self._commit(manifest)
        except BaseException:
            self.abort()
            raise

    def _commit(self, manifest: Mapping | None) -> list[Path]:
        # The pid file stays until the swap, so that another jawlab's recover() leaves this alone.
        files = sorted(f for f in _files_under(self.root) if f not in (MANIFEST, _PID_FILE))
        if not self.overwrite:
            self._refuse_foreign([f for f in files if not f.endswith("/")])
        # to the microsecond: a command that takes under a second can write two sets within one
        doc = {"command": self.command, "written_at": _now_text(),
               "files": files, **(manifest or {})}
        if "provenance" not in doc and provenance.current() is not None:
            doc["provenance"] = provenance.as_dict()
        (self.root / MANIFEST).write_text(final_text(json.dumps(doc, indent=2)) + "\n")
        new = set(files)
        stale = self._ours() - new
        if not self.dest.exists():
            os.rename(self.root, self.dest)
        else:
            shutil.copymode(self.dest, self.root)
            carried = set()
            for rel in _files_under(self.dest):
                if rel in (MANIFEST, _PID_FILE) or rel in new or rel in stale or rel.rstrip("/") in new:
                    continue
                _carry(self.dest / rel, self.root / rel)
                carried.add(rel)
            if _exchange(self.root, self.dest):
                old = self.root
                # A file put into the destination while we were linking went with the old set:
                # bring it back rather than lose it.
                for rel in _files_under(old):
                    if rel in carried or rel in new or rel in stale or rel == MANIFEST or rel.endswith("/"):
                        continue
                    target = self.dest / rel
                    if not target.exists():
                        target.parent.mkdir(parents=True, exist_ok=True)
                        os.rename(old / rel, target)
                _rmtree(old)
            else:
                old = temporary_beside(self.dest, suffix=OLD, directory=True)
                old.rmdir()
                os.rename(self.dest, old)
                os.rename(self.root, self.dest)   # an interrupt between these: recover() puts old back
                _rmtree(old)
        (self.dest / _PID_FILE).unlink(missing_ok=True)
        _unstage(self.root)
        self.committed = True
        self.files = files
        return [self.dest / f for f in files if not f.endswith("/")]
