"""Running a study's inputs: one task per input, in this process, on a local process pool
(`--jobs N`) or on a Dask distributed cluster (`--scheduler ADDRESS`), the same function
everywhere (`run_task`), so the outputs are the same whichever runs them.

A task processes one input into its own result set (pipeline.process with `out`), inside
the study's provenance scope, and returns an `Outcome`: what happened, the one-line
reason of a failure, the seconds it took and the resume key of what it wrote. A failure
never escapes a task: the others go on. A task also draws its input's section of the
study's report (pipeline.report.process_part), so that the figures are drawn side by side
in the workers and the report, written last in the study's own process, only assembles
them; a task with `process_input` false only draws (an input that is up to date).
"""

from __future__ import annotations

import os
import time
import traceback
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path

from jawcore import provenance
from jawcore.errors import InputError


@dataclass(frozen=True, kw_only=True)
class Task:
    """One input to process: where from, where to, with which settings (process's options)."""

    id: str
    source: Path
    out: Path
    config: Path | None = None
    overrides: Mapping = field(default_factory=dict)
    set: tuple[str, ...] = ()
    threads: int | None = None          # per task (OpenCV, numba); None: as the worker allows
    provenance: provenance.Provenance | None = None  # the study command's (line, time)
    process_input: bool = True           # False: the outputs are there, only draw the report's part
    report_part: bool = False            # draw the input's section of the report (Outcome.part)


@dataclass(frozen=True, kw_only=True)
class Outcome:
    id: str
    status: str                          # "processed", "failed"
    reason: str = ""                     # a failure's one line
    internal: bool = False               # a failure that is a bug (traceback in `detail`)
    detail: str = ""
    seconds: float = 0.0
    key: str = ""                        # resume key of what was written
    part: object = None                  # pipeline.report.ProcessPart, when the task drew it


def limit_threads(threads: int | None) -> None:
    """Let one task use `threads` cores for OpenCV's and numba's pools: tasks side by side
    on one machine otherwise each spread over every core and wait on each other. None (a
    Dask worker): what Dask gives each task's native pools, OMP_NUM_THREADS (its nanny sets
    1 by default, distributed.nanny.pre-spawn-environ; a cluster that gives a worker's
    tasks more cores sets it there), else the cores over the worker's threads. A worker
    cannot tell how many other workers share its node: the cluster's setting can."""
    if threads is None:
        try:
            from distributed import get_worker

            nthreads = get_worker().state.nthreads
        except (ImportError, ValueError):
            return
        given = os.environ.get("OMP_NUM_THREADS", "")
        threads = int(given) if given.isdigit() and int(given) > 0 else max(1, (os.cpu_count() or 1) // max(nthreads, 1))
    import cv2

    cv2.setNumThreads(threads)
    try:
        import numba

        numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
    except (ImportError, ValueError):
        pass


def settings_of(task: Task):
    """The effective settings process() will use for the task (pipeline.process_settings)."""
    from .process_settings import process_settings

    return process_settings(task.source, config=task.config, overrides=task.overrides, set=task.set)


def current_key(task: Task) -> str:
    """The resume key of the task's input and settings as they are now (no work done): made of
    what process() records (process.provenance_fields) and the version."""
    from .process_settings import provenance_fields

    record = provenance_fields(task.source, settings_of(task), task.config)
    return provenance.resume_key(provenance.jawlab_version(), provenance.git_commit()[0],
                                 provenance.digest(record["settings"]), [i["files"] for i in record["inputs"]])


def _calibrate_first(source: Path) -> None:
    """A session without calibration/cameras.toml is calibrated before its content is hashed
    (as `jawlab process` would, inside), so the recorded hashes are those of what it used."""
    if not source.is_dir():
        return
    from .session import load_session

    session = load_session(source)
    if not session.calibrated:
        from .calibrate_session import calibrate

        calibrate(session)


def run_task(task: Task) -> Outcome:
    """Process one input and draw its part of the report; never raises (a failure is an Outcome)."""
    t0 = time.perf_counter()
    if not task.process_input:
        return Outcome(id=task.id, status="drawn", part=_report_part(task), seconds=time.perf_counter() - t0)
    try:
        limit_threads(task.threads)
        from .process import process

        with provenance.scope(task.provenance):
            _calibrate_first(task.source)
            process(task.source, out=task.out, config=task.config, overrides=task.overrides, set=task.set)
        key = current_key(task)
    except InputError as exc:
        return Outcome(id=task.id, status="failed", reason=str(exc), seconds=time.perf_counter() - t0)
    except Exception as exc:  # a bug: keep the traceback for the report, go on with the others
        return Outcome(id=task.id, status="failed", reason=f"internal error: {exc.__class__.__name__}: {exc}",
                       internal=True, detail=traceback.format_exc(), seconds=time.perf_counter() - t0)
    part = _report_part(task) if task.report_part else None
    return Outcome(id=task.id, status="processed", seconds=time.perf_counter() - t0, key=key, part=part)


def _report_part(task: Task):
    """The input's section of the report, drawn from its outputs; None when drawing fails here
    (the report then draws it itself, and says why if it fails there too)."""
    try:
        from .report import process_part

        with provenance.scope(task.provenance):
            return process_part(task.out, task.id)
    except Exception:  # the study's own report tries again, where a failure is seen
        return None


# --- where the tasks run ---------------------------------------------------------------------

def run_here(tasks: Iterable[Task]) -> Iterator[Outcome]:
    for task in tasks:
        yield run_task(task)


def run_pool(tasks: list[Task], jobs: int) -> Iterator[Outcome]:
    """The tasks on `jobs` worker processes (spawned: a fresh interpreter, no inherited threads)."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    with ProcessPoolExecutor(max_workers=min(jobs, len(tasks)), mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = [pool.submit(run_task, t) for t in tasks]
        try:
            for future in as_completed(futures):
                yield future.result()
        except BaseException:
            for f in futures:
                f.cancel()
            raise


def run_dask(tasks: list[Task], address: str) -> Iterator[Outcome]:
    """The tasks on the Dask distributed scheduler at `address` (its workers must see the same
    files at the same paths and have jawlab installed)."""
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise InputError("--scheduler needs Dask's distributed package: pip install 'jawlab[cluster]'") from None
    try:
        client = Client(address, timeout="20s", set_as_default=False)
    except (OSError, TimeoutError, ValueError) as exc:
        raise InputError(f"--scheduler {address}: cannot reach a Dask scheduler there ({exc})") from None
    with client:
        futures = client.map(run_task, tasks, pure=False, key=[f"jawlab-study-{t.id}-{os.getpid()}-{time.time_ns()}"
                                                               for t in tasks])
        try:
            # this client's loop: it is not the default client (set_as_default=False above)
            for future in as_completed(futures, loop=client.loop):
                yield future.result()
        except BaseException:
            client.cancel(futures)
            raise


def runner(jobs: int, scheduler: str | None) -> Callable[[list[Task]], Iterator[Outcome]]:
    """Where to run a list of tasks: Dask at `scheduler`, a pool of `jobs`, or here (one job,
    or one task: a pool would only add its start-up)."""
    if scheduler:
        return lambda tasks: run_dask(tasks, scheduler)
    return lambda tasks: run_pool(tasks, jobs) if jobs > 1 and len(tasks) > 1 else run_here(tasks)
