"""Scenario bootstrap of AP: OpenCOOD-identical values, intervals that contain the estimate, narrow with
more scenarios, are reproducible by seed, resample scenarios (not frames), paired effects, seeds pooled."""
import numpy as np
import pytest

from opencood_radar.eval import ap as A
from opencood_radar.eval import bootstrap as B
from opencood_radar.eval import metrics, record, splits
from opencood_radar.ops.boxes import boxes_to_corners_3d


def scenario(rng, frames=5, quality=None):
    """One scenario's result_stat: per frame a few GT, detections TP with a scenario-level probability."""
    q = rng.uniform(0.3, 0.9) if quality is None else quality
    st = A.new_result_stat()
    for _ in range(frames):
        n_gt = int(rng.integers(1, 6))
        n_det = int(rng.integers(0, 8))
        sc = np.sort(rng.uniform(0, 1, n_det))[::-1]
        for thr, shrink in ((0.3, 1.0), (0.5, 0.85), (0.7, 0.6)):
            tp = (rng.uniform(0, 1, n_det) < q * shrink).astype(int)
            # never more TPs than GT in a frame
            over = np.cumsum(tp) > n_gt
            tp[over] = 0
            r = st[thr]
            r["tp"] += tp.tolist()
            r["fp"] += (1 - tp).tolist()
            r["score"] += sc.tolist()
            r["gt"] += n_gt
    return st


def scen_set(n, seed=0, **kw):
    rng = np.random.default_rng(seed)
    return {f"scene_{i:03d}": scenario(rng, **kw) for i in range(n)}


def test_vectorised_ap_equals_opencood_calculate_ap():
    rng = np.random.default_rng(3)
    for _ in range(50):
        st = scenario(rng, frames=int(rng.integers(1, 6)))
        for thr in (0.3, 0.5, 0.7):
            r = st[thr]
            ref = A.calculate_ap(st, thr)[0]
            got = B.ap_from_arrays(np.asarray(r["tp"], float), np.asarray(r["fp"], float), r["gt"])
            assert got == pytest.approx(ref, abs=1e-12)


def test_point_value_is_the_opencood_ap_of_the_merged_set():
    s = scen_set(12)
    merged = metrics.merge_result_stats(*s.values())
    for thr, key in zip(A.IOU_THRESHOLDS, A.AP_KEYS):
        b = B.bootstrap_ap(s, thr, n=50)
        assert b["value"] == pytest.approx(A.eval_final_results(merged)[key], abs=1e-12)
        assert b["n_scenarios"] == 12 and b["n_valid"] == 50
    # global sorting is passed through
    assert B.bootstrap_ap(s, 0.5, n=0, global_sort=True)["value"] == pytest.approx(
        A.calculate_ap(merged, 0.5, True)[0], abs=1e-12)


def test_interval_contains_point_estimate():
    for seed in range(5):
        s = scen_set(20, seed=seed)
        for thr in (0.3, 0.5, 0.7):
            b = B.bootstrap_ap(s, thr, n=400, seed=seed)
            assert b["lo"] < b["value"] < b["hi"], b


def test_interval_narrows_with_more_scenarios():
    few = B.bootstrap_ap(scen_set(8, seed=1), 0.5, n=500)
    many = B.bootstrap_ap(scen_set(128, seed=1), 0.5, n=500)
    w_few, w_many = few["hi"] - few["lo"], many["hi"] - many["lo"]
    assert w_many < 0.5 * w_few, (w_few, w_many)  # ~1/sqrt(16) expected


def test_reproducible_by_seed():
    s = scen_set(15, seed=2)
    a, b = B.bootstrap_ap(s, 0.5, n=300, seed=7), B.bootstrap_ap(s, 0.5, n=300, seed=7)
    c = B.bootstrap_ap(s, 0.5, n=300, seed=8)
    assert (a["lo"], a["hi"]) == (b["lo"], b["hi"])
    assert (a["lo"], a["hi"]) != (c["lo"], c["hi"])


def test_resampling_unit_is_the_scenario():
    """One scenario with many varied frames: every replicate redraws that same scenario, so the interval
    is the point (a frame bootstrap would spread)."""
    s = scen_set(1, frames=40)
    b = B.bootstrap_ap(s, 0.5, n=200)
    assert b["lo"] == pytest.approx(b["value"]) and b["hi"] == pytest.approx(b["value"])
    # 40 one-frame scenarios of the same kind do spread
    rng = np.random.default_rng(0)
    frames = {f"f{i}": scenario(rng, frames=1, quality=0.6) for i in range(40)}
    f = B.bootstrap_ap(frames, 0.5, n=200)
    assert f["hi"] - f["lo"] > 0.02


def test_paired_effect_of_identical_arms_is_zero_and_sign_follows_the_better_arm():
    s = scen_set(20, seed=4)
    e = B.bootstrap_effect(s, s, "diff", n=200)
    assert e["value"] == 0.0 and e["lo"] == 0.0 and e["hi"] == 0.0
    better = scen_set(20, seed=4, quality=0.95)
    worse = scen_set(20, seed=4, quality=0.3)
    d = B.bootstrap_effect(worse, better, "diff", n=300)
    assert d["lo"] > 0 and d["value"] > 0
    r = B.bootstrap_effect(better, worse, "rel", n=300)
    assert r["hi"] < 0 and -1.0 <= r["lo"]


def test_seeds_are_pooled():
    a, b = scen_set(20, seed=5, quality=0.4), scen_set(20, seed=5, quality=0.8)
    one = B.bootstrap_ap(a, 0.5, n=300)
    both = B.bootstrap_ap([a, b], 0.5, n=300)
    pa, pb = B.point_ap(a), B.point_ap(b)
    assert both["value"] == pytest.approx((pa + pb) / 2)
    assert both["std"] == pytest.approx(np.std([pa, pb], ddof=1))
    assert both["n_seeds"] == 2 and both["per_seed"] == [pytest.approx(pa), pytest.approx(pb)]
    assert both["hi"] - both["lo"] > one["hi"] - one["lo"]  # seed variation widens the interval


def test_merge_scenario_stats_keeps_one_cluster_per_scenario():
    s = scen_set(3, seed=6)
    m = B.merge_scenario_stats(s, s)
    assert list(m) == list(s)
    assert m["scene_001"][0.5]["gt"] == 2 * s["scene_001"][0.5]["gt"]


def test_mean_ratio_interval():
    a = np.full(50, 10.0) + np.random.default_rng(0).normal(0, 0.5, 50)
    b = a * 1.5
    r = B.bootstrap_mean_ratio(a, b, n=300)
    assert r["value"] == pytest.approx(0.5)
    assert r["lo"] < 0.5 < r["hi"] or r["lo"] == pytest.approx(0.5, abs=0.05)


def test_bad_arguments():
    with pytest.raises(ValueError, match="level"):
        B.bootstrap_ap(scen_set(2), 0.5, level=1.5)
    with pytest.raises(ValueError, match="n must be"):
        B.bootstrap_ap(scen_set(2), 0.5, n=-1)
    with pytest.raises(ValueError, match="kind"):
        B.bootstrap_effect(scen_set(2), scen_set(2), "ratio")


# ---------------------------------------------------------------- bookkeeping in the protocol
def _box(x, y=0.0):
    return [x, y, -1.0, 1.5, 2.0, 4.0, 0.0]


def test_range_bands_split_detections_and_gt():
    bands = metrics.range_bands()
    assert bands == [(0.0, 30.0), (30.0, 50.0), (50.0, 100.0)]
    assert [metrics.band_label(b) for b in bands] == ["0-30", "30-50", "50-100"]
    with pytest.raises(ValueError, match="increasing"):
        metrics.range_bands([0, 30, 20])
    gt = boxes_to_corners_3d(np.array([_box(10), _box(35), _box(60, 5)]))
    det = boxes_to_corners_3d(np.array([_box(10.2), _box(35.1), _box(20)]))
    sc = np.array([0.9, 0.8, 0.7])
    got = {}
    for b in bands:
        pb, ps = metrics._select_band(det, sc, b)
        gb, _ = metrics._select_band(gt, None, b)
        st = A.new_result_stat()
        A.calculate_tp_fp(pb, ps, gb, st, 0.5)
        got[metrics.band_label(b)] = (st[0.5]["tp"], st[0.5]["fp"], st[0.5]["gt"])
    assert got == {"0-30": ([1, 0], [0, 1], 1), "30-50": ([1], [0], 1), "50-100": ([], [], 1)}


def test_frame_scenario_reads_our_and_opencoods_datasets():
    class Scen:
        def __init__(self, name):
            self.name = name

    class Ours:
        scenarios = [Scen("a"), Scen("b")]
        samples = [(0, 0), (0, 1), (1, 0)]

    class OpenCOOD:
        len_record = [2, 5]
        scenario_folders = ["/d/test/s0", "/d/test/s1"]

    class Nothing:
        pass

    assert [splits.frame_scenario(Ours(), i) for i in range(3)] == ["a", "a", "b"]
    assert [splits.frame_scenario(OpenCOOD(), i) for i in range(5)] == ["s0", "s0", "s1", "s1", "s1"]
    assert splits.frame_scenario(Nothing(), 0) is None


def test_eval_record_has_intervals_ranges_and_settings():
    sc = {"S": scen_set(4, seed=8), "D": {f"d{i}": v for i, v in enumerate(scen_set(4, seed=9).values())}}
    sc["C"] = {**sc["S"], **sc["D"]}
    stats = {t: metrics.merge_result_stats(*s.values()) for t, s in sc.items()}
    result = {"splits": {t: dict(metrics.final_aps(stats[t]), frames=20) for t in stats}, "comm_rate": 0.1,
              "latency_ms": 3.0, "frames": 40, "scenario_stats": sc,
              "range_stats": {t: {"0-30": s, "30-50": {}} for t, s in sc.items()}, "resample_unit": "scenario"}
    rec = record.eval_record(result, bootstrap=200, bootstrap_seed=1)
    lo, hi = rec["ap_50_ci"]
    assert lo < rec["ap_50"] < hi
    assert rec["splits"]["S"]["scenarios"] == 4 and len(rec["splits"]["D"]["ap_70_ci"]) == 2
    assert rec["ranges"]["C"]["0-30"]["ap_50"] == pytest.approx(rec["ap_50"], abs=1e-6)
    assert rec["ranges"]["C"]["30-50"] == {"ap_30": None, "ap_30_ci": [None, None], "ap_50": None,
                                            "ap_50_ci": [None, None], "ap_70": None, "ap_70_ci": [None, None], "gt": 0}
    assert rec["bootstrap"] == {"replicates": 200, "seed": 1, "level": 0.95, "unit": "scenario",
                                "method": "percentile, scenarios drawn with replacement"}
    assert record.eval_record(result, bootstrap=200, bootstrap_seed=1) == rec


def test_arms_on_different_scenarios_are_resampled_unpaired():
    clear = scen_set(20, seed=10, quality=0.9)
    fog = {f"fog_{k}": v for k, v in scen_set(20, seed=11, quality=0.3).items()}  # other scenarios
    e = B.bootstrap_effect(clear, fog, "diff", n=300)
    assert e["paired"] is False and e["n_scenarios"] == 20
    assert e["value"] == pytest.approx(B.point_ap(fog) - B.point_ap(clear))
    assert e["hi"] < 0
    assert B.bootstrap_effect(clear, clear, "diff", n=10)["paired"] is True
