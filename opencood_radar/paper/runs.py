"""The training and evaluation steps of the reproduction, and the scenario statistics their intervals rest on."""
from __future__ import annotations

import os
import time
from typing import Any, Dict, List, Optional

from opencood_radar.eval.bootstrap import bootstrap_ap, merge_scenario_stats
from opencood_radar.eval.overrides import apply_wild
from opencood_radar.eval.record import eval_record, write_eval_yaml
from opencood_radar.eval.runner import evaluate_split
from opencood_radar.paper.steps import EVAL_VERSION, STATS_FILE, read_stats, selected_checkpoint, write_stats
from opencood_radar.paper.variants import MDD_TRAIN_WEATHER, needs_reference
from opencood_radar.registry import model_code_revision
from opencood_radar.training import find_last_checkpoint, override_data_dirs, plain, train
from opencood_radar.training.checkpoint import load_trained


class RunSteps:
    """The train / eval steps of :class:`~opencood_radar.paper.reproduction.Reproduction` (a mixin: it reads the
    reproduction's ``plan``, ``preset``, ``hypes``, ``steps``, ``seeds``, ``device``, ``range_edges`` ...)."""

    _models: Dict[str, Any]
    _stats: Dict[str, dict]

    def suffix(self, seed: int) -> str:
        """Step-name suffix of a training seed: '' for the first (the cache of a one-seed run), else _seed<s>."""
        return "" if seed == self.seeds[0] else f"_seed{seed}"

    def train(self, variant: str, opv2v: str, seed: Optional[int] = None) -> str:
        seed = self.seeds[0] if seed is None else seed
        h = override_data_dirs(self.hypes[variant], opv2v)
        ref_key = None
        if needs_reference(h):  # trained on weather-degraded LiDAR against the clear LiDAR of the same frames
            wroot = self.reference_training_data(opv2v)
            h = override_data_dirs(h, wroot)
            h["test_dir"] = os.path.join(opv2v, "test")
            h["reference_lidar"] = {"root_dir": os.path.join(opv2v, "train"),
                                    "validate_dir": os.path.join(opv2v, "validate")}
            ref_key = self.steps.keys.get(f"data_train_{MDD_TRAIN_WEATHER}")
        epochs = self.plan.epochs or self.preset.epochs
        name = f"train_{variant}{self.suffix(seed)}"
        run_dir = os.path.join(self.steps.dir(name), "run")
        cfg = {"hypes": plain(h), "epochs": epochs, "seed": seed, "device": self.device.type,
               "data_key": self.steps.keys.get("data_opv2v_r")}
        if ref_key is not None:
            cfg["reference_data_key"] = ref_key
        rev = model_code_revision(h)
        if rev != 1:  # revision 1 adds nothing: caches written before revisions existed stay valid for such models
            cfg["model_code_revision"] = rev

        def fn(sd, fresh):
            os.makedirs(run_dir, exist_ok=True)
            t0 = time.time()
            train(h, model_dir=run_dir, epochs=epochs, seed=seed, device=str(self.device),
                  progress=self.plan.progress, log=self.log)
            return {"run_dir": run_dir, "epochs": find_last_checkpoint(run_dir),
                    "train_seconds": time.time() - t0}

        res = self.steps.run(name, cfg, fn)
        self.timing[name] = res.get("train_seconds", 0.0)
        return run_dir

    def model(self, variant: str, run_dir: str):
        if run_dir not in self._models:
            hypes, model, ep = load_trained(run_dir, self.device)
            self._models[run_dir] = (hypes, model)
        return self._models[run_dir]

    def evaluate(self, variant: str, run_dir: str, set_name: str, split_dir: str,
                 wild: Optional[dict] = None, step_name: Optional[str] = None, seed: Optional[int] = None) -> dict:
        """Cached evaluation; the result holds the eval record, the raw stats (overall, per scenario, per
        range band, forward times) live in ``stats.json``."""
        seed = self.seeds[0] if seed is None else seed
        name = (step_name or f"eval_{variant}_{set_name}") + self.suffix(seed)
        cfg = {"run": run_dir, "train_key": self.steps.keys.get(f"train_{variant}{self.suffix(seed)}"),
               "ckpt": selected_checkpoint(run_dir), "split": os.path.abspath(split_dir),
               "data_keys": [self.steps.keys.get(k) for k in ("data_opv2v_r", "data_adver_src")] +
               [self.steps.keys.get(f"weather_{set_name[6:]}") if set_name.startswith("adver_") else None],
               "wild": wild or {}, "max_frames": self.preset.max_eval_frames, "eval_version": EVAL_VERSION,
               "range_edges": self.range_edges, "bootstrap": [self.plan.bootstrap, self.plan.bootstrap_seed],
               "set_key": self.set_keys.get(set_name), "split_map": self.split_map_key}

        def fn(sd, fresh):
            hypes, model = self.model(variant, run_dir)
            h = apply_wild(hypes, wild or {})
            res = evaluate_split(model, h, split_dir, self.device, progress=self.plan.progress,
                                 max_frames=self.preset.max_eval_frames, range_edges=self.range_edges,
                                 split_map=self.plan.split_map)
            write_stats(os.path.join(sd, STATS_FILE), res)
            rec = eval_record(res, bootstrap=self.plan.bootstrap, bootstrap_seed=self.plan.bootstrap_seed,
                              variant=variant, set=set_name, wild=wild or {}, seed=seed)
            write_eval_yaml(os.path.join(sd, "eval.yaml"), rec)
            return rec

        rec = self.steps.run(name, cfg, fn)
        rec = dict(rec)
        rec["_stats"] = os.path.join(self.steps.dir(name), STATS_FILE)
        return rec

    def stats(self, rec: dict) -> dict:
        """The raw stats of an evaluation record (cached in memory)."""
        path = rec["_stats"]
        if path not in self._stats:
            self._stats[path] = read_stats(path)
        return self._stats[path]

    # ---------------------------------------------------------------- intervals
    def arm(self, recs: List[dict], tag: str = "C", band: Optional[str] = None) -> Optional[List[dict]]:
        """Per-seed scenario stats of split ``tag`` (optionally of one range band) of these records (one per
        seed); None when a record lacks that split."""
        out = []
        for rec in recs:
            st = self.stats(rec)
            if band is None:
                d = st["scenario_stats"].get(tag)
            else:
                d = (st["range_stats"].get(tag) or {}).get(band)
            if d is None:
                return None
            out.append(d)
        return out

    def pooled_arm(self, per_weather: Dict[str, List[dict]], tag: str = "C") -> Optional[List[dict]]:
        """Per seed: every weather set's scenario stats together (a source scenario's copies in several
        weathers stay one resampling cluster)."""
        arms = [self.arm(recs, tag) for recs in per_weather.values()]
        if not arms or any(a is None for a in arms):
            return None
        return [merge_scenario_stats(*[a[k] for a in arms]) for k in range(len(self.seeds))]

    def cell(self, arm: Optional[List[dict]], iou: float = 0.5) -> Optional[dict]:
        """An interval cell (``{value, lo, hi[, std]}``) of an arm, or None."""
        if not arm or not any(arm):
            return None
        return bootstrap_ap(arm, iou, n=self.plan.bootstrap, seed=self.plan.bootstrap_seed)
