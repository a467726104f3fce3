"""``opencood-radar`` command-line entry point.

Each command lives in its own module exposing ``add_arguments(parser)`` and ``run(args) -> int``;
modules are imported only when their command is used, so ``opencood-radar --help`` stays fast and
a missing optional dependency affects only the command that needs it.
"""
from __future__ import annotations

import argparse
import importlib
import sys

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


def build_parser(load=None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="opencood-radar", description="4D radar for OpenCOOD-style cooperative 3D detection"
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if load == name:
            importlib.import_module(module).add_arguments(p)
    return parser


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    cmd = argv[0] if argv and argv[0] in COMMANDS else None
    if cmd is not None:
        try:
            importlib.import_module(COMMANDS[cmd][0])
        except ModuleNotFoundError as exc:
            print(f"opencood-radar {cmd}: unavailable ({exc})", file=sys.stderr)
            return 2
    parser = build_parser(load=cmd)
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    module = importlib.import_module(COMMANDS[args.command][0])
    return int(module.run(args) or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
