"""Runs each section in its own spawned child process (its own peak RSS); crashes and time-outs become errors."""
from __future__ import annotations

import multiprocessing as mp
import queue as _queue
import time
import traceback
from typing import Dict
from .common import _peak_rss_mb
from .voxeliser import section_voxeliser
from .models import section_models
from .data import section_data
from .weather import section_weather
from .simulator import section_simulator
from .host import section_host
from .official_bm2cp import section_official_with_bm2cp


RUNNERS = {
    "voxeliser": section_voxeliser,
    "models": section_models,
    "data": section_data,
    "weather": section_weather,
    "simulator": section_simulator,
    "host": section_host,
    "official": section_official_with_bm2cp,
}


# --------------------------------------------------------------------------------------------
# per-section child processes
# --------------------------------------------------------------------------------------------
def _child(name: str, opts: dict, out_queue) -> None:
    try:
        import torch

        torch.set_num_threads(int(opts["threads"]))
        rss0 = _peak_rss_mb()
        if opts["device"] == "cuda":
            torch.cuda.init()
            torch.cuda.reset_peak_memory_stats()
        res = RUNNERS[name](**opts)
        res["peak_rss_mb"] = _peak_rss_mb()
        res["rss_after_imports_mb"] = rss0
        if opts["device"] == "cuda":
            res["cuda_max_allocated_mb"] = torch.cuda.max_memory_allocated() / 2**20
        out_queue.put(res)
    except Exception as exc:
        out_queue.put({"error": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc()})


def run_section(name: str, opts: dict, timeout: float = 1800.0) -> Dict:
    """Run one section in a fresh spawned process (its own peak RSS); a crash or time-out becomes an error."""
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    proc = ctx.Process(target=_child, args=(name, opts, q))
    proc.start()
    deadline = time.monotonic() + timeout
    res = None
    while res is None:
        try:
            res = q.get(timeout=1.0)
        except _queue.Empty:
            if not proc.is_alive():
                res = {"error": f"section process died (exit code {proc.exitcode})"}
            elif time.monotonic() > deadline:
                proc.kill()
                res = {"error": f"section timed out after {timeout:.0f} s"}
    proc.join(timeout=30)
    return res



def run_sections(sections, opts: dict, timeout: float = 1800.0) -> Dict:
    """Run ``sections`` one after the other (each in its own process), print each section's report as it
    finishes, then the targets table; returns ``{section: result, ..., "targets": rows, "failed": count}``."""
    from .report import evaluate_targets, print_table, report_section

    results: Dict = {}
    failed = 0
    for name in sections:
        t0 = time.perf_counter()
        res = run_section(name, opts, timeout=timeout)
        res["section_seconds"] = time.perf_counter() - t0
        results[name] = res
        failed += "error" in res
        report_section(name, res)
    results["targets"] = evaluate_targets(results)
    print_table("targets", results["targets"])
    results["failed"] = failed
    return results
