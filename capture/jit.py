"""Compiled inner loops (numba) for the per-frame work of tracking.

Tracking a frame works on a few small arrays (a window per marker and camera, a
marker's handful of views), where a numpy or OpenCV call costs 1-3 us whatever its
size: the numpy paths took ~130 of them per frame, as much CPU as decoding the frame.
The kernels (capture.windows_kernel, capture.fast_step_kernel) do the same arithmetic
in one call each; they release the GIL, so the decoder threads run meanwhile.

Each kernel has a numpy path that stays callable (`compiled=False`) and is the tests'
reference for it. Kernels compile on first use and are cached in `__pycache__` beside
their module: the first run of a fresh clone pays the compilation (see
`warm_up`), later processes load the cache. With JAWLAB_JIT=0 in the environment, or
without numba, only the numpy paths run.
"""

from __future__ import annotations

import os

try:
    import numba
except ImportError:  # the numpy paths do everything, slower
    numba = None

#: Whether the kernels can run (numba imports).
AVAILABLE = numba is not None
#: Whether they run by default.
ENABLED = AVAILABLE and os.environ.get("JAWLAB_JIT", "1") != "0"


def njit(fn):
    """Compile `fn` lazily, cached on disk, without the GIL, with numpy's float semantics
    (x / 0 is inf or NaN, as in the numpy paths, not an exception)."""
    if numba is None:
        return fn
    return numba.njit(cache=True, nogil=True, error_model="numpy")(fn)


def use_compiled(compiled: bool | None) -> bool:
    """The kernels or the numpy path: `compiled` if given (True needs numba), else ENABLED."""
    if compiled is None:
        return ENABLED
    if compiled and not AVAILABLE:
        raise RuntimeError("compiled kernels need numba, which is not installed")
    return bool(compiled)


def warm_up() -> float:
    """Compile (or load from the cache) every kernel for the argument types tracking gives
    them, on a tiny made-up frame; returns the seconds it took. Without numba, 0."""
    if not AVAILABLE:
        return 0.0
    import time

    import numpy as np

    from .camera import Camera, Rig
    from .fast_step import FastStepSetup, fast_step, search_windows
    from .reconstruct import load_reconstruct_config
    from .windows import window_blobs

    t0 = time.perf_counter()
    config = load_reconstruct_config()
    image = np.zeros((64, 64), np.uint8)
    image[30:35, 30:35] = 200
    window_blobs([image, image], np.full((2, 1, 2), 32.0), np.full((2, 1), 10.0), config.detect, compiled=True)
    K = [[100.0, 0.0, 32.0], [0.0, 100.0, 32.0], [0.0, 0.0, 1.0]]
    rig = Rig([Camera("a", 64, 64, K), Camera("b", 64, 64, K, t=np.array([0.1, 0.0, 0.0]))])
    setup = FastStepSetup.of(rig, config.track, 1e-3, 3.0)
    position, velocity = np.array([[0.0, 0.0, 1.0]]), np.zeros((1, 3))
    age, trusted = np.zeros(1, dtype=int), np.ones(1, dtype=bool)
    predicted, px, uv, _ = search_windows(setup, position, velocity, age, 20.0, compiled=True)
    fast_step(setup, np.zeros((1, 1)), np.ones((1, 1), dtype=bool), px, position, velocity, age, trusted,
              predicted, uv, compiled=True)
    return time.perf_counter() - t0
