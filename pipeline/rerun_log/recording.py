"""Writing a Rerun recording (.rrd) so that it is complete or absent, never truncated.

A recording is written to a hidden temporary file beside its destination
(pipeline.files.atomic_path) through a local `rr.RecordingStream` (never the global
one) and renamed into place only after the stream is closed, which is when Rerun
writes the file's footer. An exception, Ctrl-C or SIGTERM while logging leaves the
destination untouched (an earlier file stays as it was) and removes the temporary file. Only SIGKILL can leave the hidden
`.NAME.*.part` file behind; the destination is still complete or absent.
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
import uuid
from collections.abc import Iterator
from typing import TYPE_CHECKING

from jawcore import provenance

from ..files import atomic_path

if TYPE_CHECKING:  # imported where a recording is written: open_hint and the names need no Rerun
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
    its footer. `name` is the recording's name shown in the viewer. The run's provenance
    (jawcore.provenance) is the recording's property `provenance`.
    """
    import rerun as rr

    with _sigterm_raises(), atomic_path(path) as tmp:
        rec = rr.RecordingStream(application_id, recording_id=str(uuid.uuid4()))
        closed = False
        try:
            rec.save(tmp, default_blueprint=blueprint)
            if name:
                rec.send_recording_name(name)
            send_provenance(rec)
            yield rec
            rec.flush()
            rec.disconnect()  # writes the footer: only now is the file complete
            closed = True
        finally:
            if not closed:
                with contextlib.suppress(Exception):
                    rec.disconnect()


def send_provenance(rec: rr.RecordingStream) -> None:
    """The run's provenance as the recording property `provenance` (shown in the viewer's
    recording panel): its headline fields, and all of it as JSON in `json`."""
    import rerun as rr

    p = provenance.current()
    if p is None:
        return
    rec.send_property("provenance", rr.AnyValues(
        jawlab_version=p.jawlab_version, git_commit=p.git_commit or "", command_line=" ".join(p.command_line),
        started_at=p.started_at, settings_hash=p.settings_hash, resume_key=p.resume_key, json=p.to_json()))


def open_hint(path: str | os.PathLike) -> str:
    """The line the commands print after writing a recording."""
    return f"Rerun recording: {path}  (open it with: rerun {path}   or: jawlab view {path})"
