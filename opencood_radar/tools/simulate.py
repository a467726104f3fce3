"""``opencood-radar simulate``: write a synthetic OPV2V-R dataset (LiDAR, six 4D radars, four cameras)."""
from __future__ import annotations

import argparse
import time


def _image_size(text: str):
    try:
        w, h = text.lower().split("x")
        return int(w), int(h)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--image-size: expected WxH (e.g. 160x96), got {text!r}") from None


def _radar_param(text: str):
    name, sep, value = text.partition("=")
    if not sep or not name:
        raise argparse.ArgumentTypeError(f"--radar_param: expected NAME=VALUE, got {text!r}")
    try:
        return name.strip(), float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--radar_param {name}: expected a number, got {value!r}") from None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, help="dataset root; files go to <out>/<split>/<scenario>/...")
    parser.add_argument("--split", default="train", choices=["train", "validate", "test"])
    parser.add_argument("--format", choices=["opv2v", "truckscenes"], default="opv2v",
                        help="opv2v: OPV2V-R layout (default); truckscenes: a tiny MAN TruckScenes-format set "
                             "(devkit JSON tables + PCD) for the single-vehicle loader")
    parser.add_argument("--scenarios", type=int, default=None,
                        help="number of scenarios (default 1; truckscenes: scenes, default 6)")
    parser.add_argument("--frames", type=int, default=None,
                        help="frames per scenario at 10 Hz (default 10; truckscenes: key frames per scene, default 3)")
    parser.add_argument("--cavs", type=int, default=3, help="connected vehicles per scenario, 2..5 (default 3)")
    parser.add_argument("--density", default="sparse", choices=["sparse", "dense"],
                        help="traffic: sparse ~10, dense ~40 moving vehicles")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--road", default=None, choices=["straight", "intersection"],
                        help="force the road type (default: drawn per scenario)")
    parser.add_argument("--overwrite", action="store_true",
                        help="allow a non-empty <out>/<split>; only the simulator's own files are replaced")
    parser.add_argument("--radar_profile", "--radar-profile", dest="radar_profile", default="carla",
                        choices=["carla", "realistic"],
                        help="carla: CARLA's radar sensor (random rays, every hit a detection; default); realistic: "
                             "a real 4D radar (RCS/range-dependent detection, ghosts, noise); docs/simulator.md")
    parser.add_argument("--radar_param", "--radar-param", dest="radar_param", action="append", default=[],
                        type=_radar_param, metavar="NAME=VALUE",
                        help="override one radar parameter of the profile (e.g. points_per_second=30000); repeatable")
    parser.add_argument("--image-size", type=_image_size, default=(160, 96), metavar="WxH")
    parser.add_argument("--no-camera", action="store_true", help="skip images and depth maps")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    from opencood_radar.sim.truckscenes_writer import add_truckscenes_arguments

    add_truckscenes_arguments(parser)


def run(args) -> int:
    if args.format == "truckscenes":
        from opencood_radar.sim.truckscenes_writer import run_truckscenes

        args.scenarios = 6 if args.scenarios is None else args.scenarios
        args.frames = 3 if args.frames is None else args.frames
        return run_truckscenes(args)
    args.scenarios = 1 if args.scenarios is None else args.scenarios
    args.frames = 10 if args.frames is None else args.frames
    from opencood_radar.sim import generate

    t0 = time.perf_counter()
    folders = generate(args.out, split=args.split, scenarios=args.scenarios, frames=args.frames,
                       cavs=args.cavs, density=args.density, seed=args.seed, overwrite=args.overwrite,
                       image_size=args.image_size, cameras=not args.no_camera, progress=not args.quiet,
                       road=args.road, radar_profile=args.radar_profile, radar=dict(args.radar_param))
    dt = time.perf_counter() - t0
    n = args.scenarios * args.frames
    print(f"wrote {len(folders)} scenario(s) to {args.out}/{args.split} (radar_profile {args.radar_profile}): "
          f"{n} frames x {args.cavs} CAVs "
          f"in {dt:.1f} s = {n / dt:.2f} frames/s ({n * args.cavs / dt:.2f} CAV-frames/s)")
    return 0
