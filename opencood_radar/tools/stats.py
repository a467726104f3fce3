"""``opencood-radar stats``: point-cloud statistics of a dataset folder per sensor and split (table + YAML)."""
from __future__ import annotations

import argparse

from opencood_radar.utils.safe_yaml import dump_yaml


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from opencood_radar.data.stats import DEFAULT_BOX_MARGIN, DEFAULT_FOV_DEG, RADAR_FORMATS

    parser.add_argument("--data_dir", required=True,
                        help="dataset root (split folders train / validate / test ...) or one split folder")
    parser.add_argument("--out", default=None, help="also write the statistics as YAML here")
    parser.add_argument("--splits", nargs="+", default=None, help="split folders to read (default: all found)")
    parser.add_argument("--radar_format", choices=RADAR_FORMATS, default="auto",
                        help="npy_multi: <ts>_radar{i}.npy (OPV2V-R, Adver-City-R, ours); pcd: <ts>_radar.pcd "
                             "(V2X-R); auto: by the files present (default)")
    parser.add_argument("--points_frame", choices=["lidar", "sensor"], default="lidar",
                        help="frame the radar points are stored in (default: lidar)")
    parser.add_argument("--fov", type=float, default=DEFAULT_FOV_DEG,
                        help="half width (deg) of a radar's view for the per-vehicle figures (default %(default)s)")
    parser.add_argument("--box_margin", type=float, default=DEFAULT_BOX_MARGIN,
                        help="m added to each side of a box when counting its points (default %(default)s)")
    parser.add_argument("--max_frames", type=int, default=None, help="read at most this many CAV-frames per split")
    parser.add_argument("--sensors", nargs="+", default=None, help="columns to print (default: all)")
    parser.add_argument("--no_lidar", action="store_true", help="skip the LiDAR (faster)")


def run(args) -> int:
    import yaml

    from opencood_radar.data.stats import dataset_stats, format_stats
    from opencood_radar.utils.atomic import atomic_write_text

    stats = dataset_stats(args.data_dir, splits=args.splits, radar_format=args.radar_format,
                          points_frame=args.points_frame, fov_deg=args.fov, box_margin=args.box_margin,
                          max_frames=args.max_frames, lidar=not args.no_lidar)  # DataError: one line (tools/cli.py)
    print(format_stats(stats, args.sensors))
    if args.out:
        atomic_write_text(args.out, dump_yaml(stats, sort_keys=False, width=200))
        print(f"wrote {args.out}")
    return 0
