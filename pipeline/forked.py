"""A helper process for the second core: a forked child that makes one call for the command
while the command works on. `jawlab replay`'s child imports what writing needs (pandas, pyarrow,
Rerun: about half a second) while the parent simulates, then writes the table and the recording;
`jawlab sweep`'s simulates every other batch of runs while the parent simulates the rest.

`Helper(modules)` forks the child at once (it imports `modules`); `helper.submit(function,
*args)` hands it the call (pickled through a pipe) and `helper.result()` waits for it, returning
its value or raising in the parent whatever it raised (an InputError keeps its one line);
`run` is both. Where forking is not safe it does not fork and the call is made in this process
at `result()`: no os.fork (Windows), other Python threads running (a notebook), or Rerun already
loaded (its threads would be forked in the middle of their work: a test process, jawlab's API
called twice). The child never outlives the parent (PR_SET_PDEATHSIG on Linux) and is killed
when the parent leaves the block early (an error, Ctrl-C, SIGTERM), so nothing is written
after the command gave up; it writes only where the function writes (a result set's staging
folder, which only the parent commits).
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
    """Forking here is safe: POSIX, the only Python thread (not a notebook's kernel, whose other
    threads may hold locks the child would inherit held), Rerun's threads not started."""
    return (hasattr(os, "fork") and threading.current_thread() is threading.main_thread()
            and threading.active_count() == 1 and "rerun" not in sys.modules and "rerun_bindings" not in sys.modules)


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
                reply = pickle.dumps((True, function(*args)), protocol=pickle.HIGHEST_PROTOCOL)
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


class Helper:
    """A forked child that imports `modules` now and makes one call later (module docstring)."""

    def __init__(self, modules: Sequence[str], fork: bool | None = None):
        """fork: None to fork where it is safe (can_fork), False never, True whenever os.fork exists
        on the main thread (a caller that knows no Rerun thread is working, e.g. a test)."""
        self.pid = self._calls = self._replies = self._here = None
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

    def submit(self, function, *args) -> None:
        """Hand function(*args) to the child (kept for `result` when there is none)."""
        if self.pid is None:
            self._here = (function, args)
            return
        payload = pickle.dumps((function, args), protocol=pickle.HIGHEST_PROTOCOL)
        try:
            _write_all(self._calls, payload)
        except BrokenPipeError:
            pass  # the child died: the missing reply says so
        os.close(self._calls)
        self._calls = None

    def result(self):
        """The submitted call's value; raises what it raised."""
        if self.pid is None:
            function, args = self._here
            self._here = None
            return function(*args)
        reply = _read_all(self._replies)
        _, status = os.waitpid(self.pid, 0)
        self.pid = None
        if not reply:
            raise RuntimeError(f"the helper process ended without a reply (wait status {status})")
        ok, value = pickle.loads(reply)
        if not ok:
            raise value
        return value

    def run(self, function, *args):
        """function(*args) in the child (or here, when it did not fork): submit, then result."""
        self.submit(function, *args)
        return self.result()

    def close(self) -> None:
        """Stop the child if it is still there (the parent left early) and release the pipes."""
        if self.pid is not None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.pid, signal.SIGKILL)
            with contextlib.suppress(ChildProcessError):
                os.waitpid(self.pid, 0)
            self.pid = None
        for fd in (self._calls, self._replies):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._calls = self._replies = None


@contextlib.contextmanager
def helper(modules: Sequence[str] = (), fork: bool | None = None) -> Iterator[Helper]:
    """`Helper(modules)` for the block, closed (the child stopped) however the block ends."""
    h = Helper(modules, fork)
    try:
        yield h
    finally:
        h.close()
