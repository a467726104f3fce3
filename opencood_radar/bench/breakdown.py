"""Where a Doppler variant's extra forward time goes: CPU ms per forward of its parts, by forward hooks.

The overhead ratios of the models section compare whole forwards. This pass (run after the timed, hook-free one:
hooks cost time) splits each forward into the parts the Doppler variants add or grow:

- ``radar VFE``: every :class:`~opencood_radar.models.vfe.radar_pillar_vfe.RadarPillarVFE` (its cost grows with
  the radar pillars, which the history frames of ``Temp`` multiply, and with the velocity MLP of Eq. (5));
- ``Doppler mask``: every :class:`~opencood_radar.models.doppler.doppler_mask.DopplerMask`;
- ``gates``: every pre-fusion gate, channel gate and mask-guided spatial attention (Eq. 6-8);
- ``rest``: the forward minus those (backbone, fusion, head, the LiDAR and camera branches).

So the three parts the paper calls the Doppler modules (mask and gates) can be held against the 5 % target apart
from the radar points that the history aggregation adds to the input.
"""
from __future__ import annotations

import statistics
import time
from typing import Callable, Dict, List

PARTS = ("radar VFE", "Doppler mask", "gates", "rest")


def _part_of(module) -> str:
    from opencood_radar.models.doppler.doppler_mask import DopplerMask
    from opencood_radar.models.doppler.gates import ChannelGate, MaskSpatialAttention, PreFusionGate
    from opencood_radar.models.vfe.radar_pillar_vfe import RadarPillarVFE

    if isinstance(module, RadarPillarVFE):
        return "radar VFE"
    if isinstance(module, DopplerMask):
        return "Doppler mask"
    if isinstance(module, (PreFusionGate, ChannelGate, MaskSpatialAttention)):
        return "gates"
    return ""


def part_cpu_ms(model, call: Callable[[], object], repeats: int = 20) -> Dict[str, float]:
    """Median CPU ms (``time.process_time``) per forward of each part of :data:`PARTS` and of the whole forward
    (``total``), over ``repeats`` calls of ``call`` (after one warm-up call). Nested modules of one part are
    counted once (the outermost)."""
    spent: Dict[str, float] = {}
    start: Dict[int, float] = {}
    depth = {"n": 0}
    handles = []

    def pre(mod, _inp):
        if depth["n"] == 0:
            start[id(mod)] = time.process_time()
        depth["n"] += 1

    def post(part):
        def hook(mod, _inp, _out):
            depth["n"] -= 1
            if depth["n"] == 0:
                spent[part] = spent.get(part, 0.0) + time.process_time() - start.pop(id(mod))
        return hook

    patched = []

    def timed(mod, fn, part):  # a gate method called directly (PreFusionGate.forward_pillars), not via __call__
        def wrapper(*args, **kwargs):
            pre(mod, args)
            try:
                return fn(*args, **kwargs)
            finally:
                post(part)(mod, args, None)
        return wrapper

    for m in model.modules():
        part = _part_of(m)
        if part:
            handles.append(m.register_forward_pre_hook(pre))
            handles.append(m.register_forward_hook(post(part)))
            if hasattr(type(m), "forward_pillars"):
                m.forward_pillars = timed(m, m.forward_pillars, part)
                patched.append(m)
    per: Dict[str, List[float]] = {p: [] for p in PARTS + ("total",)}
    try:
        call()
        for _ in range(int(repeats)):
            spent.clear()
            t0 = time.process_time()
            call()
            total = time.process_time() - t0
            for p in PARTS[:-1]:
                per[p].append(spent.get(p, 0.0))
            per["rest"].append(total - sum(spent.values()))
            per["total"].append(total)
    finally:
        for h in handles:
            h.remove()
        for m in patched:
            del m.forward_pillars
    return {p: 1000.0 * statistics.median(v) for p, v in per.items()}


def overhead_breakdown(models: Dict, inputs: Dict, pairs, group: str = "tiny", repeats: int = 20) -> List[Dict]:
    """Rows ``{pair, part, baseline_ms, variant_ms, added_ms, added_share}`` for each (variant, baseline) of
    ``pairs`` present in ``models`` / ``inputs`` (keys ``<group>/<variant>``); ``added_share`` = the part's added
    CPU ms over the baseline's whole forward (so the shares of a pair sum to its CPU ratio - 1)."""
    import torch

    rows = []
    for num, den, name in pairs:
        a, b = f"{group}/{num}", f"{group}/{den}"
        if a not in models or b not in models:
            continue
        ms = {}
        for key in (b, a):
            def call(model=models[key], ego=inputs[key]):
                with torch.no_grad():
                    return model(ego)
            ms[key] = part_cpu_ms(models[key], call, repeats)
        base_total = ms[b]["total"]
        for part in PARTS + ("total",):
            added = ms[a][part] - ms[b][part]
            rows.append({"pair": f"{group}: {name}", "part": part, "baseline_ms": round(ms[b][part], 3),
                         "variant_ms": round(ms[a][part], 3), "added_ms": round(added, 3),
                         "added_share": round(added / base_total, 4) if base_total > 0 else None})
    return rows
