"""Writing a Rerun recording (.rrd) so that it is complete or absent, never truncated.

A recording is written to a hidden temporary file beside its destination through a
local `rr.RecordingStream` (never the global one) and renamed into place only after
the stream is closed, which is when Rerun writes the file's footer. An exception,
Ctrl-C or SIGTERM while logging leaves the destination untouched (an earlier file
stays as it was) and removes the temporary file. Only SIGKILL can leave the hidden
`.NAME.*.part` file behind; the destination is still complete or absent.
"""

from __future__ import annotations

import contextlib
import os
import signal
import tempfile
import threading
import uuid
from collections.abc import Iterator
from pathlib import Path

import rerun as rr

APPLICATION_ID = "jawlab"

# Timelines. A timeline's kind never changes within a recording:
#   frame     sequence: camera frame index of the capture
#   time      duration: capture time, seconds from the first frame
#   sim_time  duration: simulated time of the robot, seconds
FRAME = "frame"
TIME = "time"
SIM_TIME = "sim_time"


@contextlib.contextmanager
def _sigterm_raises() -> Iterator[None]:
    """While logging, turn SIGTERM into KeyboardInterrupt so the temporary file is removed."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.getsignal(signal.SIGTERM)
    if previous is not signal.SIG_DFL:  # someone else handles it: leave theirs alone
        yield
        return

    def handler(signum, frame):
        raise KeyboardInterrupt(f"signal {signum}")

    signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


@contextlib.contextmanager
def recording(
    path: str | os.PathLike,
    blueprint=None,
    *,
    application_id: str = APPLICATION_ID,
    name: str | None = None,
) -> Iterator[rr.RecordingStream]:
    """Yield a local RecordingStream writing to `path`, with `blueprint` as its default layout.

    The file appears at `path` only when the block finishes without error, complete with
    its footer. `name` is the recording's name shown in the viewer.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    rec = rr.RecordingStream(application_id, recording_id=str(uuid.uuid4()))
    closed = False
    try:
        with _sigterm_raises():
            rec.save(tmp, default_blueprint=blueprint)
            if name:
                rec.send_recording_name(name)
            yield rec
            rec.flush()
            rec.disconnect()  # writes the footer: only now is the file complete
            closed = True
            os.chmod(tmp, 0o644)
            os.replace(tmp, path)
    finally:
        if not closed:
            with contextlib.suppress(Exception):
                rec.disconnect()
        tmp.unlink(missing_ok=True)


def open_hint(path: str | os.PathLike) -> str:
    """The line the commands print after writing a recording."""
    return f"Rerun recording: {path}  (open it with: rerun {path}   or: jawlab view {path})"
