"""Forward-latency and parameter-count benchmark of the six cooperative detectors.

``python -m opencood_radar.bench.detectors [--geometry tiny opv2v_r] [--cavs 2] [--reps 3]``
prints, per variant and geometry, the median forward latency (eval mode, no grad, synthetic batch of
``--cavs`` CAVs, see :mod:`opencood_radar.testing.synthetic_batch`) and the parameter count, then the ratios LRA/LR and RCA/RC
measured in the same run. Figures are for reporting; nothing asserts on them.
"""
from __future__ import annotations

import argparse
import os
import statistics
import time
from typing import Dict, List

import torch

VARIANTS = ["where2comm_l", "where2comm_lr", "where2comm_lra", "bm2cp_lc", "bm2cp_rc", "bm2cp_rca"]
from opencood_radar.config.hypes_files import hypes_root

HYPES_ROOT = hypes_root()


def time_forward(model: torch.nn.Module, batch: dict, reps: int, device: str):
    """Median (wall seconds, process CPU seconds) of ``reps`` forward passes after one warm-up pass.

    On a shared CPU the wall time includes waiting for the cores; the process CPU time (all threads of
    this process) is the steadier cost figure there. On CUDA only the wall time means anything.
    """
    wall, cpu = [], []
    with torch.no_grad():
        for i in range(reps + 1):
            if device.startswith("cuda"):
                torch.cuda.synchronize()
            t0, c0 = time.perf_counter(), time.process_time()
            model(batch)
            if device.startswith("cuda"):
                torch.cuda.synchronize()
            if i:
                wall.append(time.perf_counter() - t0)
                cpu.append(time.process_time() - c0)
    return statistics.median(wall), statistics.median(cpu)


def _to(x, device):
    if torch.is_tensor(x):
        return x.to(device)
    if isinstance(x, dict):
        return {k: _to(v, device) for k, v in x.items()}
    return x


def run(geometries: List[str], cavs: int, reps: int, device: str, n_pillars: Dict[str, int], root: str = HYPES_ROOT) -> dict:
    from tqdm import tqdm

    from opencood_radar.config import load_hypes
    from opencood_radar.registry import create_model
    from opencood_radar.testing.synthetic_batch import make_batch

    res = {}
    jobs = [(g, v) for g in geometries for v in VARIANTS]
    for geo, var in tqdm(jobs, desc="bench", leave=False):
        h = load_hypes(os.path.join(root, geo, f"{var}.yaml"))
        torch.manual_seed(0)
        model = create_model(h).eval().to(device)
        batch = _to(make_batch(h, record_len=(cavs,), proj_first=False, n_pillars=n_pillars[geo]), device)
        wall, cpu = time_forward(model, batch, reps, device)
        res[(geo, var)] = {"latency_s": wall, "cpu_s": cpu, "params": sum(p.numel() for p in model.parameters())}
    return res


def report(res: dict) -> str:
    lines = [f"{'geometry':9s} {'variant':16s} {'wall ms':>10s} {'cpu ms':>10s} {'params':>10s}"]
    for (geo, var), r in res.items():
        lines.append(f"{geo:9s} {var:16s} {r['latency_s'] * 1000:10.1f} {r['cpu_s'] * 1000:10.1f} {r['params']:10d}")
    for geo in sorted({g for g, _ in res}):
        for a, b in (("where2comm_lra", "where2comm_lr"), ("bm2cp_rca", "bm2cp_rc")):
            if (geo, a) in res and (geo, b) in res:
                ra, rb = res[(geo, a)], res[(geo, b)]
                lines.append(f"{geo:9s} ratio {a}/{b}: wall {ra['latency_s'] / rb['latency_s']:.3f}, "
                             f"cpu {ra['cpu_s'] / rb['cpu_s']:.3f}, params {ra['params'] / rb['params']:.4f}")
    return "\n".join(lines)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--geometry", nargs="+", default=["tiny", "opv2v_r"], choices=["tiny", "opv2v_r"])
    ap.add_argument("--cavs", type=int, default=2)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--threads", type=int, default=0, help="torch intra-op threads (0: torch's default)")
    a = ap.parse_args(argv)
    if a.threads:
        torch.set_num_threads(a.threads)
    res = run(a.geometry, a.cavs, a.reps, a.device, {"tiny": 60, "opv2v_r": 2000})
    print(f"device {a.device}, threads {torch.get_num_threads()}, {a.cavs} CAVs, median of {a.reps} after 1 warm-up")
    print(report(res))


if __name__ == "__main__":
    main()
