"""Claims table: verdict logic on hand-made intervals and on hand-made per-scenario stats."""
import numpy as np
import pytest

from opencood_radar.paper import claims as C
from test_bootstrap import scen_set  # same folder (pytest puts it on sys.path)


@pytest.mark.parametrize("lo,hi,direction,margin,expected", [
    (0.05, 0.20, ">", 0.0, "holds"),
    (-0.30, -0.10, ">", 0.0, "fails"),
    (-0.05, 0.10, ">", 0.0, "inconclusive"),
    (-0.40, -0.20, "<", 0.0, "holds"),
    (0.10, 0.30, "<", 0.0, "fails"),
    (-0.10, 0.05, "<", 0.0, "inconclusive"),
    (-0.08, -0.02, ">", -0.10, "holds"),  # radar-camera loses less than 10 %
    (-0.30, -0.15, ">", -0.10, "fails"),
    (0.10, 0.30, "<", 0.25, "inconclusive"),
    (float("nan"), float("nan"), ">", 0.0, "inconclusive"),
    (None, None, "<", 0.0, "inconclusive"),
])
def test_verdict(lo, hi, direction, margin, expected):
    assert C.verdict(lo, hi, direction, margin) == expected


def test_verdict_rejects_bad_input():
    with pytest.raises(ValueError, match="direction"):
        C.verdict(0.0, 1.0, ">=", 0.0)
    with pytest.raises(ValueError, match="lo"):
        C.verdict(1.0, 0.0, ">", 0.0)


def _stats(table):
    """stats(variant, set) from {(variant, set): scenario stats}."""
    return lambda v, s: [table[(v, s)]] if (v, s) in table else None


def test_compute_claims_clear_holds_fails_and_overlap():
    good = scen_set(24, seed=1, quality=0.9)
    bad = scen_set(24, seed=1, quality=0.25)
    noisy_a = scen_set(24, seed=2)
    # better than noisy_a in one scenario only: a third of the replicates miss it, so the interval reaches 0
    noisy_b = dict(noisy_a, scene_005=scen_set(6, seed=2, quality=1.0)["scene_005"])
    table = {
        ("where2comm_l", "clear"): good, ("where2comm_l", "fog"): bad,            # LiDAR falls: holds
        ("bm2cp_rc", "fog"): bad,                                                  # RC does not hold: fails
        ("where2comm_lr", "clear"): bad, ("where2comm_lra", "clear"): good,      # LRA >= LR: holds
        ("where2comm_lr", "fog"): good, ("where2comm_lra", "fog"): bad,          # fails
        ("bm2cp_rc", "clear"): noisy_a, ("bm2cp_rca", "clear"): noisy_b,
    }
    table[("bm2cp_rca", "fog")] = bad
    res = {r.key + "|" + r.measured: r for r in C.compute_claims(_stats(table), ["clear", "fog"], n=300)}
    by = lambda key, what: next(r for k, r in res.items() if k.startswith(key) and what in k)  # noqa: E731
    assert by("lidar_fog", "where2comm_l").verdict == "holds"
    assert by("rc_fog_bm2cp_rc", "bm2cp_rc:").verdict == "fails"
    assert by("where2comm_lra_vs_where2comm_lr@clear", "clear").verdict == "holds"
    assert by("where2comm_lra_vs_where2comm_lr@fog", "fog").verdict == "fails"
    assert by("bm2cp_rca_vs_bm2cp_rc@fog", "fog").verdict == "inconclusive"  # identical arms: [0, 0]
    one = by("bm2cp_rca_vs_bm2cp_rc@clear", "clear")
    assert one.value > 0 and one.lo <= 0 < one.hi and one.verdict == "inconclusive"  # interval contains 0
    assert by("ladder_bm2cp_rc", "pooled").verdict == "not run"
    t = C.claims_table(list(res.values()))
    md = t.markdown()
    assert "| LiDAR-only AP falls in fog |" in md and "holds" in md and "fails" in md
    assert all(r[-1] != "not run" for r in t.rows) and "not checkable in this run" in md and "ladder_bm2cp_rc" in md


def test_too_few_scenarios_give_no_verdict():
    good, bad = scen_set(2, seed=1, quality=0.9), scen_set(2, seed=1, quality=0.2)
    (r,) = [x for x in C.compute_claims(lambda v, s: [{"clear": good, "fog": bad}[s]] if v == "where2comm_l" else None,
                                        ["clear", "fog"], n=100) if x.key == "lidar_fog_where2comm_l"]
    assert r.value < 0 and r.hi < 0  # the degenerate interval is clear ...
    assert r.verdict == "inconclusive" and "2 scenarios: too few" in r.measured  # ... but says nothing


def test_sweep_and_latency_claims():
    base = scen_set(20, seed=4, quality=0.8)
    same = scen_set(20, seed=4, quality=0.8)
    collapsed = scen_set(20, seed=4, quality=0.05)
    sweeps = {"pose": {"where2comm_lra": {0.0: [base], 0.6: [same]}},
              "latency": {"where2comm_lra": {0.0: [base], 600.0: [collapsed]}}}
    rng = np.random.default_rng(0)
    fwd = {"where2comm_lr": list(10 + rng.normal(0, 0.2, 40)), "where2comm_lra": list(10.5 + rng.normal(0, 0.2, 40)),
           "bm2cp_rc": list(10 + rng.normal(0, 0.2, 40)), "bm2cp_rca": list(20 + rng.normal(0, 0.2, 40))}
    res = {r.key: r for r in C.compute_claims(lambda v, s: None, [], sweeps=sweeps, forward_ms=fwd.get, n=300)}
    assert res["pose_where2comm_lra"].verdict == "holds"  # unchanged AP
    assert res["latency_where2comm_lra"].verdict == "fails"
    assert res["doppler_cost_where2comm_lra"].verdict == "holds"  # ~5 % overhead
    assert res["doppler_cost_bm2cp_rca"].verdict == "fails"  # ~100 %
    cells = res["doppler_cost_bm2cp_rca"].cells()
    assert cells[-1] == "fails" and cells[2].endswith(" %") and cells[4] == "< +25 %"


def test_radar_over_lidar_claim_per_weather():
    good, bad = scen_set(12, seed=1, quality=0.9), scen_set(12, seed=1, quality=0.25)
    table = {("where2comm_lra", "fog"): good, ("where2comm_l", "fog"): bad,
             ("where2comm_lra", "clear"): bad, ("where2comm_l", "clear"): good}
    res = {r.key: r.verdict for r in C.compute_claims(_stats(table), ["clear", "fog"], n=200)}
    assert res["where2comm_lra_vs_where2comm_l@fog"] == "holds"
    assert res["where2comm_lra_vs_where2comm_l@clear"] == "fails"


def test_radar_only_ratio_claim_only_when_the_radar_only_row_ran():
    """R / L - 1 on clear against V2X-R's lower bound 0.68 (margin -32 %): a row only when where2comm_r ran."""
    lidar = scen_set(24, seed=3, quality=0.9)
    weak, equal = scen_set(24, seed=3, quality=0.2), scen_set(24, seed=3, quality=0.9)
    keys = lambda rs: [r.key for r in rs]  # noqa: E731
    assert not [k for k in keys(C.compute_claims(_stats({("where2comm_l", "clear"): lidar}), ["clear"], n=50))
                if k.startswith("radar_only")]
    for radar, want in ((weak, "fails"), (equal, "holds")):
        table = {("where2comm_l", "clear"): lidar, ("where2comm_r", "clear"): radar}
        (r,) = [x for x in C.compute_claims(_stats(table), ["clear"], n=200) if x.key == "radar_only_where2comm_r"]
        assert r.margin == -0.32 and r.verdict == want, (r.value, r.lo, r.hi)


def test_rca_over_lc_in_fog_and_the_fog_drop_comparison():
    """RCA >= LC is claimed in fog only; LRA's relative fog drop against L's and LR's (four arms, one draw)."""
    good, mid, bad = (scen_set(16, seed=5, quality=q) for q in (0.9, 0.6, 0.2))
    table = {("bm2cp_rca", "fog"): good, ("bm2cp_lc", "fog"): bad,
             ("bm2cp_rca", "clear"): bad, ("bm2cp_lc", "clear"): good,
             # LRA keeps its AP in fog, L collapses: LRA's drop is smaller; LR falls less than LRA: fails
             ("where2comm_lra", "clear"): mid, ("where2comm_lra", "fog"): mid,
             ("where2comm_l", "clear"): good, ("where2comm_l", "fog"): bad,
             ("where2comm_lr", "clear"): bad, ("where2comm_lr", "fog"): good}
    res = {r.key: r for r in C.compute_claims(_stats(table), ["clear", "fog"], n=200)}
    assert res["rca_vs_lc@fog"].verdict == "holds"
    assert not [k for k in res if k.startswith("rca_vs_lc@clear")]  # not claimed in clear
    lra_l = res["fog_drop_where2comm_lra_vs_where2comm_l"]
    assert lra_l.verdict == "holds" and lra_l.value > 0.5  # LRA ~0 minus L ~-0.8
    assert res["fog_drop_where2comm_lra_vs_where2comm_lr"].verdict == "fails"
    # a missing arm is "not run", never a verdict
    del table[("where2comm_lr", "fog")]
    res = {r.key: r for r in C.compute_claims(_stats(table), ["clear", "fog"], n=50)}
    assert res["fog_drop_where2comm_lra_vs_where2comm_lr"].verdict == "not run"


def test_table_notes_name_an_epochs_override():
    """A table note must not say "8 epochs" of a run that trained 16 (``--epochs`` overrides the preset)."""
    from types import SimpleNamespace

    from opencood_radar.paper.presets import PRESETS
    from opencood_radar.paper.tables import TableNotes

    def note(epochs):
        rep = TableNotes()
        rep.preset, rep.plan = PRESETS["small"], SimpleNamespace(epochs=epochs)
        return rep.preset_note()

    assert note(None) == PRESETS["small"].note
    assert note(PRESETS["small"].epochs) == PRESETS["small"].note
    assert note(16).endswith(f"trained 16 epochs (--epochs, instead of the preset's {PRESETS['small'].epochs})")
