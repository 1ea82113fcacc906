"""jawcore.atomic.ResultSet: a command's files appear whole or not at all, under any
interrupt, and the user's own files in the destination are never lost.

The sets are written by a child process that is killed (SIGKILL, SIGTERM, SIGINT) at
seeded random moments, including inside the commit (its steps slowed down so the kill
can land there); after each, the destination must hold the previous set or the new one,
whole, and the user's file byte for byte.
"""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from jawcore.atomic import MANIFEST, ResultSet, read_manifest, recover
from jawcore.errors import InputError

ROOT = Path(__file__).resolve().parents[2]
NAMES = ["a.parquet", "b.parquet", "tables/c.csv", "d.rrd"]

CHILD = textwrap.dedent("""
    import os, signal, sys, time
    from pathlib import Path
    import jawcore.atomic as atomic
    from pipeline.cli import _raise_terminated
    signal.signal(signal.SIGTERM, _raise_terminated)  # as the jawlab command line does
    dest, run, slow, exchange = Path(sys.argv[1]), sys.argv[2], float(sys.argv[3]), sys.argv[4] == "1"
    names = sys.argv[5:]
    if slow:  # stretch the commit's steps so that a kill can land inside them
        carry, rename = atomic._carry, os.rename
        def slow_carry(*a):
            time.sleep(slow); carry(*a)
        def slow_rename(*a):
            time.sleep(slow); rename(*a)
        atomic._carry = slow_carry
        atomic.os.rename = slow_rename
    if not exchange:
        atomic._exchange = lambda a, b: False
    print("started", flush=True)
    with atomic.ResultSet(dest, "test") as rs:
        for n in names:
            time.sleep(0.01)
            rs.path(n).write_text(run + ":" + n)
""")


def write_set(dest: Path, run: str, names=NAMES) -> None:
    with ResultSet(dest, "test") as rs:
        for n in names:
            rs.path(n).write_text(f"{run}:{n}")


def state(dest: Path) -> str:
    """'old', 'new' or a description of a mixed or broken folder."""
    if not dest.is_dir():
        return "absent"
    runs = set()
    for n in NAMES:
        p = dest / n
        if not p.is_file():
            return f"missing {n}"
        runs.add(p.read_text().split(":")[0])
    manifest = read_manifest(dest)
    if manifest is None or manifest["files"] != sorted(NAMES):
        return f"bad manifest {manifest}"
    return runs.pop() if len(runs) == 1 else f"mixed {sorted(runs)}"


def run_child(dest: Path, run: str, kill_after: float, sig: int, slow: float, exchange: bool) -> int:
    proc = subprocess.Popen([sys.executable, "-c", CHILD, str(dest), run, str(slow), "1" if exchange else "0",
                             *NAMES], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert proc.stdout.readline().strip() == "started"
    time.sleep(kill_after)
    proc.send_signal(sig)
    proc.wait(timeout=30)
    return proc.returncode


@pytest.mark.parametrize("exchange", [True, False], ids=["rename-exchange", "two-renames"])
def test_interrupted_sets_are_old_or_new_whole(tmp_path, exchange):
    rng = random.Random(11)
    dest = tmp_path / "out"
    write_set(dest, "old")
    (dest / "notes.txt").write_text("the user's notes")
    (dest / "mine").mkdir()
    (dest / "mine" / "x.txt").write_text("the user's folder")
    seen = {"old": 0, "new": 0}
    for i in range(36):
        sig = [signal.SIGKILL, signal.SIGTERM, signal.SIGINT][i % 3]
        slow = 0.02 if i % 2 else 0.0
        run_child(dest, f"run{i}", rng.uniform(0.0, 0.2), sig, slow, exchange)
        if sig != signal.SIGKILL:  # a caught signal removes its staging at once
            assert not [p for p in tmp_path.iterdir() if p.name != "out"], list(tmp_path.iterdir())
        recover(dest)  # what the next jawlab run does first (a no-op with RENAME_EXCHANGE)
        s = state(dest)
        assert s in ("old", f"run{i}") or s.startswith("run"), f"try {i} ({sig!r}, slow {slow}): {s}"
        assert s != "absent"
        seen["new" if s == f"run{i}" else "old"] += 1
        assert (dest / "notes.txt").read_text() == "the user's notes"
        assert (dest / "mine" / "x.txt").read_text() == "the user's folder"
    # both outcomes happened: the kills landed before and after the swap
    assert seen["old"] > 3 and seen["new"] > 3, seen
    # the next set tidies what killed runs left
    write_set(dest, "final")
    assert state(dest) == "final"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_foreign_files_kept_stale_ours_dropped(tmp_path):
    dest = tmp_path / "out"
    write_set(dest, "one", NAMES + ["extra.txt"])
    (dest / "notes.txt").write_text("mine")
    inode = (dest / "notes.txt").stat().st_ino
    write_set(dest, "two")
    assert not (dest / "extra.txt").exists()  # ours before, not written now
    assert (dest / "notes.txt").read_text() == "mine" and (dest / "notes.txt").stat().st_ino == inode
    assert json.loads((dest / MANIFEST).read_text())["files"] == sorted(NAMES)


def test_a_file_jawlab_did_not_write_is_not_replaced(tmp_path):
    dest = tmp_path / "out"
    dest.mkdir()
    (dest / "a.parquet").write_text("someone else's")
    with pytest.raises(InputError, match="holds a.parquet, which jawlab did not write there; pass --overwrite"):
        ResultSet(dest, "test", expected=["a.parquet"])
    with pytest.raises(InputError, match="which jawlab did not write"):
        write_set(dest, "x")
    assert (dest / "a.parquet").read_text() == "someone else's"
    with ResultSet(dest, "test", overwrite=True) as rs:
        rs.path("a.parquet").write_text("ours")
    assert (dest / "a.parquet").read_text() == "ours"


def test_refuse_nonempty(tmp_path):
    (tmp_path / "s").mkdir()
    (tmp_path / "s" / "notes.txt").write_text("x")
    with pytest.raises(InputError, match="not empty; pass --overwrite"):
        ResultSet(tmp_path / "s", "synth", refuse_nonempty=True)


def test_destinations_checked_before_the_work(tmp_path):
    (tmp_path / "f").write_text("")
    with pytest.raises(InputError, match="is a file, not a folder"):
        ResultSet(tmp_path / "f", "x")
    with pytest.raises(InputError, match="f is a file, not a folder"):
        ResultSet(tmp_path / "f" / "sub", "x")
    if os.geteuid() != 0:  # root writes anywhere
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o555)
        with pytest.raises(InputError, match="not writable"):
            ResultSet(ro / "out", "x")


def test_error_inside_leaves_the_previous_set(tmp_path):
    dest = tmp_path / "out"
    write_set(dest, "old")
    with pytest.raises(RuntimeError):
        with ResultSet(dest, "test") as rs:
            rs.path("a.parquet").write_text("half")
            raise RuntimeError("boom")
    assert state(dest) == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_no_space_is_a_user_error(tmp_path):
    import errno

    with pytest.raises(InputError, match="no space left on the device"):
        with ResultSet(tmp_path / "out", "test"):
            raise OSError(errno.ENOSPC, "No space left on device")


def test_what_a_staged_set_records_names_its_final_paths(tmp_path, monkeypatch):
    """A set written inside another's staging folder (the demo's process run): the text its
    writers record names where the files end up, through both sets; a path elsewhere, a
    failed set and a committed one are left as they are."""
    from jawcore import provenance
    from jawcore.atomic import final_text, write_text

    monkeypatch.chdir(tmp_path)
    dest = Path("outer")  # as a user names it: relative
    with ResultSet(dest, "outer") as outer:
        with ResultSet(outer.root / "inner", "inner") as inner:
            text = f"{inner.root / 'x'} {(outer.root / 'y').absolute()} {tmp_path / 'z'} {outer.root}-not"
            write_text(inner.path("a.txt"), text)
            with provenance.scope(inputs=provenance.inputs(inner.path("a.txt"))):
                record = json.loads(provenance.current().to_json())
        assert ".jawlab-staging" not in (outer.root / "inner" / MANIFEST).read_text()
        staged = outer.root
    assert (dest / "inner" / "a.txt").read_text() == (f"{dest / 'inner' / 'x'} {(dest / 'y').absolute()} "
                                                      f"{tmp_path / 'z'} {staged}-not")
    assert record["inputs"][0]["path"] == str((dest / "inner" / "a.txt").absolute())
    assert final_text(str(staged / "y")) == str(staged / "y")  # committed: nothing staged any more
    with pytest.raises(RuntimeError), ResultSet(Path("failed"), "x") as failed:
        raise RuntimeError
    assert final_text(str(failed.root)) == str(failed.root)
