"""Stopping a jawlab run in the middle of writing its Rerun recording (for the tests of
complete-or-absent .rrd files)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

#: What the child runs by default: the jawlab command line on its arguments.
RUN_CLI = """
    from pipeline.cli import main
    sys.exit(main(sys.argv[1:]))
"""


def pause_after(target: str, then: str = RUN_CLI) -> str:
    """Child code for `interrupt_while_logging`: it runs `then` with the function `target`
    ("module:function", the run's last logging stage) replaced by one that calls it, prints
    "logging" and waits a minute: everything is logged, the recording not closed."""
    module, function = target.split(":")
    return textwrap.dedent(f"""
        import importlib, sys, time
        _module = importlib.import_module("{module}")
        _logged = _module.{function}

        def _log_then_wait(*args, **kwargs):
            _logged(*args, **kwargs)
            print("logging", flush=True)
            time.sleep(60)

        _module.{function} = _log_then_wait
    """) + textwrap.dedent(then)


@dataclass
class Interrupted:
    returncode: int
    stderr: str
    parts_seen: list[Path]  # the hidden temporary files present when the signal was sent


def interrupt_while_logging(code: str, args: list[str], sig: int, parts: tuple[Path, str]) -> Interrupted:
    """Run `python -c code *args` from the project root; once it prints the line "logging",
    note the files matching `parts` (folder, glob) and send it `sig`."""
    proc = subprocess.Popen([sys.executable, "-c", code, *args], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=dict(os.environ, PYTHONPATH=str(ROOT)),
                            # a suite started in the background by a shell without job control inherits
                            # SIGINT ignored, and so would the child: give it a user's terminal default
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        for line in proc.stdout:
            if line.strip() == "logging":
                break
        folder, pattern = parts
        seen = list(folder.glob(pattern))
        proc.send_signal(sig)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return Interrupted(proc.returncode, proc.stderr.read(), seen)
