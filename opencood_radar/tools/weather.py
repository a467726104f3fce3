"""``opencood-radar weather``: build an Adver-City-R-like weather copy of an OPV2V(-R) folder."""
from __future__ import annotations

import argparse
import sys

from opencood_radar.weather.conditions import CONDITIONS


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--src", required=True, help="source OPV2V(-R) root (only read)")
    parser.add_argument("--dst", required=True, help="destination root (empty, or an earlier run to resume)")
    parser.add_argument("--condition", required=True, choices=CONDITIONS)
    parser.add_argument("--workers", type=int, default=1, help="worker processes (default 1)")
    parser.add_argument("--seed", type=int, default=0, help="base seed; per-frame seeds derive from it and the path")
    parser.add_argument("--visibility", type=float, default=None, help="fog MOR in metres (instead of --fog-model)")
    parser.add_argument("--fog-model", default=None, help="strong_advection | moderate_advection (default) | chu_hogg")
    parser.add_argument("--rain-rate", type=float, default=None, help="mm/h for 'rain' / 'fog_rain' (default 40)")
    parser.add_argument("--camera-depth", type=float, default=None,
                        help="depth in metres for camera fog where a frame has no <ts>_camera{i}_depth.npy")
    parser.add_argument("--copy", action="store_true", help="copy pass-through files instead of hard-linking them")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--max-frames", type=int, default=None, help=argparse.SUPPRESS)  # tests: simulate interruption


def run(args) -> int:
    """0: all frames converted; 1: some frames failed (listed, the rest converted) or the run stopped early;
    2: bad arguments (nothing written)."""
    from opencood_radar.weather.convert import ConvertError, convert_dataset
    try:
        s = convert_dataset(args.src, args.dst, args.condition, seed=args.seed, workers=args.workers,
                            rain_rate=args.rain_rate, fog_model=args.fog_model, visibility=args.visibility,
                            camera_depth=args.camera_depth, link=not args.copy, max_frames=args.max_frames,
                            progress=not args.no_progress)
    except (ConvertError, ValueError) as exc:
        print(f"opencood-radar weather: {exc}", file=sys.stderr)
        return 2
    lid = s.lidar
    kept = f"{100.0 * lid['kept'] / lid['points_in']:.1f}" if lid["points_in"] else "-"
    print(f"weather {args.condition}: {s.total} frames, {s.converted} converted, {s.skipped} already done, "
          f"{len(s.failed)} failed{' (stopped early)' if s.stopped_early else ''}; LiDAR points kept {kept} %, "
          f"moved to drops {lid['moved']}, lost {lid['lost']}; {s.seconds:.1f} s")
    for key, msg in s.failed.items():
        print(f"  failed {key}: {msg}")
    return 1 if (s.failed or s.stopped_early) else 0
