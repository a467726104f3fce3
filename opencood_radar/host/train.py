"""``opencood-radar host-train``: OpenCOOD's own ``opencood.tools.train`` with the radar plugin registered.

    opencood-radar host-train --hypes_yaml hypes_yaml/opv2v_r/<model>.yaml [--model_dir DIR] [-- EXTRA]
    python -m opencood_radar.host.train --hypes_yaml ...

OpenCOOD 0.1.19 writes its run folder into ``<site-packages>/opencood/logs/<name>_<timestamp>/``.
"""
from __future__ import annotations

import sys

from opencood_radar.host._launch import add_flags, opencood_argv, run_tool, standalone

TOOL = "opencood.tools.train"
FLAGS = (
    ("--hypes_yaml", "value", "hypes YAML (OpenCOOD schema; radar core_method names, see docs/host.md)"),
    ("--model_dir", "value", "continue training from this run folder (reads its config.yaml)"),
)


def add_arguments(parser) -> None:
    add_flags(parser, FLAGS, TOOL)


def run(args) -> int:
    return run_tool(TOOL, opencood_argv(args, FLAGS))


def main(argv=None) -> int:
    return standalone(add_arguments, run, "python -m opencood_radar.host.train", argv)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
