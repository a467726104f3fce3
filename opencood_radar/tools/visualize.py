"""``opencood-radar visualize``: BEV pictures of a trained model's detections, headless.

    opencood-radar visualize --model_dir RUN --out vis/                       # first 4 test frames, one PNG each
    opencood-radar visualize --model_dir RUN --frames 0 5 --layers doppler confidence --out vis/
    opencood-radar visualize --model_dir RUN_L --compare RUN_LRA --weather fog --out vis/   # side by side, in fog
    opencood-radar visualize --model_dir RUN --sequence --out vis/            # animated GIF over one scenario

Per frame: LiDAR points (grey), radar points coloured by compensated Doppler v_r, GT boxes (green, filled),
predictions (red, score shown), each CAV (blue triangle) with its communication range, optional layers.
``--weather COND`` converts the split once with the weather converter into ``<out>/_weather/<COND>`` (cached)
and draws that copy; ``--split_dir`` draws any folder (e.g. an existing fog copy).
"""
from __future__ import annotations

import os

from opencood_radar.config import load_hypes
from opencood_radar.utils.writable import require_writable_dir
from opencood_radar.eval.splits import split_folder
from opencood_radar.vis.pictures import draw_runs, open_runs, weather_copy


def add_arguments(parser) -> None:
    parser.add_argument("--model_dir", required=True, help="trained run folder (config.yaml, net_epoch<N>.pth)")
    parser.add_argument("--compare", default=None, metavar="MODEL_DIR2",
                        help="a second run folder drawn beside the first on the same frames")
    parser.add_argument("--out", required=True, help="folder for the pictures")
    parser.add_argument("--split", default="test", choices=("test", "validate", "train"))
    parser.add_argument("--data_dir", default=None, help="dataset root holding <split>/ (default: from config.yaml)")
    parser.add_argument("--split_dir", default=None, help="draw exactly this folder of scenarios")
    parser.add_argument("--weather", default=None, help="draw a weather copy (clear, soft_rain, heavy_rain, fog, fog_rain)")
    parser.add_argument("--frames", type=int, nargs="+", default=None, help="frame indices (default: the first --max_frames)")
    parser.add_argument("--max_frames", type=int, default=4, help="at most this many frames (default: 4; 0 = all)")
    parser.add_argument("--sequence", action="store_true", help="one animated GIF over the first scenario's frames")
    parser.add_argument("--fps", type=float, default=2.0)
    parser.add_argument("--layers", nargs="*", default=[], help="doppler fused_doppler confidence comm")
    parser.add_argument("--score_threshold", type=float, default=None, help="override the post-processor's")
    parser.add_argument("--epoch", type=int, default=None, help="checkpoint epoch (default: selected, else latest)")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--trust_config_code", action="store_true",
                        help="allow a `module:` of the run folder's config.yaml to be imported (runs its code)")


def run(args) -> int:
    from opencood_radar.tools.cli import UsageError

    cfg = os.path.join(args.model_dir, "config.yaml")
    if not os.path.isfile(cfg):
        raise UsageError(f"{cfg}: not found (is --model_dir a run folder?)")
    require_writable_dir(args.out, "--out")  # before loading anything: pictures that cannot be written are lost work
    split_dir = args.split_dir or split_folder(load_hypes(cfg), args.split, args.data_dir)
    if args.weather:
        split_dir = weather_copy(split_dir, args.weather, args.out)
    try:
        runs, idx = open_runs([args.model_dir] + ([args.compare] if args.compare else []), split_dir, args.device,
                              args.epoch, args.score_threshold, args.layers, args.frames, args.sequence,
                              args.max_frames, trust_config_code=args.trust_config_code)
    except ValueError as exc:
        raise UsageError(str(exc)) from exc
    draw_runs(runs, idx, args.out, sequence=args.sequence, fps=args.fps,
              tag=f" [{args.weather}]" if args.weather else "")
    return 0
