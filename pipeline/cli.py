"""The `jawlab` command line.

Exit codes: 0 success, 2 bad input (one line naming the file and the problem),
1 internal error. Each subcommand's work lives in the module named in its
handler; this file only parses arguments and maps errors to exit codes.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from pathlib import Path

from jawcore import provenance
from jawcore.errors import InputError

# "module:function" of each subcommand's handler; the handler takes the parsed
# arguments and returns the exit code. Imported lazily so `--help` stays fast.
HANDLERS = {
    "robot": "pipeline.robot_report:run",
    "synth": "pipeline.synth_session:run",
    "calibrate": "pipeline.calibrate_session:run",
    "export-calibration": "pipeline.calibrate_session:run_export",
    "export": "pipeline.export:run",
    "process": "pipeline.process:run",
    "workspace": "pipeline.workspace_report:run",
    "replay": "pipeline.replay_run:run",
    "sweep": "pipeline.sweep:run",
    "demo": "pipeline.demo:run",
    "view": "pipeline.view:run",
    "report": "pipeline.report:run",
    "study": "pipeline.study:run",
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="jawlab",
        description="Jaw motion capture, jaw kinematics, muscle lengths and 6-UPS Stewart robot replay.",
    )
    parser.add_argument("--version", action="version", version=f"jawlab {_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    p = sub.add_parser("robot", help="print the robot's geometry and check it covers the jaw workspace")
    p.add_argument("--robot", type=Path, default=None, help="robot TOML (default: data/robot.toml)")

    p = sub.add_parser("synth", help="render a synthetic session (videos, calibration footage, truth)")
    p.add_argument("subject", type=Path, help="subject description TOML")
    p.add_argument("--out", type=Path, required=True, help="session folder to write (empty or new)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace what an earlier `jawlab synth` wrote in --out (nothing else there is removed)")

    p = sub.add_parser("calibrate", help="calibrate the cameras of a session from its board footage, or import "
                                         "another system's calibration (--from)")
    p.add_argument("session", type=Path, help="session folder")
    p.add_argument("--from", dest="source", type=Path, default=None, metavar="FILE",
                   help="import this calibration instead: Qualisys .qca.txt, Vicon .xcp, anipose / Pose2Sim .toml")
    p.add_argument("--camera", action="append", metavar="SESSION_NAME=FILE_NAME",
                   help="with --from: the file's name of a session camera (repeat per camera; default: same name)")
    p.add_argument("--length-unit", choices=("mm", "cm", "m"), default=None,
                   help="with --from FILE.toml: the unit of its translations (default: data/interop.toml, m)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace a calibration/cameras.toml or report.json that jawlab did not write")

    p = sub.add_parser("export-calibration", help="write a session's cameras as anipose / Pose2Sim calibration TOML")
    p.add_argument("session", type=Path, help="session folder (with calibration/cameras.toml)")
    p.add_argument("--out", type=Path, required=True, help="TOML file to write")
    p.add_argument("--length-unit", choices=("mm", "cm", "m"), default=None,
                   help="unit of the translations written (default: data/interop.toml, m as Pose2Sim)")

    p = sub.add_parser("process", help="markers, jaw pose, workspace and muscles from a session or a C3D file",
                       description="Settings: data/processing.toml, then --config FILE, then the recording's own "
                                   "[processing] table, then each --set, in that order (docs/processing.md).")
    p.add_argument("session", type=Path, metavar="INPUT",
                   help="session folder, marker file (C3D) or a markers.parquet written before")
    p.add_argument("--out", type=Path, default=None,
                   help="output folder (default: SESSION/out, FILE/out for a marker file)")
    p.add_argument("--config", type=Path, default=None, metavar="FILE",
                   help="processing TOML layered over data/processing.toml (same tables)")
    p.add_argument("--set", action="append", default=[], metavar="TABLE.KEY=VALUE",
                   help="one setting over the others, e.g. filter.window_samples=9 (repeatable)")
    p.add_argument("--markers", type=Path, default=None, metavar="FILE",
                   help="marker set TOML: the markers to use and their bodies (default: the input's own, "
                        "else data/markers.toml)")
    p.add_argument("--labels", type=Path, default=None, metavar="FILE",
                   help="label map TOML ([labels] our_name = \"their label\") for a marker file")
    p.add_argument("--rest", default=None, metavar="START,DURATION|auto",
                   help="the rest segment in seconds from the first frame, or auto (the stillest window)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace files in --out that jawlab did not write there (nothing else is removed)")
    p.add_argument("--show-config", action="store_true",
                   help="print the effective settings (TOML) and exit without processing")

    p = sub.add_parser("export", help="a processed output folder as TRC, OpenSim .mot, C3D and CSV")
    p.add_argument("folder", type=Path, metavar="DIR", help="a folder `jawlab process` wrote")
    p.add_argument("--out", type=Path, default=None, help="folder to write (default: DIR/export)")
    for kind, what in (("trc", "markers as TRC (mm)"), ("mot", "the jaw's six DOF as OpenSim .mot (inDegrees=yes)"),
                       ("c3d", "markers as C3D"), ("csv", "jaw pose and muscle lengths as CSV")):
        p.add_argument(f"--{kind}", action="store_true", help=f"{what} (none given: all four)")
    p.add_argument("--overwrite", action="store_true", help="replace files in --out that jawlab did not write")

    p = sub.add_parser("workspace", help="pooled workspace table (Table III layout) over processed sessions")
    p.add_argument("dirs", type=Path, nargs="+", metavar="DIR", help="processed session output folders")
    p.add_argument("--out", type=Path, default=None, help="CSV file to write")
    p.add_argument("--paper", action="store_true", help="show the paper's Table III beside ours")

    p = sub.add_parser("replay", help="replay a scenario on the simulated 6-UPS robot with force control")
    p.add_argument("scenario", help="scenario TOML, or a shipped scenario's name (data/scenarios/: fuzzy-10N, ...)")
    p.add_argument("--trajectory", type=Path, default=None, help="jaw_pose.parquet to replay")
    p.add_argument("--surface", default=None, metavar="WORKSPACE.csv|Z_MM",
                   help="the contact surface: a workspace table's z limit, or a height in mm about home "
                        "(default: the scenario's, else the workspace.csv beside the trajectory)")
    p.add_argument("--out", type=Path, default=None, help="output folder (default: out/replay/<scenario>)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace files in --out that jawlab did not write (nothing else there is removed)")

    p = sub.add_parser("sweep", help="one scenario over a grid of surfaces, forces and motions, fuzzy beside pure impedance")
    p.add_argument("scenario", help="scenario TOML, or a shipped scenario's name")
    p.add_argument("--grid", action="append", metavar="KEY=START:STOP:N[:log]",
                   help="a grid axis (repeatable): stiffness (N/m), surface_z (mm), force (N), sine_frequency (Hz), "
                        "sine_amplitude (mm)")
    p.add_argument("--out", type=Path, default=None, help="output folder (default: out/sweep/<scenario>)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace files in --out that jawlab did not write (nothing else there is removed)")

    p = sub.add_parser("demo", help="run the whole chain on the sample in data/")
    p.add_argument("--out", type=Path, default=Path("out/demo"), help="output folder (default: out/demo)")
    p.add_argument("--seconds", type=float, default=None,
                   help="render each sample subject for this long (default: its own duration_s)")
    p.add_argument("--overwrite", action="store_true", help="replace files in --out that jawlab did not write")

    p = sub.add_parser("view", help="open a Rerun recording in the viewer")
    p.add_argument("file", type=Path, help=".rrd file")
    p.add_argument("--screenshot", type=Path, default=None,
                   help="render off-screen (no display needed) and save a PNG here instead of opening a window")
    p.add_argument("--time", type=float, default=None,
                   help="with --screenshot: seconds on the recording's time axis (default: its middle)")

    p = sub.add_parser("report", help="an HTML page with figures (PNG) of the outputs in a folder")
    p.add_argument("dir", type=Path, metavar="DIR", help="a folder of jawlab outputs (process, replay, study, demo)")
    p.add_argument("--out", type=Path, default=None, help="report folder (default: DIR/report)")

    p = sub.add_parser("study", help="many recordings at once: parallel, resumable, on a Dask cluster; tables, report")
    p.add_argument("study", type=Path, metavar="STUDY", help="a folder of inputs, or a study.toml (docs/study.md)")
    p.add_argument("--out", type=Path, default=None, help="output folder (default: STUDY/out, or out/ beside study.toml)")
    p.add_argument("--jobs", type=int, default=None, help="worker processes on this machine (default: the cores)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run on the Dask distributed scheduler at ADDRESS (e.g. tcp://head:8786) instead")
    p.add_argument("--config", type=Path, default=None, help="processing TOML for every input (as process --config)")
    p.add_argument("--set", action="append", default=[], metavar="TABLE.KEY=VALUE",
                   help="a processing setting for every input (as process --set; repeatable)")
    p.add_argument("--retry-failed", action="store_true",
                   help="try again the inputs that failed on bad input though nothing about them changed")
    return parser


def _version() -> str:
    return provenance.jawlab_version()


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised like Ctrl-C so that what a command was writing is removed, not left half done."""


def _raise_terminated(signum, frame):
    raise Terminated(f"signal {signum}")


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser().parse_args(argv)
    module_name, func_name = HANDLERS[args.command].split(":")
    import signal

    if signal.getsignal(signal.SIGTERM) is signal.SIG_DFL:
        signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        handler = getattr(importlib.import_module(module_name), func_name)
        # What every output of this command records (the command adds its settings and inputs).
        with provenance.scope(provenance.Provenance.now(args.command, ["jawlab", *argv])):
            return int(handler(args) or 0)
    except InputError as exc:
        print(f"jawlab {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        print(f"jawlab {args.command}: {'terminated' if isinstance(exc, Terminated) else 'interrupted'}; "
              f"nothing half-written was left", file=sys.stderr)
        return 143 if isinstance(exc, Terminated) else 130
    except BrokenPipeError:  # `jawlab ... | head`: the reader left; stop quietly as other tools do
        import contextlib
        import io
        import os

        with contextlib.suppress(OSError, ValueError, io.UnsupportedOperation):  # no second error at exit's flush
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    except Exception as exc:  # an internal error: say so, with the traceback for a bug report
        import traceback

        traceback.print_exc()
        print(f"jawlab {args.command}: internal error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
