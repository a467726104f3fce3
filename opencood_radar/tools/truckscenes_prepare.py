"""``opencood-radar truckscenes-prepare``: fixed-seed 80/10/10 split folders of MAN TruckScenes (Table 6 data)."""
import os

from opencood_radar.data.sources.truckscenes import TruckScenesDataset, doppler_sanity
from opencood_radar.data.sources.truckscenes_split import SPLIT_FILE, prepare_split_folders

def add_prepare_arguments(parser) -> None:
    parser.add_argument("--dataroot", required=True, help="MAN TruckScenes root (holds <version>/, samples/, sweeps/)")
    parser.add_argument("--version", default="v1.0-trainval", help="table version folder (default: %(default)s)")
    parser.add_argument("--out", required=True, help="folder for the split folders (train/, validate/, test*/)")
    parser.add_argument("--hypes_yaml", default=None, help="take the truckscenes section (selection keys) from this YAML")
    parser.add_argument("--check_doppler", type=int, default=0, metavar="N",
                        help="also print median |v_rel| / |v_r| over the first N training samples (see doppler_sanity)")


def run_prepare(args) -> int:
    """Write the split folders; print the sample counts."""
    sec = None
    if args.hypes_yaml:
        from opencood_radar.config import read_yaml

        sec = (read_yaml(args.hypes_yaml) or {}).get("truckscenes")
    counts = prepare_split_folders(args.out, args.dataroot, args.version, sec)
    for k, v in counts.items():
        print(f"{k}: {v} samples -> {os.path.join(args.out, k, SPLIT_FILE)}")
    if args.check_doppler > 0:
        from opencood_radar.config import load_hypes

        h = load_hypes(args.hypes_yaml) if args.hypes_yaml else {
            "preprocess": {"core_method": "RadarVoxelPreprocessor", "cav_lidar_range": [-51.2, -51.2, -5, 51.2, 51.2, 3],
                           "args": {"voxel_size": [0.2, 0.2, 8.0]}},
            "postprocess": {"order": "hwl"}}
        h = dict(h, root_dir=os.path.join(args.out, "train"), modality={"lidar": False, "radar": True})
        h["radar"] = {"history_frames": 0, "dynamic_eps": float((h.get("radar") or {}).get("dynamic_eps", 0.5))}
        print("doppler check:", doppler_sanity(TruckScenesDataset(h, train=True), args.check_doppler))
    return 0


def add_arguments(parser) -> None:
    add_prepare_arguments(parser)


def run(args) -> int:
    return run_prepare(args)


if __name__ == "__main__":  # python -m opencood_radar.tools.truckscenes_prepare --dataroot D --out OUT
    import argparse

    ap = argparse.ArgumentParser(description="write TruckScenes split folders (fixed-seed 80/10/10 per subset)")
    add_prepare_arguments(ap)
    raise SystemExit(run_prepare(ap.parse_args()))
