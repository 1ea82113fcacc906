"""pipeline.forked: the child writes what it is handed, its errors reach the parent as they were
raised, and it never outlives a parent that gives up."""

from __future__ import annotations

import os

import pytest

from jawcore.errors import InputError
from pipeline import forked
from pipeline.files import write_text


def _refuse(path):
    raise InputError(f"{path}: cannot write (no space left on device)")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def test_the_child_writes_what_it_is_handed(tmp_path):
    with forked.helper(["json"], fork=True) as w:
        assert w.pid is not None and w.pid != os.getpid()
        w.run(write_text, tmp_path / "a.txt", "from the child\n")
    assert (tmp_path / "a.txt").read_text() == "from the child\n"


def test_an_error_in_the_child_is_raised_in_the_parent(tmp_path):
    with forked.helper(["json"], fork=True) as w, pytest.raises(InputError, match="a.txt: cannot write"):
        w.run(_refuse, tmp_path / "a.txt")


def test_leaving_early_stops_the_child():
    with pytest.raises(KeyboardInterrupt), forked.helper(["json"], fork=True) as w:
        pid = w.pid
        raise KeyboardInterrupt
    assert not _alive(pid)  # killed and reaped, not left waiting for a call that never comes


def test_the_childs_value_comes_back():
    with forked.helper(fork=True) as h:
        h.submit(sorted, [3, 1, 2])
        assert h.result() == [1, 2, 3]


def test_no_fork_runs_here(tmp_path):
    with forked.helper(["json"], fork=False) as w:
        assert w.pid is None
        w.run(write_text, tmp_path / "b.txt", "here\n")
    assert (tmp_path / "b.txt").read_text() == "here\n"
