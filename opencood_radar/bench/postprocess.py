"""Micro-benchmarks of the post-processor at the paper's geometry (prints figures; not a test).

``python -m opencood_radar.bench.postprocess``: ``generate_label`` on the 100 x 350 x 2 anchor grid
with 40 GT boxes, ``rotated_nms`` on clustered proposals, ``post_process`` with 2000 boxes over the
score threshold. Times are the minimum of ``repeats`` runs, in milliseconds.
"""
from __future__ import annotations

import argparse
import time

import numpy as np
import torch

PAPER_POSTPROCESS = {
    "core_method": "VoxelPostprocessor",
    "anchor_args": {"cav_lidar_range": [-140, -40, -4, 140, 40, 4], "l": 3.9, "w": 1.6, "h": 1.56, "r": [0, 90],
                    "feature_stride": 2, "num": 2, "W": 350, "H": 100, "D": 1},
    "target_args": {"pos_threshold": 0.6, "neg_threshold": 0.45, "score_threshold": 0.2},
    "order": "hwl", "max_num": 100, "nms_thresh": 0.15,
}


def _best_ms(fn, repeats: int) -> float:
    fn()
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return 1e3 * min(ts)


def run(repeats: int = 5, seed: int = 0) -> dict:
    from opencood_radar.postprocess.voxel_postprocessor import VoxelPostprocessor
    from opencood_radar.ops import boxes as bu

    rng = np.random.default_rng(seed)
    pp = VoxelPostprocessor(PAPER_POSTPROCESS, train=True)
    anchors = pp.generate_anchor_box()
    n = 40
    gt = np.zeros((100, 7))
    gt[:n] = np.c_[rng.uniform(-130, 130, n), rng.uniform(-35, 35, n), np.full(n, -1.0), rng.uniform(1.4, 1.8, n),
                   rng.uniform(1.6, 2.2, n), rng.uniform(3.8, 5.0, n), rng.uniform(-np.pi, np.pi, n)]
    mask = np.zeros(100)
    mask[:n] = 1
    out = {"generate_label_ms": _best_ms(lambda: pp.generate_label(gt, anchors, mask), repeats)}
    lab = pp.generate_label(gt, anchors, mask)
    out["positives"] = int(lab["pos_equal_one"].sum())
    for m in (1000, 3000):
        ctr = np.c_[rng.uniform(-130, 130, 40), rng.uniform(-35, 35, 40)]
        k = rng.integers(0, 40, m)
        b = np.c_[ctr[k] + rng.normal(0, 0.8, (m, 2)), np.full(m, -1.0), np.full(m, 1.5), rng.uniform(1.6, 2, m),
                  rng.uniform(3.8, 4.6, m), rng.normal(0, 0.3, m)]
        s = rng.uniform(0, 1, m)
        out[f"rotated_nms_{m}_clustered_ms"] = _best_ms(lambda: bu.rotated_nms(b, s, 0.15), repeats)
    psm = torch.full((1, 2, 100, 350), -5.0)
    psm.view(-1)[torch.as_tensor(rng.choice(70000, 2000, replace=False))] = 1.0
    rm = torch.as_tensor(rng.normal(0, 0.05, (1, 14, 100, 350)), dtype=torch.float32)
    data = {"ego": {"anchor_box": torch.as_tensor(anchors), "transformation_matrix": torch.eye(4)}}
    outd = {"ego": {"psm": psm, "rm": rm}}
    out["post_process_2000_ms"] = _best_ms(lambda: pp.post_process(data, outd), repeats)
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args(argv)
    for k, v in run(args.repeats).items():
        print(f"{k:32s} {v:10.1f}" if isinstance(v, float) else f"{k:32s} {v:10d}")


if __name__ == "__main__":
    main()
