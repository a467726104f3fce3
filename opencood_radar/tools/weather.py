"""``opencood-radar weather``: build an Adver-City-R-like weather copy of an OPV2V(-R) folder."""
from __future__ import annotations

import argparse

from opencood_radar.weather.conditions import names as condition_names
from opencood_radar.weather.physics import DEFAULT_FOG_CONVENTION, FOG_CONVENTIONS
from opencood_radar.tools.cli import error_line


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--src", required=True, help="source OPV2V(-R) root (only read)")
    parser.add_argument("--dst", required=True, help="destination root (empty, or an earlier run to resume)")
    parser.add_argument("--condition", required=True, choices=condition_names())
    parser.add_argument("--workers", type=int, default=1, help="worker processes (default 1)")
    parser.add_argument("--seed", type=int, default=0, help="base seed; per-frame seeds derive from it and the path")
    parser.add_argument("--visibility", type=float, default=None, help="fog MOR in metres (instead of --fog-model)")
    parser.add_argument("--fog-model", "--fog_model", dest="fog_model", default=None,
                        help="strong_advection | moderate_advection (default) | chu_hogg")
    parser.add_argument("--fog-convention", "--fog_convention", dest="fog_convention", default=None,
                        choices=FOG_CONVENTIONS,
                        help=f"fog extinction of --fog-model: lisa (the reference LISA code, as the paper; default "
                             f"{DEFAULT_FOG_CONVENTION}) or physical (half of it); docs/weather.md")
    parser.add_argument("--rain-rate", "--rain_rate", dest="rain_rate", type=float, default=None,
                        help="mm/h for 'rain' / 'fog_rain' (default 40)")
    parser.add_argument("--camera-depth", "--camera_depth", dest="camera_depth", type=float, default=None,
                        help="depth in metres for camera weather where a frame has no <ts>_camera{i}_depth.npy "
                             "(default: the frame's LiDAR projected into the image)")
    parser.add_argument("--camera_weather", "--camera-weather", dest="camera_weather", default="on",
                        choices=("on", "off"), help="degrade the camera images (on, default) or copy them unchanged")
    parser.add_argument("--skip_bad_frames", "--skip-bad-frames", dest="skip_bad_frames", action="store_true",
                        help="go on past frames that cannot be converted (counted, listed in the manifest); "
                             "default: stop at the first one")
    parser.add_argument("--copy", action="store_true", help="copy pass-through files instead of hard-linking them")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--max-frames", type=int, default=None, help=argparse.SUPPRESS)  # tests: simulate interruption


def run(args) -> int:
    """0: every frame converted (or, with --skip_bad_frames, every frame but the listed bad ones);
    1: stopped at a bad frame (fail-fast) or stopped early; 2: bad arguments (nothing converted)."""
    from opencood_radar.errors import ConvertError
    from opencood_radar.weather.convert import convert_dataset
    try:
        s = convert_dataset(args.src, args.dst, args.condition, seed=args.seed, workers=args.workers,
                            rain_rate=args.rain_rate, fog_model=args.fog_model, visibility=args.visibility,
                            camera_depth=args.camera_depth, link=not args.copy, max_frames=args.max_frames,
                            progress=not args.no_progress, fog_convention=args.fog_convention,
                            camera_weather=args.camera_weather, skip_bad_frames=args.skip_bad_frames)
    except (ConvertError, ValueError) as exc:
        return error_line("weather", exc)
    lid = s.lidar
    kept = f"{100.0 * lid['kept'] / lid['points_in']:.1f}" if lid["points_in"] else "-"
    routes = ", ".join(f"{k} {v}" for k, v in sorted(s.camera_routes.items())) or "none"
    print(f"weather {args.condition}: {s.total} frames, {s.converted} converted, {s.skipped} already done, "
          f"{len(s.failed)} failed, {s.not_attempted} not attempted"
          f"{' (stopped at the first bad frame; --skip_bad_frames goes on)' if s.stopped_on_error else ''}"
          f"{' (stopped early)' if s.stopped_early and not s.stopped_on_error else ''}; LiDAR points kept {kept} %, "
          f"moved to drops {lid['moved']}, lost {lid['lost']}; camera images by route: {routes}; {s.seconds:.1f} s")
    for key, msg in s.failed.items():
        print(f"  {'bad frame skipped' if s.skip_bad_frames else 'failed'} {key}: {msg}")
    for item in s.left_out:
        print(f"  left out {item['path']}: {item['why']}")
    if s.failed and s.skip_bad_frames:
        print(f"  {len(s.failed)} bad frame(s) skipped; listed under bad_frames in {args.dst}/weather_manifest.yaml")
    return 1 if ((s.failed and not s.skip_bad_frames) or s.stopped_early) else 0
