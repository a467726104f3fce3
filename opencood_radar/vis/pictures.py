"""BEV pictures of trained runs on a split (``opencood-radar visualize``, ``inference --save_vis``): one PNG per
frame (several runs side by side) or one animated GIF over a scenario, and weather copies to draw."""
from __future__ import annotations

import os
from typing import Callable, List, Optional, Sequence, Tuple

from opencood_radar.vis.bev import render_views, write_sequence
from opencood_radar.vis.frames import RunFrames, resolve_frames


def weather_copy(split_dir: str, condition: str, out: str) -> str:
    """``split_dir`` converted to ``condition`` under ``<out>/_weather/<condition>`` (resumable, cached)."""
    from opencood_radar.weather.convert import convert_dataset

    dst = os.path.join(out, "_weather", condition)
    convert_dataset(split_dir, dst, condition, progress=False)
    return dst


def save_first_frames(model_dir: str, split_dir: str, n: int, out: str, device="cpu",
                      trust_config_code: bool = False) -> list:
    """PNG pictures of the first ``n`` frames of ``split_dir`` (``inference --save_vis N``); returns their paths."""
    rf = RunFrames(model_dir, split_dir, device=device, trust_config_code=trust_config_code)
    paths = []
    for i in range(min(int(n), len(rf))):
        scen, ts = rf.frame_key(i)
        paths.append(render_views([rf.view(i)], os.path.join(out, f"{i:04d}_{scen}_{ts}.png"))["path"])
    return paths


def open_runs(model_dirs: Sequence[str], split_dir: str, device="cpu", epoch: Optional[int] = None,
              score_threshold: Optional[float] = None, layers: Sequence[str] = (),
              frames: Optional[Sequence[int]] = None, sequence: bool = False,
              max_frames: int = 4, trust_config_code: bool = False) -> Tuple[List[RunFrames], List[int]]:
    """The runs (``epoch`` applies to the first, the others load their selected / latest checkpoint) and the
    frame indices to draw; ValueError for unknown layers, frames out of range, or runs that index the split
    differently (so that their frames cannot be paired)."""
    runs = [RunFrames(model_dirs[0], split_dir, device, epoch, score_threshold, layers, trust_config_code)]
    for d in model_dirs[1:]:
        runs.append(RunFrames(d, split_dir, device, None, score_threshold, layers, trust_config_code))
    idx = resolve_frames(runs[0], frames, sequence, max_frames)
    for r in runs[1:]:
        if [r.frame_key(i) for i in idx] != [runs[0].frame_key(i) for i in idx]:
            raise ValueError("--compare: the two runs index the split differently; cannot pair frames")
    return runs, idx


def draw_runs(runs: Sequence[RunFrames], idx: Sequence[int], out: str, sequence: bool = False, fps: float = 2.0,
              tag: str = "", log: Callable[[str], None] = print) -> List[str]:
    """Draw frames ``idx`` of ``runs`` under ``out``: one GIF ``sequence_<scenario>.gif`` with ``sequence``,
    else one PNG a frame (``_compare`` with several runs); ``tag`` prefixes the titles. Returns the paths."""
    os.makedirs(out, exist_ok=True)
    prefix = tag.strip() + " " if tag else ""
    if sequence:
        frames = [[r.view(i, title_prefix=prefix) for r in runs] for i in idx]
        scen = runs[0].frame_key(idx[0])[0]
        res = write_sequence(frames, os.path.join(out, f"sequence_{scen}.gif"), fps=fps)
        log(f"wrote {res['path']} ({res['frames']} frames)")
        return [res["path"]]
    paths = []
    for i in idx:
        scen, ts = runs[0].frame_key(i)
        views = [r.view(i, title_prefix=prefix) for r in runs]
        name = f"{i:04d}_{scen}_{ts}{'_compare' if len(runs) > 1 else ''}.png"
        res = render_views(views, os.path.join(out, name))
        log(f"wrote {res['path']}  (GT {len(views[0].gt_corners)}, predictions "
            f"{', '.join(str(len(v.pred_corners)) for v in views)})")
        paths.append(res["path"])
    return paths
