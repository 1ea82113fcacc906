"""The .rrd writing discipline: a recording is complete (verifies, reads back) or absent."""

from __future__ import annotations

import signal
import textwrap

import numpy as np
import pytest
import rerun as rr

from pipeline.rerun_log.readback import read_rrd, timelines, verify
from pipeline.rerun_log.recording import recording
from tests.pipeline.interrupt import interrupt_while_logging


@pytest.fixture(autouse=True)
def strict():
    rr.set_strict_mode(True)


def _log_some(rec: rr.RecordingStream, n: int = 500) -> np.ndarray:
    values = np.sin(np.arange(n) / 10.0)
    rec.send_columns("series/a", indexes=[rr.TimeColumn("time", duration=np.arange(n) * 0.01)],
                     columns=rr.Scalars.columns(scalars=values))
    return values


def test_complete_file_verifies_and_round_trips(tmp_path):
    path = tmp_path / "out" / "x.rrd"
    with recording(path) as rec:
        values = _log_some(rec)
        assert not path.exists()  # nothing at the destination until the stream is closed
    ok, output = verify(path)
    assert ok, output
    entities = read_rrd(path)
    assert entities["/series/a"].num_rows == len(values)
    np.testing.assert_array_equal(entities["/series/a"].array("Scalars:scalars")[:, 0], values)
    assert timelines(path) == {"time": "duration"}
    assert list(path.parent.glob(".*.part")) == []


def test_error_while_logging_keeps_the_earlier_file(tmp_path):
    path = tmp_path / "x.rrd"
    with recording(path) as rec:
        _log_some(rec, 10)
    before = path.read_bytes()
    with pytest.raises(RuntimeError, match="stage failed"):
        with recording(path) as rec:
            _log_some(rec, 1000)
            raise RuntimeError("stage failed")
    assert path.read_bytes() == before
    assert list(tmp_path.glob(".*.part")) == []


def test_bad_data_raises_in_strict_mode(tmp_path):
    path = tmp_path / "x.rrd"
    with pytest.raises(Exception):
        with recording(path) as rec:
            rec.send_columns("bad", indexes=[rr.TimeColumn("time", duration=[0.0, 1.0, 2.0])],
                             columns=rr.Points3D.columns(positions=np.zeros((2, 3))))
    assert not path.exists()


CHILD = textwrap.dedent("""
    import sys, time
    import numpy as np
    import rerun as rr
    from pipeline.rerun_log.recording import recording
    with recording(sys.argv[1]) as rec:
        for k in range(10_000):
            rec.send_columns("s", indexes=[rr.TimeColumn("time", duration=np.arange(100) * 0.01 + k)],
                             columns=rr.Scalars.columns(scalars=np.ones(100)))
            if k == 20:
                print("logging", flush=True)
            time.sleep(0.01)
""")


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGKILL])
def test_interrupted_while_logging_leaves_no_file(tmp_path, sig):
    path = tmp_path / "x.rrd"
    run = interrupt_while_logging(CHILD, [str(path)], sig, (tmp_path, ".x.rrd.*.part"))
    assert run.parts_seen, "the recording is written to a hidden temporary file"
    assert run.returncode != 0
    assert not path.exists()
    if sig != signal.SIGKILL:  # SIGKILL cannot be caught: only then may the hidden file stay
        assert list(tmp_path.glob(".*.part")) == [], run.stderr
