"""``opencood-radar host-inference``: OpenCOOD's own ``opencood.tools.inference`` with the plugin registered.

    opencood-radar host-inference --model_dir RUN_DIR --fusion_method intermediate [--save_npy] [-- EXTRA]
    python -m opencood_radar.host.inference --model_dir ...

Writes ``RUN_DIR/eval.yaml`` (OpenCOOD 0.1.19 keys ``ap30, ap_50, ap_70``).
"""
from __future__ import annotations

import sys

from opencood_radar.host._launch import add_flags, opencood_argv, run_tool, standalone

TOOL = "opencood.tools.inference"
FLAGS = (
    ("--model_dir", "value", "trained run folder (config.yaml + net_epoch<N>.pth)"),
    ("--fusion_method", "value", "late, early or intermediate (radar datasets: intermediate)"),
    ("--show_vis", "switch", "show image visualisation (needs a display)"),
    ("--show_sequence", "switch", "show video visualisation (needs a display)"),
    ("--save_vis", "switch", "save visualisation images into RUN_DIR/vis"),
    ("--save_npy", "switch", "save predictions and ground truth into RUN_DIR/npy"),
)


def add_arguments(parser) -> None:
    add_flags(parser, FLAGS, TOOL)


def run(args) -> int:
    return run_tool(TOOL, opencood_argv(args, FLAGS))


def main(argv=None) -> int:
    return standalone(add_arguments, run, "python -m opencood_radar.host.inference", argv)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
