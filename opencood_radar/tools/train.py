"""``opencood-radar train``: train a model from a hypes YAML (OpenCOOD-style run folder, resume, torchrun).

Examples::

    opencood-radar train --hypes_yaml hypes_yaml/tiny/where2comm_lra.yaml --data_dir data/opv2v_r
    opencood-radar train --hypes_yaml X.yaml --model_dir opencood_radar_logs/run_2026_...   # resume
    torchrun --nproc_per_node 2 -m opencood_radar train --hypes_yaml X.yaml --device cpu      # gloo / NCCL

The engine is :mod:`opencood_radar.training` (see docs/training.md); the validation AP@0.5 it is handed is
:func:`opencood_radar.eval.runner.validation_ap50`.
"""
from __future__ import annotations

if __name__ == "__main__" and not __package__:  # python opencood_radar/tools/train.py (OpenCOOD's habit):
    import os as _os  # the repository root, not this folder, goes first on the import path
    import sys as _sys

    _sys.path[0] = _os.path.dirname(_os.path.dirname(_os.path.dirname(_os.path.abspath(__file__))))

from opencood_radar import training
from opencood_radar.eval.runner import validation_ap50


def add_arguments(parser) -> None:
    parser.add_argument("--hypes_yaml", "-y", default=None,
                        help="hypes YAML; optional with --model_dir (then <model_dir>/config.yaml is used)")
    parser.add_argument("--model_dir", default=None, help="resume: continue the run in this folder from its latest checkpoint")
    parser.add_argument("--data_dir", default=None, help="dataset root with train/ validate/ test/ (overrides root_dir, validate_dir, test_dir)")
    parser.add_argument("--logs_dir", default=training.DEFAULT_LOGS_DIR, help="where new run folders go (default: %(default)s)")
    parser.add_argument("--epochs", type=int, default=None, help="total epochs (overrides train_params.epoches)")
    parser.add_argument("--seed", type=int, default=None, help="random seed (default: train_params.seed or 0)")
    parser.add_argument("--amp", "--half", dest="amp", action="store_true",
                        help="mixed precision (CUDA only; --half is OpenCOOD's name for it)")
    parser.add_argument("--device", default=None, help="cpu | cuda | cuda:K (default: cuda when available)")
    parser.add_argument("--num_workers", type=int, default=None,
                        help="DataLoader workers per process (default: one less than the cores per process, at most 4; "
                             "0 reads in the training process); workers persist across epochs")
    parser.add_argument("--skip_bad_frames", action="store_true",
                        help="skip frames whose files are corrupt (counted, listed in <run>/bad_frames.yaml) "
                             "instead of stopping the run")
    parser.add_argument("--pretrained", default=None,
                        help="start a new run from a checkpoint saved by the official Where2comm / BM2CP / V2X-R code "
                             "(state-dict keys mapped strictly, docs/models.md)")
    parser.add_argument("--no_progress", action="store_true", help="no tqdm bars")


def run(args) -> int:
    from opencood_radar.tools.cli import UsageError

    try:
        hypes = training.load_hypes_for(args.hypes_yaml, args.model_dir)
    except ValueError as exc:  # ConfigError, or "give --hypes_yaml": one line, exit 2
        raise UsageError(str(exc)) from exc
    if args.num_workers is not None and args.num_workers < 0:
        raise UsageError(f"--num_workers: expected >= 0, got {args.num_workers}")
    hypes = training.override_data_dirs(hypes, args.data_dir)
    run_dir = training.train(hypes, model_dir=args.model_dir, logs_dir=args.logs_dir, epochs=args.epochs,
                             seed=args.seed, amp=args.amp, device=args.device, num_workers=args.num_workers,
                             progress=not args.no_progress, skip_bad_frames=args.skip_bad_frames,
                             val_ap=validation_ap50, pretrained=args.pretrained)
    rank, _, _ = training.dist_env()
    if rank == 0:
        print(f"run folder: {run_dir}")
    return 0


if __name__ == "__main__":  # python -m opencood_radar.tools.train ... (OpenCOOD's entry point, OpenCOOD's flags)
    import sys as _sys

    from opencood_radar.tools.cli import module_main

    _sys.exit(module_main("train"))
