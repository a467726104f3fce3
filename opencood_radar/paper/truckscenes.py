"""Table 6 of the reproduction: the PP family of ``hypes_yaml/truckscenes`` on prepared MAN TruckScenes splits."""
from __future__ import annotations

import copy
import os
from typing import Dict

from opencood_radar.eval.record import eval_record
from opencood_radar.eval.runner import evaluate_split
from opencood_radar.eval.tables import table6
from opencood_radar.paper.presets import PRESETS
from opencood_radar.paper.steps import Steps
from opencood_radar.paper.variants import TRUCKSCENES
from opencood_radar.registry import model_code_revision
from opencood_radar.training import plain, resolve_device, train
from opencood_radar.training.checkpoint import load_trained


def run_truckscenes(args, log=print) -> int:
    """Train the PP family of ``hypes_yaml/truckscenes`` on ``<data_dir>/train`` and evaluate on
    ``<data_dir>/test_clear`` (clear/overcast) and ``<data_dir>/test_fog`` (foggy); skip with a message
    when the data or the dataset class named by ``fusion.core_method`` is unavailable. ``args``: the
    ``reproduce`` flags (``data_dir``, ``out``, ``device``, ``epochs``, ``seed``, ``no_progress``)."""
    from opencood_radar.config import load_hypes
    from opencood_radar.config.hypes_files import resolve_hypes_path
    from opencood_radar.registry import DATASETS, build_dataset

    if not args.data_dir or not os.path.isdir(args.data_dir):
        log(f"Table 6 skipped: --preset truckscenes needs --data_dir with the prepared MAN TruckScenes data "
            f"(got {args.data_dir!r})")
        return 0
    hdir = resolve_hypes_path(PRESETS["truckscenes"].hypes_dir)
    steps = Steps(args.out, log)
    device = resolve_device(args.device)
    results: Dict[str, Dict[str, float]] = {}
    for name, _ in TRUCKSCENES:
        h = load_hypes(os.path.join(hdir, f"{name}.yaml"))
        core = h["fusion"]["core_method"]
        if core not in DATASETS:
            log(f"Table 6 skipped: dataset class {core!r} (fusion.core_method of {name}.yaml) is not registered; "
                f"registered: {', '.join(DATASETS.names())}")
            return 0
        h = copy.deepcopy(h)
        h["root_dir"] = os.path.join(args.data_dir, "train")
        h["validate_dir"] = os.path.join(args.data_dir, "validate")
        try:
            build_dataset(h, train=True)
        except Exception as exc:  # noqa: BLE001 - report and skip, as asked
            log(f"Table 6 skipped: {core} cannot read {h['root_dir']}: {exc}")
            return 0
        run_dir = os.path.join(steps.dir(f"ts_train_{name}"), "run")
        cfg = {"hypes": plain(h), "epochs": args.epochs, "seed": args.seed}
        if model_code_revision(h) != 1:  # as the reproduction's trainings (paper/runs.py)
            cfg["model_code_revision"] = model_code_revision(h)
        steps.run(f"ts_train_{name}", cfg,
                  lambda sd, fresh: (os.makedirs(run_dir, exist_ok=True), train(
                      h, model_dir=run_dir, epochs=args.epochs, seed=args.seed, device=str(device),
                      progress=not args.no_progress, log=log))[-1])
        hy, model, _ = load_trained(run_dir, device)
        row = {}
        for key, sub in (("clear", "test_clear"), ("foggy", "test_fog")):
            sdir = os.path.join(args.data_dir, sub)
            if not os.path.isdir(sdir):
                log(f"Table 6: {sdir} missing, {key} left empty")
                continue
            res = steps.run(f"ts_eval_{name}_{key}", {"run": run_dir, "split": sdir}, lambda sd, fresh, sdir=sdir: (
                eval_record(evaluate_split(model, hy, sdir, device, progress=not args.no_progress))))
            row[key] = res["ap_50"]
            row["latency_ms"] = res["latency_ms"]
        results[name] = row
    t6 = table6(results, TRUCKSCENES)
    t6.write(os.path.join(args.out, "tables", "table6"))
    print(t6.markdown())
    return 0
