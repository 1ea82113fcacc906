"""jawlab's Python API: the functions behind the `jawlab` command, importable.

This package only re-exports: each name's home (and its docstring, with shapes and
units) is in capture/, replay/, pipeline/ or jawcore/ (`jawlab.API` says where). Names
are imported on first use, so `import jawlab` stays quick. SI units in arrays (m, rad,
s, N); tables read back from disk keep the files' units (mm, degrees).

    import jawlab
    result = jawlab.process("trial.c3d", set=["filter.window_samples=9"], out="trial-out")
    result.jaw.pose                                              # (F, 6) m and rad, smoothed
    result.workspace                                             # Table III: rows min, max; mm, deg
    run = jawlab.replay(jawlab.data_file("scenarios", "fuzzy-10N.toml"), out="r")
    run.metrics["steady_state_error_n"], run.run.force           # N; (S,) N over run.run.time (S,) s
    robot = jawlab.load_robot()                                  # data/robot.toml
    time_s, pose = jawlab.read_jaw_pose("out/jaw_pose.parquet")  # (F,) s, (F, 6) m and rad

Bad input raises `jawlab.InputError` (the command line prints it as one line, exit 2).
`jawlab.DATA_DIR` is the shipped configuration and sample (`jawlab.data_file("robot.toml")`).
"""

from importlib import import_module

from pipeline.cli import _version

#: The installed distribution's version (pyproject.toml), as `jawlab --version` prints it.
__version__ = _version()

#: Each name of the API and the module it comes from.
API = {
    "process": "pipeline.process",
    "process_settings": "pipeline.process",
    "replay": "pipeline.replay_run",
    "demo": "pipeline.demo",
    "synthesize": "pipeline.synth_session",
    "DATA_DIR": "jawcore.paths",
    "data_file": "jawcore.paths",
    "InputError": "jawcore.errors",
    "MarkerSet": "capture.markerset",
    "load_marker_set": "capture.markerset",
    "MarkerTrajectories": "capture.trajectories",
    "read_c3d": "capture.c3d",
    "load_session": "pipeline.session",
    "load_processing_config": "pipeline.process_config",
    "load_muscles": "pipeline.muscles",
    "read_markers": "pipeline.tables",
    "read_jaw_pose": "pipeline.tables",
    "read_muscles": "pipeline.tables",
    "read_workspace_csv": "pipeline.tables",
    "load_robot": "replay.robot",
    "load_control": "replay.control",
    "load_scenario": "replay.scenario",
}

__all__ = ["__version__", *API]


def __getattr__(name: str):
    if name not in API:
        raise AttributeError(f"module 'jawlab' has no attribute {name!r}")
    value = getattr(import_module(API[name]), name)
    globals()[name] = value  # once imported, a plain attribute
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(API))
