"""Simulator section: frames/s of the synthetic OPV2V-R generator."""
from __future__ import annotations

import statistics
import tempfile
import time
from typing import Dict
from .common import _simulate


# --------------------------------------------------------------------------------------------
# simulator
# --------------------------------------------------------------------------------------------
def section_simulator(quick: bool, device: str, repeats: int, **_) -> Dict:
    """Frames/s of ``sim.generate`` (one scenario, dense traffic), with and without cameras (160 x 96)."""
    frames, cavs = (2, 2) if quick else (4, 3)
    reps = 1 if quick else max(1, min(repeats, 3))
    rows = []
    for cameras in ((False,) if quick else (False, True)):
        per = []
        for k in range(reps):
            with tempfile.TemporaryDirectory(prefix="bench_sim_") as tmp:
                t0 = time.perf_counter()
                _simulate(tmp, cavs=cavs, frames=frames, cameras=cameras, seed=k)
                per.append(time.perf_counter() - t0)
        sec = statistics.median(per)
        rows.append({"cameras": cameras, "frames": frames, "cavs": cavs, "runs": reps, "seconds": sec,
                     "frames_per_s": frames / sec, "cav_frames_per_s": cavs * frames / sec})
    return {"rows": rows, "note": "CPU only (numpy ray casting; same on --device cuda)"}

