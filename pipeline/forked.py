"""A writer that gets ready while the command computes: a forked child process imports the
libraries the outputs need (pyarrow, Rerun: about half a second) on the second core while the
parent runs the simulation, then writes what the parent hands it.

`Writer(modules)` forks the child at once; `writer.run(function, *args)` hands it the call
(pickled through a pipe) and waits for it, raising in the parent whatever it raised (an
InputError keeps its one line). Where forking is not safe it does not fork and `run` calls the
function in this process: no os.fork (Windows), not the main thread, or Rerun already loaded
(its threads would be forked in the middle of their work: a test process, jawlab's API called
twice). The child never outlives the parent (PR_SET_PDEATHSIG on Linux) and is killed when
the parent leaves the block early (an error, Ctrl-C, SIGTERM), so nothing is written after
the command gave up; it writes only where the function writes (a result set's staging folder,
which only the parent commits).
"""

from __future__ import annotations

import contextlib
import importlib
import os
import pickle
import signal
import sys
import threading
from collections.abc import Iterator, Sequence

#: linux/prctl.h
_PR_SET_PDEATHSIG = 1


def can_fork() -> bool:
    """Forking here is safe: POSIX, the main thread, Rerun's threads not started."""
    return (hasattr(os, "fork") and threading.current_thread() is threading.main_thread()
            and "rerun" not in sys.modules and "rerun_bindings" not in sys.modules)


def _die_with_parent() -> None:
    with contextlib.suppress(Exception):  # best effort: Linux only
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)


def _read_all(fd: int) -> bytes:
    chunks = []
    while True:
        chunk = os.read(fd, 1 << 20)
        if not chunk:
            return b"".join(chunks)
        chunks.append(chunk)


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view):]


def _child(modules: Sequence[str], calls: int, replies: int) -> None:
    """The child's whole life: import, wait for the call, make it, say how it went. Never returns."""
    code = 1
    try:
        _die_with_parent()
        for name in modules:
            importlib.import_module(name)
        payload = _read_all(calls)
        if payload:  # empty: the parent gave up before handing anything over
            function, args = pickle.loads(payload)
            try:
                function(*args)
                reply = pickle.dumps((True, None))
            except Exception as exc:  # handed to the parent, which raises it
                try:
                    reply = pickle.dumps((False, exc))
                except Exception:
                    reply = pickle.dumps((False, RuntimeError(f"{type(exc).__name__}: {exc}")))
            _write_all(replies, reply)
            code = 0
    except BaseException:  # noqa: BLE001 - Ctrl-C, SIGTERM: the parent sees no reply and says why
        code = 1
    finally:
        os._exit(code)  # no atexit, no parent's buffers flushed twice, no `with` blocks of the parent's left


class Writer:
    """A forked child that imports `modules` now and runs one call later (module docstring)."""

    def __init__(self, modules: Sequence[str], fork: bool | None = None):
        """fork: None to fork where it is safe (can_fork), False never, True whenever os.fork exists
        on the main thread (a caller that knows no Rerun thread is working, e.g. a test)."""
        self.pid = None
        forkable = hasattr(os, "fork") and threading.current_thread() is threading.main_thread()
        if not (can_fork() if fork is None else fork and forkable):
            return
        calls_r, calls_w = os.pipe()
        replies_r, replies_w = os.pipe()
        sys.stdout.flush()
        sys.stderr.flush()
        pid = os.fork()
        if pid == 0:
            os.close(calls_w)
            os.close(replies_r)
            _child(modules, calls_r, replies_w)
        os.close(calls_r)
        os.close(replies_w)
        self.pid, self._calls, self._replies = pid, calls_w, replies_r

    def run(self, function, *args) -> None:
        """function(*args) in the child (or here, when it did not fork); raises what it raised."""
        if self.pid is None:
            function(*args)
            return
        payload = pickle.dumps((function, args), protocol=pickle.HIGHEST_PROTOCOL)
        try:
            _write_all(self._calls, payload)
        except BrokenPipeError:
            pass  # the child died: the missing reply says so
        os.close(self._calls)
        self._calls = None
        reply = _read_all(self._replies)
        _, status = os.waitpid(self.pid, 0)
        self.pid = None
        if not reply:
            raise RuntimeError(f"the writer process ended without writing (wait status {status})")
        ok, exc = pickle.loads(reply)
        if not ok:
            raise exc

    def close(self) -> None:
        """Stop the child if it is still there (the parent left early) and release the pipes."""
        if self.pid is not None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.pid, signal.SIGKILL)
            with contextlib.suppress(ChildProcessError):
                os.waitpid(self.pid, 0)
            self.pid = None
        for fd in (getattr(self, "_calls", None), getattr(self, "_replies", None)):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._calls = self._replies = None


@contextlib.contextmanager
def writer(modules: Sequence[str], fork: bool | None = None) -> Iterator[Writer]:
    """`Writer(modules)` for the block, closed (the child stopped) however the block ends."""
    w = Writer(modules, fork)
    try:
        yield w
    finally:
        w.close()
