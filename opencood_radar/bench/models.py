"""Models section: forward latency of each hypes variant and the Doppler modules' overhead ratios (interleaved)."""
from __future__ import annotations

import statistics
import tempfile
from typing import Dict, List
from .breakdown import overhead_breakdown
from .common import BASELINE_PAIRS, OVERHEAD_PAIRS, _load_variant, _simulate, _stand_in_dataset_hypes, _to_device, interleaved_times, overhead_ratios, paired_ratios, variant_files


def section_models(quick: bool, device: str, repeats: int, groups=None, paper_repeats: int = 3, variants=None,
                   **_) -> Dict:
    """Forward latency of every variant on one batch (batch size 1, up to 2 CAVs), repeats interleaved."""
    import numpy as np
    import torch

    from opencood_radar.registry import build_dataset, create_model

    files = variant_files(groups or (["tiny"] if quick and not variants else None), variants)
    rows, fns, models, inputs = [], {}, {}, {}
    with tempfile.TemporaryDirectory(prefix="bench_models_") as tmp:
        need_cam = any("bm2cp" in k for k in files)
        split = _simulate(tmp, cavs=2, frames=5, cameras=need_cam)  # 5 frames: 3 history frames + current
        for key, path in files.items():
            row = {"variant": key}
            try:
                hypes = _load_variant(path, split, max_cav=2)
                own = (hypes.get("fusion") or {}).get("core_method")
                if own == "RadarIntermediateFusionDataset":
                    ds = build_dataset(hypes, visualize=False, train=False)
                else:  # e.g. TruckScenesDataset: needs the real tables (and truckscenes-devkit)
                    ds = build_dataset(_stand_in_dataset_hypes(hypes), visualize=False, train=False)
                    row["batch"] = (f"stand-in batch: {own} needs its real tables; simulated split read by "
                                    "RadarIntermediateFusionDataset at this variant's geometry")
                batch = ds.collate_batch_test([ds[len(ds) - 1]])  # last frame: all history frames exist
                ego = _to_device(batch["ego"], device)
                model = create_model(hypes).to(device).eval()
                grid = getattr(ds, "grid_size", None)
                row.update(cavs=int(ego["record_len"].sum()),
                           grid="x".join(str(int(v)) for v in np.asarray(grid)) if grid is not None else "?",
                           params=sum(p.numel() for p in model.parameters()))

                def fwd(model=model, ego=ego):
                    with torch.no_grad():
                        return model(ego)

                fwd()  # fail here, not inside the timing loop
                fns[key] = fwd
                models[key], inputs[key] = model, ego
            except Exception as exc:  # report and go on: one broken variant must not hide the others
                row["error"] = f"{type(exc).__name__}: {exc}"[:300]
            rows.append(row)
        # the Doppler variant on the baseline's batch: the modules' own cost on equal input (+Temp otherwise also
        # pays for its extra radar history points); only where the baseline's batch has what the variant reads
        same_input = []
        for group in sorted({k.split("/", 1)[0] for k in fns}):
            for num, den, name in OVERHEAD_PAIRS:
                a, b = f"{group}/{num}", f"{group}/{den}"
                if a in fns and b in fns:
                    def fwd(model=models[a], ego=inputs[b]):
                        with torch.no_grad():
                            return model(ego)
                    try:
                        fwd()
                        fns[f"{a}@{den}"] = fwd
                        same_input.append(f"{a}@{den}")
                    except Exception:  # the baseline's batch lacks an input the variant needs
                        pass
        # interleave inside each group (the ratios compare variants of one group); the tiny grid is cheap, so it
        # gets 5x the repeats, the paper / TruckScenes grids (seconds per forward on one core) ``paper_repeats``
        times: Dict[str, List[float]] = {}
        cpu_times: Dict[str, List[float]] = {}
        reps_of = {}
        for group in sorted({k.split("/", 1)[0] for k in fns}):
            gf = {k: f for k, f in fns.items() if k.startswith(group + "/")}
            reps_of[group] = 5 * repeats if group == "tiny" else paper_repeats
            cpu: Dict[str, List[float]] = {}
            times.update(interleaved_times(gf, repeats=reps_of[group], warmup=1, device=device,
                                           progress=f"models {group}", cpu_out=cpu if device == "cpu" else None))
            cpu_times.update(cpu)
        # after the hook-free timing: where the extra CPU time of each Doppler variant goes (CPU only)
        breakdown = (overhead_breakdown(models, inputs, OVERHEAD_PAIRS, group="tiny", repeats=4 * repeats)
                     if device == "cpu" else [])
    lat, lat_min = {}, {}
    for key in same_input:
        if times.get(key):
            rows.append({"variant": key, "grid": "(num model, den batch)",
                         "repeats": len(times[key]), "latency_ms": 1000 * statistics.median(times[key]),
                         "min_ms": 1000 * min(times[key])})
            if cpu_times.get(key):
                rows[-1]["cpu_ms"] = 1000 * statistics.median(cpu_times[key])
    for row in rows:
        t = times.get(row["variant"])
        if t:
            row["repeats"] = len(t)
            row["latency_ms"] = 1000 * statistics.median(t)
            row["min_ms"] = 1000 * min(t)
            if cpu_times.get(row["variant"]):
                row["cpu_ms"] = 1000 * statistics.median(cpu_times[row["variant"]])
        if "latency_ms" in row:
            lat[row["variant"]] = row["latency_ms"]
            lat_min[row["variant"]] = row["min_ms"]
    same = "@{den}"
    return {"rows": rows, "ratios": paired_ratios(times),
            "baseline_ratios": paired_ratios(times, pairs=BASELINE_PAIRS),
            "baseline_ratios_cpu": paired_ratios(cpu_times, pairs=BASELINE_PAIRS),
            "ratios_of_medians": overhead_ratios(lat),
            "ratios_of_min": overhead_ratios(lat_min), "ratios_same_input": paired_ratios(times, same),
            "ratios_same_input_of_min": overhead_ratios(lat_min, same),
            "ratios_cpu": paired_ratios(cpu_times), "ratios_same_input_cpu": paired_ratios(cpu_times, same),
            "breakdown": breakdown, "batch": "1 sample, <= 2 CAVs"}

