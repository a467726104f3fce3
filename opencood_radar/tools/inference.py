"""``opencood-radar inference``: evaluate a trained run folder, write ``eval.yaml``.

``eval.yaml`` holds OpenCOOD's ``ap_30, ap_50, ap_70`` (combined split), the mean ``comm_rate``, the mean
model-only forward latency ``latency_ms`` and, per split present (S sparse, D dense, C combined), the three APs;
each AP with its 95 % bootstrap interval over scenarios (``ap_XX_ci``, ``--bootstrap N``) and, under ``ranges``,
per band of range (``--range_bins``); ``checkpoint`` (the epoch loaded and why: ``selected.yaml`` of the run
folder, ``--epoch`` or ``--last``) and ``provenance`` (what trained the checkpoint and what evaluated it).
With ``--split_dir`` the record says ``split: null`` and ``split_dir: <the folder>``. ``--save_predictions`` also
keeps every frame's detections (:mod:`opencood_radar.eval.predictions`). The work is
:func:`opencood_radar.eval.evaluate.evaluate_run`.
"""
from __future__ import annotations

if __name__ == "__main__" and not __package__:  # python opencood_radar/tools/inference.py (OpenCOOD's habit):
    import os as _os  # the repository root, not this folder, goes first on the import path
    import sys as _sys

    _sys.path[0] = _os.path.dirname(_os.path.dirname(_os.path.dirname(_os.path.abspath(__file__))))

import os

from opencood_radar import training
from opencood_radar.eval import overrides
from opencood_radar.eval.evaluate import evaluate_run, summary_lines


#: OpenCOOD's ``--fusion_method`` values; only ``intermediate`` fits the models of this package
FUSION_METHODS = ("intermediate", "late", "early", "no")
#: frames drawn by ``--save_vis`` given without a number
SAVE_VIS_ALONE = 10


def add_arguments(parser) -> None:
    parser.add_argument("--model_dir", required=True, help="run folder with config.yaml and net_epoch<N>.pth")
    parser.add_argument("--split", default="test", choices=("test", "validate", "train"),
                        help="which split of the dataset (default: test)")
    parser.add_argument("--data_dir", default=None, help="dataset root holding <split>/ (default: from config.yaml)")
    parser.add_argument("--split_dir", default=None, help="evaluate exactly this folder of scenarios (overrides --split)")
    parser.add_argument("--epoch", type=int, default=None,
                        help="checkpoint to load (default: the epoch <model_dir>/selected.yaml names, else the latest)")
    parser.add_argument("--last", action="store_true", help="load the latest checkpoint, not the selected one")
    parser.add_argument("--wild", nargs="*", default=[], metavar="KEY=VALUE",
                        help=f"override wild_setting keys ({', '.join(overrides.WILD_KEYS)})")
    parser.add_argument("--data", nargs="*", default=[], metavar="KEY=VALUE",
                        help="override what is read, not the model (" + ", ".join(overrides.DATA_OVERRIDE_KEYS)
                        + "), e.g. --data 'lidar.file_name={ts}_fog.pcd' fov=true for V2X-R's fog in its FOV setting")
    parser.add_argument("--fusion_method", default="intermediate", choices=FUSION_METHODS,
                        help="OpenCOOD's flag; every model here fuses intermediate features, so intermediate "
                             "(the default) is the one accepted")
    parser.add_argument("--global_sort", "--global_sort_detections", dest="global_sort", action="store_true",
                        help="sort detections globally by score (OpenCOOD's --global_sort_detections)")
    parser.add_argument("--device", default=None, help="cpu | cuda (default: cuda when available)")
    parser.add_argument("--output", default=None, help="eval YAML path (default: <model_dir>/eval.yaml)")
    parser.add_argument("--max_frames", type=_positive_int, default=None, metavar="N",
                        help="evaluate only the first N >= 1 frames (per split)")
    parser.add_argument("--no_progress", action="store_true")
    parser.add_argument("--trust_config_code", action="store_true",
                        help="allow a `module:` of the run folder's config.yaml to be imported (runs its code)")
    parser.add_argument("--skip_bad_frames", action="store_true",
                        help="leave out frames that cannot be read (counted, listed in eval.yaml: bad_frames); "
                             "default: stop at the first one")
    parser.add_argument("--save_vis", type=int, nargs="?", const=SAVE_VIS_ALONE, default=0, metavar="N",
                        help="also write BEV pictures of the first N frames to <model_dir>/vis/ (see `visualize`); "
                             f"alone, as OpenCOOD types it: the first {SAVE_VIS_ALONE}")
    parser.add_argument("--save_predictions", "--save_npy", dest="save_predictions", nargs="?", const="",
                        default=None, metavar="DIR",
                        help="also save every frame's detections and ground truth (.npz per frame, index.yaml) to "
                             "DIR (default <model_dir>/predictions); a folder that already holds some is refused "
                             "(--save_npy: OpenCOOD's name)")
    # --- uncertainty and AP by range (opencood_radar.eval.bootstrap / record.eval_record)
    parser.add_argument("--bootstrap", type=int, default=1000, metavar="N",
                        help="bootstrap replicates of the 95%% AP interval, resampling scenarios (0 = none; "
                             "default: %(default)s)")
    parser.add_argument("--bootstrap_seed", type=int, default=0, help="seed of the bootstrap (default: %(default)s)")
    parser.add_argument("--range_bins", type=float, nargs="+", default=None, metavar="M",
                        help="edges (m) of the AP-by-range bands (default: 0 30 50 100)")


def _positive_int(text: str) -> int:
    import argparse

    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1 (0 frames give no AP), got {v}")
    return v


def run(args) -> int:
    from opencood_radar.tools.cli import UsageError

    if getattr(args, "fusion_method", "intermediate") != "intermediate":
        raise UsageError(f"--fusion_method {args.fusion_method}: the models here fuse intermediate features; "
                         "use --fusion_method intermediate")
    if not os.path.isdir(args.model_dir):
        raise UsageError(f"--model_dir {args.model_dir}: no such folder (a run folder from `train`)")
    device = training.resolve_device(args.device)
    out = evaluate_run(args.model_dir, device, split=args.split, data_dir=args.data_dir, split_dir=args.split_dir,
                       epoch=args.epoch, last=getattr(args, "last", False), wild=overrides.parse_wild(args.wild),
                       data_overrides=overrides.parse_data_overrides(getattr(args, "data", None)),
                       global_sort=args.global_sort, output=args.output, max_frames=args.max_frames,
                       progress=not args.no_progress, skip_bad_frames=getattr(args, "skip_bad_frames", False),
                       save_predictions=getattr(args, "save_predictions", None),
                       bootstrap=getattr(args, "bootstrap", 1000), bootstrap_seed=getattr(args, "bootstrap_seed", 0),
                       range_bins=getattr(args, "range_bins", None),
                       trust_config_code=getattr(args, "trust_config_code", False))
    if getattr(args, "save_vis", 0):
        from opencood_radar.vis.pictures import save_first_frames

        vis_dir = os.path.join(args.model_dir, "vis")
        paths = save_first_frames(args.model_dir, out["split_dir"], args.save_vis, vis_dir, device=str(device),
                                  trust_config_code=getattr(args, "trust_config_code", False))
        print(f"wrote {len(paths)} picture(s) to {vis_dir}")
    for line in summary_lines(out["record"], out["output"]):
        print(line)
    return 0


if __name__ == "__main__":  # python -m opencood_radar.tools.inference ... (OpenCOOD's entry point, OpenCOOD's flags)
    import sys as _sys

    from opencood_radar.tools.cli import module_main

    _sys.exit(module_main("inference"))
