"""``opencood-radar bench``: every speed and memory figure side by side in one run.

Sections (each runs in its own child process so that its peak RSS is its own):

* ``voxeliser``  ours (:func:`opencood_radar.ops.voxelize.voxelize_torch`: numpy grid table on CPU) vs spconv
  ``PointToVoxel`` on the same clouds of 10k/50k/120k/250k points: time ratio, and whether the voxel sets are
  equal (same coordinate set, same per-voxel point sets, and same voxel order);
* ``models``     forward latency of each hypes_yaml variant (tiny grid, paper grid, TruckScenes grid) on a batch
  of a small simulated dataset (2 CAVs), and the Doppler modules' overhead ratios LRA/LR, RCA/RC,
  PP-LR+A+Vel+Temp/PP-LR measured in the same run with the variants' repeats interleaved (A, B, A, B, ...);
* ``data``       dataset ``__getitem__`` samples/s (5 CAVs, LiDAR + radar, 3 history frames, paper geometry)
  and the share of a training step spent blocked in ``next(iter(loader))`` with 2 DataLoader workers and a
  real forward + backward + optimiser step of a tiny variant;
* ``weather``    points/s per condition on a 100k-point cloud (numpy, CPU only);
* ``simulator``  frames/s (and CAV-frames/s) of :func:`opencood_radar.sim.generate`;
* ``host``       our dataset and training step next to the real OpenCOOD's (needs ``opencood``);
* ``official``   our Where2comm-L next to the official code's own model (``--official_repo``: a checkout of
  V2X-R), and our BM2CP-LC next to BM2CP's (``--official_bm2cp_repo``: a checkout of byzhaoAI/BM2CP), the same
  weights on the same batch: train step and forward.

Every timed figure is the median of repeated runs. Each section reports its peak RSS (the child process's own;
DataLoader workers are reported separately) and, with ``--device cuda``, ``torch.cuda.max_memory_allocated``.
On CUDA, times are CUDA-event times after warm-up. ``--quick`` lowers repeats and sizes (CI smoke runs).
A ``targets`` table closes the run: the project's speed targets with the measured figure and met / not met.

The benchmark code lives in :mod:`opencood_radar.bench` (one module per section); this is the thin CLI.
"""
from __future__ import annotations

import json
import sys
import time

from opencood_radar.bench.common import SECTIONS, variant_files
from opencood_radar.bench.report import describe_machine
from opencood_radar.bench.runner import run_sections
from opencood_radar.host.opencood import register_opencood
from opencood_radar.tools.cli import error_line


def add_arguments(parser) -> None:
    parser.add_argument("--quick", action="store_true", help="fewer repeats and smaller inputs (smoke run)")
    parser.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    parser.add_argument("--json", default=None, help="write all figures to this JSON file")
    parser.add_argument("--sections", nargs="+", choices=SECTIONS, default=list(SECTIONS))
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default 1: one core)")
    parser.add_argument("--repeats", type=int, default=None,
                        help="timed repeats per figure (default: 3 with --quick, else 7)")
    parser.add_argument("--paper_repeats", type=int, default=None,
                        help="models: timed repeats on the paper / TruckScenes grids (default: 1 with --quick, else 3)")
    parser.add_argument("--groups", nargs="+", default=None,
                        help="models: hypes_yaml groups to time (default: tiny with --quick, else all)")
    parser.add_argument("--variants", nargs="+", default=None, metavar="GROUP/NAME",
                        help="models: only these variants of the groups (e.g. opv2v_r/where2comm_lr opv2v_r/where2comm_lra)")
    parser.add_argument("--gpu-check", dest="gpu_check", metavar="OUT_DIR", default=None,
                        help="run only the prepared GPU check (docs/gpu.md) and write OUT_DIR/gpu_check.json and "
                             ".md; without CUDA its CPU fallback (tiny grid, few steps)")
    parser.add_argument("--official_repo", default=None, metavar="CHECKOUT",
                        help="official: a checkout of github.com/ylwhxht/V2X-R (its PointPillarWhere2comm is timed "
                             "next to ours; without it the section is skipped)")
    parser.add_argument("--official_bm2cp_repo", default=None, metavar="CHECKOUT",
                        help="official: a checkout of github.com/byzhaoAI/BM2CP (its PointPillarBM2CP is timed next to "
                             "our BM2CP-LC; needs einops and efficientnet_pytorch importable, else that part is skipped)")
    parser.add_argument("--section_timeout", type=float, default=1800.0,
                        help="seconds after which a section's child process is killed (default: 1800)")


def run(args) -> int:
    if getattr(args, "gpu_check", None):
        from opencood_radar.bench.gpu_check import run_gpu_check
        from opencood_radar.bench.gpu_report import check_failures

        bad = check_failures(run_gpu_check(args.gpu_check))
        for line in bad:
            print(f"bench --gpu-check: {line}", file=sys.stderr)
        return 1 if bad else 0
    if args.device == "cuda":
        import torch

        if not torch.cuda.is_available():
            return error_line("bench", "--device cuda asked for, but torch sees no CUDA device")
    if args.threads < 1:
        return error_line("bench", f"--threads: expected >= 1, got {args.threads}")
    repeats = args.repeats if args.repeats is not None else (3 if args.quick else 7)
    if repeats < 1:
        return error_line("bench", f"--repeats: expected >= 1, got {repeats}")
    if args.groups or args.variants:
        try:
            variant_files(args.groups, args.variants)
        except ValueError as exc:
            return error_line("bench", exc)
    results = {"machine": describe_machine(args.device, args.threads), "quick": bool(args.quick),
               "device": args.device, "repeats": repeats,
               "started_utc": time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime())}
    print("machine: " + ", ".join(f"{k} {v}" for k, v in results["machine"].items()), flush=True)
    paper_repeats = args.paper_repeats if args.paper_repeats is not None else (1 if args.quick else 3)
    if paper_repeats < 1:
        return error_line("bench", f"--paper_repeats: expected >= 1, got {paper_repeats}")
    results["paper_repeats"] = paper_repeats
    opts = {"quick": bool(args.quick), "device": args.device, "threads": args.threads, "repeats": repeats,
            "paper_repeats": paper_repeats, "groups": args.groups, "variants": args.variants,
            "register_host": register_opencood,
            "official_repo": getattr(args, "official_repo", None),
            "official_bm2cp_repo": getattr(args, "official_bm2cp_repo", None)}
    res = run_sections(args.sections, opts, timeout=args.section_timeout)
    failed = res.pop("failed")
    results.update(res)
    if args.json:
        from opencood_radar.utils.atomic import atomic_write_text

        atomic_write_text(args.json, json.dumps(results, indent=2, default=str))
        print(f"\nwrote {args.json}")
    return 1 if failed else 0

