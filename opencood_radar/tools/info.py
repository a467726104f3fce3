"""``opencood-radar info --model_dir D``: what a run folder holds and what made its checkpoints.

Prints the model, the checkpoints, the selected epoch (``selected.yaml``), the provenance stored in the
train state (package version and git commit, torch / spconv, hypes hash, training-split fingerprint, seed,
command line), whether ``config.yaml`` still matches the hypes the checkpoint was trained with, the last
learning-curve row, skipped bad frames and the ``eval.yaml`` summary. ``--format yaml`` prints the same as YAML.
Reads files only with ``weights_only`` loading; never imports the model (:mod:`opencood_radar.training.run_info`).
"""
from __future__ import annotations

from opencood_radar.utils.safe_yaml import dump_yaml


def add_arguments(parser) -> None:
    parser.add_argument("--model_dir", required=True, help="a run folder (config.yaml, net_epoch<N>.pth ...)")
    parser.add_argument("--epoch", type=int, default=None,
                        help="checkpoint to describe (default: the selected epoch, else the latest)")
    parser.add_argument("--format", choices=("text", "yaml"), default="text", help="output format (default: text)")


def run(args) -> int:
    from opencood_radar.training.run_info import collect_info, info_text

    info = collect_info(args.model_dir, args.epoch)  # errors: one line, exit 2 (tools/cli.py)
    print(dump_yaml(info, sort_keys=False) if args.format == "yaml" else info_text(info))
    return 0
