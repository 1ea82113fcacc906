"""Writing a file so that it is complete or absent: a hidden temporary beside it, renamed
into place once written.

The temporary is created with the mode a plain `open(path, "w")` (or `mkdir`) would give,
0o666 (0o777) less the umask, so the renamed result is readable as any other file the user
writes; `tempfile.mkstemp` would leave it private (0o600).
"""

from __future__ import annotations

import contextlib
import os
import secrets
from collections.abc import Iterator
from pathlib import Path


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
