"""Uncertainty of AP: a percentile bootstrap that resamples *scenarios* (clusters of correlated frames).

Frames of one scenario share the scene, the traffic and the weather draw, so they are not independent
samples; resampling frames would give intervals that are too narrow. The unit here is the scenario: a
replicate draws as many scenarios as the set holds, with replacement, concatenates their per-frame TP/FP
records in dataset order (a scenario drawn twice appears twice) and computes AP exactly as
:func:`opencood_radar.eval.ap.calculate_ap` does (OpenCOOD's VOC2010 AP; within-frame sorting unless
``global_sort``). The identity replicate therefore reproduces the point estimate bit for bit.

Inputs are *scenario stats*: ``{scenario_id: result_stat}`` with ``result_stat`` in OpenCOOD's layout
(``{0.3: {'tp', 'fp', 'score', 'gt'}, 0.5: ..., 0.7: ...}``) holding that scenario's frames only.
:func:`opencood_radar.eval.runner.run_inference` records them.

Several arms (models, weather sets, sweep settings) evaluated on the same scenarios are resampled with the
same scenario draw, so differences between arms are *paired* (:func:`bootstrap_effect`). An arm may hold
several training seeds: a replicate then also resamples the seeds (with replacement) and averages their APs,
so the interval covers both the test-set and the training-seed variation (the "pooled" interval).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Dict, List, Mapping, Optional, Sequence, Tuple, Union

import numpy as np

from opencood_radar.eval import ap as _ap
from opencood_radar.eval.metrics import merge_result_stats

DEFAULT_N = 1000
DEFAULT_SEED = 0
DEFAULT_LEVEL = 0.95
# fewer scenarios than this: the interval is computed but not shown, and no claim verdict is drawn from it
# (two scenarios allow three distinct resamples; a percentile interval of those says nothing)
MIN_SCENARIOS = 3

ScenarioStats = Mapping[str, dict]


def ap_from_arrays(tp: np.ndarray, fp: np.ndarray, n_gt: int) -> float:
    """OpenCOOD's AP (cumulative TP/FP, recall = tp / n_gt, precision = tp / (tp + fp), VOC2010
    interpolation of :func:`opencood_radar.eval.ap.voc_ap`), vectorised; equal to ``calculate_ap`` on the
    same ordered records. ``n_gt == 0`` -> NaN (no GT: AP undefined; the point estimate says 0.0 like
    OpenCOOD's guard, the bootstrap skips such replicates)."""
    if n_gt <= 0:
        return float("nan")
    if tp.size == 0:
        return 0.0
    tp_c = np.cumsum(tp)
    fp_c = np.cumsum(fp)
    rec = tp_c / float(n_gt)
    prec = tp_c / np.maximum(fp_c + tp_c, 1e-300)
    mrec = np.concatenate(([0.0], rec, [1.0]))
    mpre = np.concatenate(([0.0], prec, [0.0]))
    mpre = np.maximum.accumulate(mpre[::-1])[::-1]
    d = mrec[1:] - mrec[:-1]
    return float(np.sum(np.where(d != 0.0, d * mpre[1:], 0.0)))


@dataclass
class _Packed:
    """One seed of one arm at one IoU: per-scenario arrays, aligned to the union scenario list."""

    tp: List[Optional[np.ndarray]]
    fp: List[Optional[np.ndarray]]
    score: List[Optional[np.ndarray]]
    gt: np.ndarray  # (n_scen,) int


def _pack(scen_stats: ScenarioStats, scenarios: Sequence[str], iou: float) -> _Packed:
    tp, fp, sc, gt = [], [], [], np.zeros(len(scenarios), np.int64)
    for i, s in enumerate(scenarios):
        st = scen_stats.get(s)
        if st is None:
            tp.append(None), fp.append(None), sc.append(None)
            continue
        if iou not in st:
            raise KeyError(f"bootstrap: scenario {s!r} has no IoU threshold {iou}; has {sorted(st)}")
        r = st[iou]
        tp.append(np.asarray(r["tp"], np.float64))
        fp.append(np.asarray(r["fp"], np.float64))
        sc.append(np.asarray(r["score"], np.float64))
        gt[i] = int(r["gt"])
    return _Packed(tp, fp, sc, gt)


def _ap_of_draw(p: _Packed, idx: np.ndarray, global_sort: bool) -> float:
    parts = [i for i in idx if p.tp[i] is not None]
    if not parts:
        return float("nan")
    tp = np.concatenate([p.tp[i] for i in parts])
    fp = np.concatenate([p.fp[i] for i in parts])
    if global_sort:
        sc = np.concatenate([p.score[i] for i in parts])
        o = np.argsort(-sc, kind="stable")
        tp, fp = tp[o], fp[o]
    return ap_from_arrays(tp, fp, int(p.gt[parts].sum()))


def point_ap(scen_stats: ScenarioStats, iou: float = 0.5, global_sort: bool = False) -> float:
    """AP of the scenarios in their order, by ``opencood_radar.eval.ap.calculate_ap`` (OpenCOOD)."""
    if not scen_stats:
        return float("nan")
    merged = merge_result_stats(*scen_stats.values())
    if merged[iou]["gt"] == 0:
        return float("nan")
    return float(_ap.calculate_ap(merged, iou, global_sort)[0])


Arm = Union[ScenarioStats, Sequence[ScenarioStats]]  # one seed, or one entry per seed


def _seeds(arm: Arm) -> List[ScenarioStats]:
    if isinstance(arm, Mapping):
        return [arm]
    seeds = list(arm)
    if not seeds:
        raise ValueError("bootstrap: an arm with no seeds")
    return seeds


def _interval(values: np.ndarray, level: float) -> Tuple[float, float]:
    v = values[np.isfinite(values)]
    if v.size == 0:
        return float("nan"), float("nan")
    a = (1.0 - level) / 2.0
    lo, hi = np.quantile(v, [a, 1.0 - a])
    return float(lo), float(hi)


def bootstrap_statistic(arms: Mapping[str, Arm], statistic: Callable[[Dict[str, float]], float],
                        iou: float = 0.5, n: int = DEFAULT_N, seed: int = DEFAULT_SEED, level: float = DEFAULT_LEVEL,
                        global_sort: bool = False) -> Dict[str, float]:
    """Point value and percentile interval of ``statistic({arm: AP})``, arms resampled jointly by scenario.

    ``arms[name]`` is ``{scenario_id: result_stat}`` (one seed) or a list of them (one per seed). When every
    arm holds the same scenario ids, each replicate draws scenarios with replacement once for all arms
    (paired); otherwise (e.g. a clear and a fog set made of different scenarios) each arm draws from its own
    scenarios (unpaired, ``paired: False`` in the result). The seeds are drawn with replacement too, one draw
    for all arms when they hold the same number of seeds (seed k of one arm goes with seed k of the other: the
    same trained models evaluated on two sets stay paired), else per arm; an arm's AP is the mean over the drawn
    seeds. Replicates where the statistic is not finite (e.g. no GT
    drawn) are left out and counted.

    Returns ``{"value", "lo", "hi", "n", "n_valid", "n_scenarios", "n_seeds", "level", "seed", "paired"}``
    (``n_scenarios``: the fewest scenarios of any arm); ``value`` is the
    statistic of the per-arm mean over seeds of the OpenCOOD AP on the full set.
    """
    if n < 0:
        raise ValueError(f"bootstrap: n must be >= 0, got {n}")
    if not 0.0 < level < 1.0:
        raise ValueError(f"bootstrap: level must be in (0, 1), got {level}")
    arm_seeds = {k: _seeds(a) for k, a in arms.items()}
    own = {k: _dataset_order({k: seeds}) for k, seeds in arm_seeds.items()}
    paired = len({tuple(sorted(o)) for o in own.values()}) <= 1
    point = {k: float(np.mean([point_ap(st, iou, global_sort) for st in seeds])) for k, seeds in arm_seeds.items()}
    try:
        value = float(statistic(point))
    except ZeroDivisionError:
        value = float("nan")
    n_scen = min((len(o) for o in own.values()), default=0)
    out = {"value": value, "lo": float("nan"), "hi": float("nan"), "n": int(n), "n_valid": 0,
           "n_scenarios": n_scen, "n_seeds": max((len(s) for s in arm_seeds.values()), default=0),
           "level": float(level), "seed": int(seed), "paired": bool(paired)}
    if n == 0 or n_scen == 0:
        return out
    # scenario order = dataset order (first appearance), so the identity draw is the point estimate
    orders = {k: (_dataset_order(arm_seeds) if paired else own[k]) for k in arm_seeds}
    packed = {k: [_pack(st, orders[k], iou) for st in seeds] for k, seeds in arm_seeds.items()}
    rng = np.random.default_rng(seed)
    vals = np.empty(n, np.float64)
    n_seed = {len(ps) for ps in packed.values()}
    same_seeds = len(n_seed) == 1  # equal seed counts: seed k of every arm drawn together (the same trained
    # model evaluated twice stays paired; for independent models the shared index is still a valid draw)
    for b in range(n):
        if paired:
            m = len(orders[next(iter(orders))])
            shared = np.sort(rng.integers(0, m, size=m))
        ns = next(iter(n_seed))
        shared_pick = (rng.integers(0, ns, size=ns) if ns > 1 else (0,)) if same_seeds else None
        aps = {}
        for k, ps in packed.items():
            if paired:
                idx = shared
            else:
                m = len(orders[k])
                idx = np.sort(rng.integers(0, m, size=m))
            if same_seeds:
                pick = shared_pick
            else:
                pick = rng.integers(0, len(ps), size=len(ps)) if len(ps) > 1 else (0,)
            aps[k] = float(np.mean([_ap_of_draw(ps[j], idx, global_sort) for j in pick]))
        try:
            vals[b] = float(statistic(aps))
        except ZeroDivisionError:
            vals[b] = float("nan")
    out["lo"], out["hi"] = _interval(vals, level)
    out["n_valid"] = int(np.isfinite(vals).sum())
    return out


def _dataset_order(arm_seeds: Mapping[str, List[ScenarioStats]]) -> List[str]:
    """The scenario ids in the order of the first stats that hold them (insertion = dataset order)."""
    seen: Dict[str, None] = {}
    for seeds in arm_seeds.values():
        for st in seeds:
            for s in st:
                seen.setdefault(s, None)
    return list(seen)


def bootstrap_ap(scen_stats: Arm, iou: float = 0.5, n: int = DEFAULT_N, seed: int = DEFAULT_SEED,
                 level: float = DEFAULT_LEVEL, global_sort: bool = False) -> Dict[str, float]:
    """AP at ``iou`` with its ``level`` percentile bootstrap interval over scenarios (and seeds, when a
    list of per-seed scenario stats is given). Keys as :func:`bootstrap_statistic` returns, ``value`` = AP;
    with several seeds also ``std`` (sample std of the per-seed APs)."""
    out = bootstrap_statistic({"ap": scen_stats}, lambda a: a["ap"], iou, n, seed, level, global_sort)
    seeds = _seeds(scen_stats)
    if len(seeds) > 1:
        per = [point_ap(st, iou, global_sort) for st in seeds]
        out["per_seed"] = [float(v) for v in per]
        out["std"] = float(np.std(per, ddof=1))
    return out


def bootstrap_effect(a: Arm, b: Arm, kind: str = "diff", iou: float = 0.5, n: int = DEFAULT_N,
                     seed: int = DEFAULT_SEED, level: float = DEFAULT_LEVEL, global_sort: bool = False) -> Dict[str, float]:
    """Paired effect of arm ``b`` against arm ``a``: ``diff`` = AP_b - AP_a, ``rel`` = AP_b / AP_a - 1."""
    if kind == "diff":
        fn = lambda x: x["b"] - x["a"]  # noqa: E731
    elif kind == "rel":
        fn = lambda x: (x["b"] / x["a"] - 1.0) if x["a"] > 0 else float("nan")  # noqa: E731
    else:
        raise ValueError(f"bootstrap_effect: kind must be 'diff' or 'rel', got {kind!r}")
    return bootstrap_statistic({"a": a, "b": b}, fn, iou, n, seed, level, global_sort)


def bootstrap_mean_ratio(a: Sequence[float], b: Sequence[float], n: int = DEFAULT_N, seed: int = DEFAULT_SEED,
                         level: float = DEFAULT_LEVEL) -> Dict[str, float]:
    """mean(b) / mean(a) - 1 of two independent samples (e.g. per-frame forward times in ms), with a
    percentile bootstrap interval resampling each sample on its own."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    out = {"value": float("nan"), "lo": float("nan"), "hi": float("nan"), "n": int(n), "n_valid": 0,
           "level": float(level), "seed": int(seed)}
    if a.size == 0 or b.size == 0 or a.mean() <= 0:
        return out
    out["value"] = float(b.mean() / a.mean() - 1.0)
    if n == 0:
        return out
    rng = np.random.default_rng(seed)
    ia = rng.integers(0, a.size, size=(n, a.size))
    ib = rng.integers(0, b.size, size=(n, b.size))
    vals = b[ib].mean(1) / a[ia].mean(1) - 1.0
    out["lo"], out["hi"] = _interval(vals, level)
    out["n_valid"] = int(np.isfinite(vals).sum())
    return out


def merge_scenario_stats(*many: ScenarioStats) -> Dict[str, dict]:
    """Union of scenario stats; a scenario id present in several (e.g. the same source scenario in two
    weather copies) gets its records concatenated, so it stays one resampling cluster."""
    out: Dict[str, dict] = {}
    for st in many:
        for s, r in st.items():
            out[s] = merge_result_stats(out[s], r) if s in out else r
    return out
