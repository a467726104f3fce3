"""``opencood-radar reproduce``: the paper's protocol (§4) end to end, every step cached.

The protocol lives in :mod:`opencood_radar.paper` (:class:`~opencood_radar.paper.reproduction.Reproduction`);
this is its command line.
"""
from __future__ import annotations

import time

from opencood_radar.paper.presets import PRESETS, WEATHERS
from opencood_radar.paper.reproduction import Plan, Reproduction
from opencood_radar.paper.truckscenes import run_truckscenes
from opencood_radar.paper.variants import (ALL_VARIANTS, BASELINE_DETECTORS, BASELINE_FUSERS, MDD_TRAIN_WEATHER,
                                           MDD_VARIANTS, RADAR_ONLY_VARIANTS, default_variants)


def add_arguments(parser) -> None:
    parser.add_argument("--preset", default="tiny", choices=list(PRESETS),
                        help="tiny | small | demo | wide | paper | truckscenes (docs/reproduce.md, Presets)")
    parser.add_argument("--data_dir", default=None, help="OPV2V-R root (train/ validate/ test/); default: simulate a stand-in")
    parser.add_argument("--adver_dir", default=None,
                        help="clear-weather Adver-City-R root with test/ (default: a simulated set, or --data_dir's test)")
    parser.add_argument("--out", default="reproduce_out", help="output folder (default: %(default)s)")
    parser.add_argument("--variants", nargs="+", default=None,
                        help=f"subset of {', '.join(ALL_VARIANTS)} and the Table 4 baselines where2comm_<l|lr>_<fuser> "
                             f"(fuser: {', '.join(BASELINE_FUSERS)}) and {', '.join(BASELINE_DETECTORS)} the preset "
                             "ships (default: all of them); "
                             f"opt-in: {', '.join(MDD_VARIANTS)} (AttFuse w/MDD, trained on a {MDD_TRAIN_WEATHER} copy "
                             "of the training split against the clear one), "
                             f"{', '.join(RADAR_ONLY_VARIANTS)} (radar-only Where2comm, R and R+A)")
    parser.add_argument("--weathers", nargs="+", default=list(WEATHERS), help=f"subset of {', '.join(WEATHERS)}")
    parser.add_argument("--epochs", type=int, default=None, help="override the preset's epochs")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--device", default=None, help="cpu | cuda (default: cuda when available)")
    parser.add_argument("--no_sweeps", action="store_true", help="skip the Fig. 6 robustness sweeps")
    parser.add_argument("--no_figures", action="store_true")
    parser.add_argument("--no_progress", action="store_true")
    parser.add_argument("--seeds", type=int, default=1, metavar="K",
                        help="train K seeds per variant (seed, seed + 1, ...); tables report mean +- std and the "
                             "interval pooled over scenarios and seeds (default: %(default)s)")
    parser.add_argument("--bootstrap", type=int, default=1000, metavar="N",
                        help="bootstrap replicates of every 95%% interval, resampling scenarios (0 = none; "
                             "default: %(default)s)")
    parser.add_argument("--bootstrap_seed", type=int, default=0, help="seed of the bootstrap (default: %(default)s)")
    parser.add_argument("--range_bins", type=float, nargs="+", default=None, metavar="M",
                        help="edges (m) of the AP-by-range bands (default: the preset's; 0 30 50 100 for paper)")
    add_data_arguments(parser)
    add_radar_profile_argument(parser)


def add_radar_profile_argument(parser) -> None:
    parser.add_argument("--radar_profile", "--radar-profile", dest="radar_profile", default="carla",
                        choices=("carla", "realistic"),
                        help="the simulator's radar for the simulated data: carla (CARLA's radar sensor, as OPV2V-R / "
                             "Adver-City-R were recorded) or realistic (a real 4D radar's sparsity and range "
                             "falloff); in the data steps' cache keys (default: %(default)s; docs/simulator.md)")


def add_data_arguments(parser) -> None:
    parser.add_argument("--split_map", default=None, metavar="FILE",
                        help="YAML {scenario: {density: sparse|dense, weather: NAME}} overriding the scenario labels "
                             "and data_protocol.yaml")
    parser.add_argument("--camera_weather", default="auto", choices=("auto", "on", "off"),
                        help="when weather must be synthesised: degrade the cameras (on), leave them clear (off), or "
                             "auto: on, with depth from the simulator's depth maps or else from the LiDAR projected "
                             "into the image (default: %(default)s)")


def plan_from_args(args) -> Plan:
    variants = args.variants if args.variants else default_variants(args.preset)
    return Plan(preset=args.preset, out=args.out, variants=list(dict.fromkeys(variants)),
                weathers=list(dict.fromkeys(args.weathers)), data_dir=args.data_dir, adver_dir=args.adver_dir,
                seed=args.seed, device=args.device, epochs=args.epochs, sweeps=not args.no_sweeps,
                figures=not args.no_figures, progress=not args.no_progress, seeds=args.seeds,
                bootstrap=args.bootstrap, bootstrap_seed=args.bootstrap_seed, range_edges=args.range_bins,
                split_map=args.split_map, camera_weather=args.camera_weather,
                radar_profile=getattr(args, "radar_profile", "carla"))


def run(args) -> int:
    if args.preset == "truckscenes":
        return run_truckscenes(args)
    t0 = time.time()
    try:
        rep = Reproduction(plan_from_args(args))
    except (ValueError, KeyError) as exc:  # a bad plan: one line, exit 2 (tools/cli.py)
        from opencood_radar.tools.cli import UsageError

        raise UsageError(str(exc).strip("'\"")) from exc
    summary = rep.run()
    print(summary["markdown"])
    for line in summary.get("routes", []):
        print(f"weather route: {line}")
    print(f"files: {len(summary['files'])} under {args.out}/tables and {args.out}/figures; steps run "
          f"{len(summary['steps_ran'])}, cached {len(summary['steps_cached'])}; wall time {time.time() - t0:.1f} s")
    return 0
