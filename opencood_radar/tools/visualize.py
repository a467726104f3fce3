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
import sys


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


def weather_copy(split_dir: str, condition: str, out: str) -> str:
    """``split_dir`` converted to ``condition`` under ``<out>/_weather/<condition>`` (resumable, cached)."""
    from opencood_radar.weather.convert import convert_dataset

    dst = os.path.join(out, "_weather", condition)
    convert_dataset(split_dir, dst, condition, progress=False)
    return dst


def save_first_frames(model_dir: str, split_dir: str, n: int, out: str, device="cpu") -> list:
    """PNG pictures of the first ``n`` frames of ``split_dir`` (``inference --save_vis N``); returns their paths."""
    from opencood_radar.vis.bev import render_views
    from opencood_radar.vis.frames import RunFrames

    rf = RunFrames(model_dir, split_dir, device=device)
    paths = []
    for i in range(min(int(n), len(rf))):
        scen, ts = rf.frame_key(i)
        paths.append(render_views([rf.view(i)], os.path.join(out, f"{i:04d}_{scen}_{ts}.png"))["path"])
    return paths


def run(args) -> int:
    from opencood_radar.tools.inference import split_folder
    from opencood_radar.config import load_hypes
    from opencood_radar.vis.bev import render_views, write_sequence
    from opencood_radar.vis.frames import RunFrames, resolve_frames

    cfg = os.path.join(args.model_dir, "config.yaml")
    if not os.path.isfile(cfg):
        print(f"visualize: {cfg}: not found (is --model_dir a run folder?)", file=sys.stderr)
        return 2
    split_dir = args.split_dir or split_folder(load_hypes(cfg), args.split, args.data_dir)
    if args.weather:
        split_dir = weather_copy(split_dir, args.weather, args.out)
    try:
        runs = [RunFrames(args.model_dir, split_dir, args.device, args.epoch, args.score_threshold, args.layers)]
        if args.compare:
            runs.append(RunFrames(args.compare, split_dir, args.device, None, args.score_threshold, args.layers))
        idx = resolve_frames(runs[0], args.frames, args.sequence, args.max_frames)
    except ValueError as exc:
        print(f"visualize: {exc}", file=sys.stderr)
        return 2
    for r in runs[1:]:
        if [r.frame_key(i) for i in idx] != [runs[0].frame_key(i) for i in idx]:
            print("visualize: --compare: the two runs index the split differently; cannot pair frames", file=sys.stderr)
            return 2
    tag = f" [{args.weather}]" if args.weather else ""
    os.makedirs(args.out, exist_ok=True)
    if args.sequence:
        frames = [[r.view(i, title_prefix=tag.strip() + " " if tag else "") for r in runs] for i in idx]
        scen = runs[0].frame_key(idx[0])[0]
        res = write_sequence(frames, os.path.join(args.out, f"sequence_{scen}.gif"), fps=args.fps)
        print(f"wrote {res['path']} ({res['frames']} frames)")
        return 0
    for i in idx:
        scen, ts = runs[0].frame_key(i)
        views = [r.view(i, title_prefix=tag.strip() + " " if tag else "") for r in runs]
        name = f"{i:04d}_{scen}_{ts}{'_compare' if args.compare else ''}.png"
        res = render_views(views, os.path.join(args.out, name))
        print(f"wrote {res['path']}  (GT {len(views[0].gt_corners)}, predictions "
              f"{', '.join(str(len(v.pred_corners)) for v in views)})")
    return 0
