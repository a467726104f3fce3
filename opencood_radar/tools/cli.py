"""``opencood-radar`` command-line entry point.

Each command lives in its own module exposing ``add_arguments(parser)`` and ``run(args) -> int``;
modules are imported only when their command is used, so ``opencood-radar --help`` stays fast and
a missing optional dependency affects only the command that needs it.

One error style for every command (:func:`run_command`): a user error -- a bad hypes key or data file
(:class:`~opencood_radar.errors.OpencoodRadarError`: ``ConfigError``, ``DataError`` ...), a path that is not
there (``FileNotFoundError``), a bad argument value -- prints ONE line ``opencood-radar CMD: error: WHAT`` on
stderr and exits 2; an unexpected failure prints one line naming the exception and exits 1. ``--debug``
(anywhere before a ``--``) shows the full traceback instead. Ctrl-C exits 130.
"""
from __future__ import annotations

import argparse
import importlib
import sys

from opencood_radar.errors import UsageError  # noqa: F401 - the tools raise it through here

# command -> (module, one-line help)
COMMANDS = {
    "simulate": ("opencood_radar.tools.simulate", "write a synthetic OPV2V-R dataset (LiDAR, 4D radar, cameras)"),
    "stats": ("opencood_radar.tools.stats", "point-cloud statistics of a dataset folder per sensor and split"),
    "weather": ("opencood_radar.tools.weather", "build an Adver-City-R-like copy with LiDAR/camera rain and fog"),
    "train": ("opencood_radar.tools.train", "train a model from a hypes YAML"),
    "inference": ("opencood_radar.tools.inference", "evaluate a trained model (AP@0.3/0.5/0.7)"),
    "visualize": ("opencood_radar.tools.visualize", "BEV pictures of a trained model's detections (headless; --compare, --sequence)"),
    "info": ("opencood_radar.tools.info", "what a run folder holds: checkpoints, selected epoch, provenance"),
    "reproduce": ("opencood_radar.tools.reproduce", "reproduce the paper's tables and figures"),
    "demo": ("opencood_radar.tools.demo", "simulate, train tiny LiDAR / LiDAR-radar models, evaluate clear vs fog"),
    "truckscenes-prepare": ("opencood_radar.tools.truckscenes_prepare",
                            "split MAN TruckScenes (clear/overcast vs fog, 80/10/10) for the PointPillars ablation"),
    "bench": ("opencood_radar.tools.bench", "speed and memory benchmarks, figures side by side"),
    "hypes": ("opencood_radar.tools.hypes", "convert an official Where2comm / BM2CP hypes YAML into ours"),
    "host-train": ("opencood_radar.host.train", "run OpenCOOD's own training with the radar plugin registered"),
    "host-inference": ("opencood_radar.host.inference", "run OpenCOOD's own inference with the plugin registered"),
}

DEBUG_FLAG = "--debug"


def error_line(cmd: str, msg) -> int:
    """Print the one error line of ``cmd`` on stderr; returns 2 (the exit status of a user error)."""
    text = " ".join(str(msg).split()) or "failed"
    print(f"opencood-radar {cmd}: error: {text}", file=sys.stderr)
    return 2


def user_message(exc: BaseException) -> str:
    """The one-line message of a user error: a missing file names the path."""
    if isinstance(exc, OSError) and getattr(exc, "filename", None) and getattr(exc, "strerror", None):
        return f"{exc.filename}: {exc.strerror.lower()}"
    return str(exc)


def _is_user_error(exc: BaseException) -> bool:
    from opencood_radar.errors import OpencoodRadarError

    return isinstance(exc, (OpencoodRadarError, FileNotFoundError, NotADirectoryError, IsADirectoryError))


def run_command(cmd: str, func, args, debug: bool = False) -> int:
    """``func(args)`` under the one error style (see the module docstring); ``debug`` re-raises."""
    try:
        return int(func(args) or 0)
    except KeyboardInterrupt:
        if debug:
            raise
        print(f"opencood-radar {cmd}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # noqa: BLE001 - the single place errors become one line
        if debug:
            raise
        if _is_user_error(exc):
            return error_line(cmd, user_message(exc))
        print(f"opencood-radar {cmd}: internal error: {type(exc).__name__}: {' '.join(str(exc).split())} "
              f"(run again with --debug for the traceback)", file=sys.stderr)
        return 1


def split_debug(argv):
    """``(argv without --debug, whether it was given)``; a ``--debug`` after ``--`` belongs to a wrapped tool."""
    argv = list(argv)
    head, sep, tail = (argv[:argv.index("--")], ["--"], argv[argv.index("--") + 1:]) if "--" in argv \
        else (argv, [], [])
    debug = DEBUG_FLAG in head
    return [a for a in head if a != DEBUG_FLAG] + sep + tail, debug


def build_parser(load=None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="opencood-radar", description="4D radar for OpenCOOD-style cooperative 3D detection",
        epilog="--debug (anywhere on the line): show the full traceback of an error instead of its one line"
    )
    parser.add_argument(DEBUG_FLAG, action="store_true", help="full traceback on errors (default: one line)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if load == name:
            importlib.import_module(module).add_arguments(p)
    return parser


def main(argv=None) -> int:
    argv, debug = split_debug(sys.argv[1:] if argv is None else argv)
    cmd = argv[0] if argv and argv[0] in COMMANDS else None
    if cmd is not None:
        try:
            importlib.import_module(COMMANDS[cmd][0])
        except ModuleNotFoundError as exc:
            if debug:
                raise
            return error_line(cmd, f"unavailable ({exc})")
    parser = build_parser(load=cmd)
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    module = importlib.import_module(COMMANDS[args.command][0])
    return run_command(args.command, module.run, args, debug=debug)


def module_main(cmd: str, argv=None) -> int:
    """``python -m opencood_radar.tools.<cmd> ARGS`` (or the file path, as OpenCOOD's README types its tools):
    the same as ``opencood-radar <cmd> ARGS``."""
    return main([cmd] + list(sys.argv[1:] if argv is None else argv))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
