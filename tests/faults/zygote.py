"""A warm jawlab for tests that stop many runs: one process imports the command modules once
and forks a child per run, so a run costs its own work, not the 4-8 s of importing numpy,
scipy, pandas, pyarrow and rerun again (tests/faults/test_interrupts.py).

The child is what `python -c "from pipeline.cli import main; sys.exit(main(args))"` is after
its imports: it calls `pipeline.cli.main(args)` and leaves through `sys.exit`, so exit handlers
run as in a user's run. The test sends it signals by pid and sees its end through a pidfd;
the zygote reaps it and reports its exit code.
"""

from __future__ import annotations

import json
import os
import select
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

#: The modules every jawlab command imports (imported once, before any fork).
PRELOAD = ("pipeline.cli", "pipeline.process", "pipeline.replay_run", "pipeline.calibrate_session",
           "pipeline.synth_session", "pipeline.demo")


def serve() -> None:
    """The zygote's loop: one JSON request a line ({"args", "cwd", "log"}); answers "pid N",
    then "exit CODE" (negative: the signal that ended it) once the child is reaped."""
    import importlib

    for name in PRELOAD:
        importlib.import_module(name)
    print("ready", flush=True)
    for line in sys.stdin:
        request = json.loads(line)
        pid = os.fork()
        if pid == 0:
            os.setpgid(0, 0)  # its own process group: frozen with any helper it forks (pipeline.forked)
            log = os.open(request["log"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
            os.dup2(os.open(os.devnull, os.O_RDONLY), 0)
            os.dup2(log, 1)
            os.dup2(log, 2)
            os.chdir(request["cwd"])
            from pipeline.cli import main

            sys.exit(main(request["args"]))
        print(f"pid {pid}", flush=True)
        _, status = os.waitpid(pid, 0)
        print(f"exit {os.waitstatus_to_exitcode(status)}", flush=True)


class Zygote:
    """The test's side: `start(args)` -> pid, `wait(pid, timeout)` -> True when it ended,
    `exit_code()` -> its code once ended."""

    def __init__(self):
        self.proc = subprocess.Popen([sys.executable, "-c", "from tests.faults.zygote import serve; serve()"],
                                     cwd=ROOT, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                                     env=dict(os.environ, PYTHONPATH=str(ROOT)))
        assert self.proc.stdout.readline().strip() == "ready"
        self._pidfd = -1

    def start(self, args: list[str], log: Path) -> int:
        self.proc.stdin.write(json.dumps({"args": args, "cwd": str(ROOT), "log": str(log)}) + "\n")
        self.proc.stdin.flush()
        word, pid = self.proc.stdout.readline().split()
        assert word == "pid"
        try:
            self._pidfd = os.pidfd_open(int(pid))
        except ProcessLookupError:  # ended (and reaped) already
            self._pidfd = -1
        return int(pid)

    def wait(self, timeout: float) -> bool:
        """True once the child has ended (within `timeout` seconds)."""
        return self._pidfd < 0 or bool(select.select([self._pidfd], [], [], max(timeout, 0.0))[0])

    def exit_code(self) -> int:
        word, code = self.proc.stdout.readline().split()
        assert word == "exit"
        if self._pidfd >= 0:
            os.close(self._pidfd)
        self._pidfd = -1
        return int(code)

    def close(self) -> None:
        self.proc.stdin.close()
        self.proc.wait(timeout=60)
