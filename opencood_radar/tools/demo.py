"""``opencood-radar demo``: the README's one-command demo (:mod:`opencood_radar.paper.demo`), built from
``reproduce``'s cached steps: two tiny models, clear vs fog, with intervals, the claims table and the figures."""
from __future__ import annotations

from opencood_radar.paper.demo import run_demo
from opencood_radar.tools.cli import error_line


def add_arguments(parser) -> None:
    parser.add_argument("--out", default="demo_out", help="output folder (default: %(default)s)")
    parser.add_argument("--epochs", type=int, default=None, help="override the demo preset's epochs")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--device", default=None, help="cpu | cuda (default: cuda when available)")
    parser.add_argument("--no_progress", action="store_true")
    parser.add_argument("--threads", type=int, default=1,
                        help="torch CPU threads (default: %(default)s; 0 = torch's default). The tiny models gain "
                             "little from more, and on a shared machine several threads can run many times slower")
    parser.add_argument("--seeds", type=int, default=1, metavar="K", help="training seeds per model (default: %(default)s)")
    parser.add_argument("--radar_profile", "--radar-profile", dest="radar_profile", default="carla",
                        choices=("carla", "realistic"),
                        help="the simulator's radar profile of the demo's data (default: %(default)s; docs/simulator.md)")
    parser.add_argument("--bootstrap", type=int, default=1000, metavar="N",
                        help="bootstrap replicates of the 95%% intervals, resampling scenarios (default: %(default)s)")


def run(args) -> int:
    if args.threads < 0:
        return error_line("demo", f"--threads: expected 0 (torch default) or a positive count, got {args.threads}")
    if args.threads:
        import torch

        torch.set_num_threads(args.threads)
    return run_demo(out=args.out, epochs=args.epochs, seed=args.seed, device=args.device,
                    progress=not args.no_progress, seeds=getattr(args, "seeds", 1),
                    bootstrap=getattr(args, "bootstrap", 1000),
                    radar_profile=getattr(args, "radar_profile", "carla"))
