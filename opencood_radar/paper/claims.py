"""The paper's qualitative claims, checked on what a run measured: effect, 95 % interval, verdict.

Each claim is a statement about an *effect* (a difference or a relative change of AP@0.5, or a relative
latency overhead) compared with a *margin*: ``effect > margin`` or ``effect < margin``. The effect's interval
is a paired bootstrap over scenarios (and training seeds, when several were trained;
:mod:`opencood_radar.eval.bootstrap`). The verdict is read off the interval:

- ``holds``: the whole interval lies on the claimed side of the margin;
- ``fails``: the whole interval lies on the other side;
- ``inconclusive``: the interval contains the margin (the data cannot tell), or the effect could not be
  measured (a variant or set missing is reported as ``not run``).

The claims (ids, margins and wording in :data:`CLAIMS`; margins are the reading of the paper's words stated
here, fixed before any run):

- ``lidar_fog_<v>``: LiDAR-only AP falls in fog: relative change fog vs clear of Where2comm (LiDAR) < 0;
- ``rc_fog_<v>``: radar-camera holds in fog: relative change of BM2CP-RC / -RCA > -10 %;
- ``lra_vs_lr@<w>`` / ``rca_vs_rc@<w>``: LRA >= LR and RCA >= RC in every weather w: AP difference > 0;
- ``lra_vs_l@<w>``: the LiDAR-radar model LRA >= LiDAR-only Where2comm in every weather (Table 3): difference > 0;
- ``rca_vs_lc@fog``: the radar-camera model RCA >= LiDAR-camera BM2CP in fog (Table 3; in clear the paper's RC sits
  below LC, so only fog is claimed): difference > 0;
- ``fog_drop_<a>_vs_<b>``: LRA loses less in fog than L and LR: (AP_fog / AP_clear - 1) of LRA minus the same of
  the other model > 0 (relative changes; both models' clear and fog sets resampled together);
- ``radar_only_<v>``: not the paper's: radar-only Where2comm (R, R+A) against LiDAR-only on clear reaches V2X-R's
  published radar/LiDAR ratio band (0.68-0.86 on CARLA radar): relative change R vs L > -32 %, i.e. ratio > 0.68;
- ``ladder_<k>``: the Table 5 ladder is monotone: each row minus the row above > 0 (pooled sets);
- ``pose_<v>`` / ``latency_<v>``: robustness degrades gracefully: AP at the largest pose error (latency)
  keeps more than half of the AP at zero (relative change > -50 %);
- ``doppler_cost_<v>``: the Doppler modules cost little latency: mean forward time of LRA (RCA) over LR (RC),
  minus 1, < 25 % (the paper: ~2-3 ms on a ~14-58 ms model).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Dict, List, Optional, Sequence

from opencood_radar.eval import bootstrap as B
from opencood_radar.eval.tables import Table
from opencood_radar.eval.tables import label as variant_label
from opencood_radar.paper.variants import PAPER_VARIANTS

HOLDS, FAILS, INCONCLUSIVE, NOT_RUN = "holds", "fails", "inconclusive", "not run"


@dataclass(frozen=True)
class ClaimSpec:
    key: str
    text: str
    direction: str  # ">" or "<": the claim is effect <direction> margin
    margin: float
    unit: str  # "pts" (AP difference x 100) or "%" (relative change x 100)


def verdict(lo: Optional[float], hi: Optional[float], direction: str, margin: float) -> str:
    """``holds`` when [lo, hi] lies wholly on the claimed side of ``margin`` (``effect > margin`` for
    ``direction == ">"``, ``effect < margin`` for ``"<"``), ``fails`` when wholly on the other side,
    ``inconclusive`` when it contains the margin or is not finite."""
    if direction not in (">", "<"):
        raise ValueError(f"claim direction: expected '>' or '<', got {direction!r}")
    if lo is None or hi is None or not (math.isfinite(lo) and math.isfinite(hi)):
        return INCONCLUSIVE
    if lo > hi:
        raise ValueError(f"claim interval: lo {lo} > hi {hi}")
    if direction == ">":
        return HOLDS if lo > margin else (FAILS if hi < margin else INCONCLUSIVE)
    return HOLDS if hi < margin else (FAILS if lo > margin else INCONCLUSIVE)


@dataclass
class ClaimResult:
    key: str
    claim: str
    measured: str  # what was compared, in words
    value: Optional[float]
    lo: Optional[float]
    hi: Optional[float]
    direction: str
    margin: float
    unit: str
    verdict: str

    def cells(self) -> List[str]:
        f = (lambda v: "n/a" if v is None or not math.isfinite(v) else f"{100.0 * v:+.2f}")  # noqa: E731
        u = " pts" if self.unit == "pts" else " %"
        eff = "n/a" if self.value is None or not math.isfinite(self.value) else f"{f(self.value)}{u}"
        ci = "n/a" if self.lo is None or not math.isfinite(self.lo) else f"[{f(self.lo)}, {f(self.hi)}]"
        return [self.claim, self.measured, eff, ci, f"{self.direction} {100.0 * self.margin:+g}{u}", self.verdict]


def result_from_interval(spec: ClaimSpec, measured: str, b: Optional[Dict[str, float]]) -> ClaimResult:
    """A claim row from a bootstrap result (``{value, lo, hi}``) or None (not run)."""
    if b is None:
        return ClaimResult(spec.key, spec.text, measured, None, None, None, spec.direction, spec.margin, spec.unit,
                           NOT_RUN)
    v = verdict(b.get("lo"), b.get("hi"), spec.direction, spec.margin)
    ns = b.get("n_scenarios")
    if ns is not None and ns < B.MIN_SCENARIOS:
        v = INCONCLUSIVE  # too few scenarios for an interval
        measured += f" ({ns} scenario{'s' if ns != 1 else ''}: too few)"
    return ClaimResult(spec.key, spec.text, measured, b.get("value"), b.get("lo"), b.get("hi"), spec.direction,
                       spec.margin, spec.unit, v)


LIDAR_FOG = ClaimSpec("lidar_fog", "LiDAR-only AP falls in fog", "<", 0.0, "%")
RC_FOG = ClaimSpec("rc_fog", "radar-camera holds in fog (loses < 10 %)", ">", -0.10, "%")
FUSION_GE = ClaimSpec("fusion_ge", "Doppler attention variant >= its plain radar variant", ">", 0.0, "pts")
LADDER = ClaimSpec("ladder", "Table 5 ladder is monotone (each row above the previous)", ">", 0.0, "pts")
ROBUST = ClaimSpec("robust", "degrades gracefully (keeps > 50 % of its AP)", ">", -0.50, "%")
RADAR_ONLY = ClaimSpec("radar_only", "radar-only reaches V2X-R's radar/LiDAR ratio (> 0.68)", ">", -0.32, "%")
LATENCY = ClaimSpec("latency", "Doppler modules cost little latency (< 25 %)", "<", 0.25, "%")
RCA_FOG = ClaimSpec("rca_vs_lc", "radar-camera RCA >= LiDAR-camera in fog", ">", 0.0, "pts")
FOG_DROP = ClaimSpec("fog_drop", "LRA's fog drop smaller than the other model's", ">", 0.0, "%")
CLAIMS = (LIDAR_FOG, RC_FOG, FUSION_GE, LADDER, ROBUST, LATENCY, RADAR_ONLY, RCA_FOG, FOG_DROP)

# (attention variant, plain variant) pairs of the per-weather claims
FUSION_PAIRS = (("where2comm_lra", "where2comm_lr"), ("bm2cp_rca", "bm2cp_rc"))
# (radar variant, LiDAR-only variant): the paper's LiDAR-radar model above LiDAR-only in every weather (Table 3)
RADAR_PAIRS = (("where2comm_lra", "where2comm_l"),)
# (radar-camera variant, LiDAR-camera variant): RCA above LC in fog (Table 3)
RADAR_FOG_PAIRS = (("bm2cp_rca", "bm2cp_lc"),)
# (model, other): the first loses less in fog (relative) than the second
FOG_DROP_PAIRS = (("where2comm_lra", "where2comm_l"), ("where2comm_lra", "where2comm_lr"))
# (radar-only variant, LiDAR-only variant): the radar-only diagnostic, clear weather (opt-in variants)
RADAR_ONLY_PAIRS = (("where2comm_r", "where2comm_l"), ("where2comm_r_a", "where2comm_l"))
LADDER_ORDER = ("bm2cp_lc", "bm2cp_rc", "bm2cp_rc_a", "bm2cp_rc_vel_a", "bm2cp_rca")
RC_VARIANTS = ("bm2cp_rc", "bm2cp_rca")
LIDAR_VARIANTS = ("where2comm_l",)

# stats(variant, set) -> list of per-seed {scenario: result_stat} of the combined split, or None
StatsFn = Callable[[str, str], Optional[List[dict]]]


def compute_claims(stats: StatsFn, weathers: Sequence[str], label: Callable[[str], str] = str,
                   sweeps: Optional[Dict[str, Dict[str, Dict[float, List[dict]]]]] = None,
                   forward_ms: Optional[Callable[[str], Optional[List[float]]]] = None,
                   fog: str = "fog", n: int = B.DEFAULT_N, seed: int = B.DEFAULT_SEED,
                   level: float = B.DEFAULT_LEVEL) -> List[ClaimResult]:
    """Every claim that the run's variants and sets allow (the rest as ``not run``).

    ``stats(variant, set)`` gives the per-seed scenario stats of the combined split of ``set`` (a weather
    name, or ``"pooled"`` for every weather set together) or None; ``sweeps[kind][variant][value]`` the same
    for the Fig. 6 points; ``forward_ms(variant)`` the per-frame forward times. ``fog`` names the fog set.
    """
    kw = dict(iou=0.5, n=n, seed=seed, level=level)
    out: List[ClaimResult] = []

    def effect(a, b, kind):
        if a is None or b is None:
            return None
        return B.bootstrap_effect(a, b, kind, **kw)

    # --- fog: LiDAR falls, radar-camera holds
    if "clear" in weathers and fog in weathers:
        for v in LIDAR_VARIANTS:
            spec = ClaimSpec(f"{LIDAR_FOG.key}_{v}", LIDAR_FOG.text, LIDAR_FOG.direction, LIDAR_FOG.margin, LIDAR_FOG.unit)
            out.append(result_from_interval(spec, f"{label(v)}: {fog} vs clear, AP@0.5 C",
                                            effect(stats(v, "clear"), stats(v, fog), "rel")))
        for v in RC_VARIANTS:
            spec = ClaimSpec(f"{RC_FOG.key}_{v}", RC_FOG.text, RC_FOG.direction, RC_FOG.margin, RC_FOG.unit)
            out.append(result_from_interval(spec, f"{label(v)}: {fog} vs clear, AP@0.5 C",
                                            effect(stats(v, "clear"), stats(v, fog), "rel")))
    # --- attention variants >= plain per weather
    for att, plain in FUSION_PAIRS:
        for w in weathers:
            spec = ClaimSpec(f"{att}_vs_{plain}@{w}", f"{label(att)} >= {label(plain)}", ">", 0.0, "pts")
            out.append(result_from_interval(spec, f"{w}: {label(att)} - {label(plain)}, AP@0.5 C",
                                            effect(stats(plain, w), stats(att, w), "diff")))
    for rad, lid in RADAR_PAIRS:
        for w in weathers:
            spec = ClaimSpec(f"{rad}_vs_{lid}@{w}", f"{label(rad)} >= {label(lid)}", ">", 0.0, "pts")
            out.append(result_from_interval(spec, f"{w}: {label(rad)} - {label(lid)}, AP@0.5 C",
                                            effect(stats(lid, w), stats(rad, w), "diff")))
    if fog in weathers:
        for rad, lid in RADAR_FOG_PAIRS:
            spec = ClaimSpec(f"{RCA_FOG.key}@{fog}", f"{label(rad)} >= {label(lid)} in fog", ">", 0.0, "pts")
            out.append(result_from_interval(spec, f"{fog}: {label(rad)} - {label(lid)}, AP@0.5 C",
                                            effect(stats(lid, fog), stats(rad, fog), "diff")))
    if "clear" in weathers and fog in weathers:
        for a, b in FOG_DROP_PAIRS:
            spec = ClaimSpec(f"{FOG_DROP.key}_{a}_vs_{b}", f"{label(a)} loses less in fog than {label(b)}", ">",
                             0.0, "%")
            out.append(result_from_interval(spec, f"{label(a)} minus {label(b)}: {fog} / clear - 1, AP@0.5 C",
                                            fog_drop_difference(stats(a, "clear"), stats(a, fog), stats(b, "clear"),
                                                                stats(b, fog), **kw)))
    if "clear" in weathers:  # radar-only / LiDAR-only - 1 (opt-in variants: a row only when R ran)
        for rad, lid in RADAR_ONLY_PAIRS:
            a, b = stats(lid, "clear"), stats(rad, "clear")
            if b is not None:
                spec = ClaimSpec(f"{RADAR_ONLY.key}_{rad}", RADAR_ONLY.text, ">", RADAR_ONLY.margin, "%")
                out.append(result_from_interval(spec, f"clear: {label(rad)} / {label(lid)} - 1, AP@0.5 C",
                                                effect(a, b, "rel")))
    # --- Table 5 ladder, pooled
    for lo_v, hi_v in zip(LADDER_ORDER, LADDER_ORDER[1:]):
        out.append(result_from_interval(ClaimSpec(f"ladder_{hi_v}", LADDER.text, ">", 0.0, "pts"),
                                        f"pooled: {label(hi_v)} - {label(lo_v)}, AP@0.5 C",
                                        effect(stats(lo_v, "pooled"), stats(hi_v, "pooled"), "diff")))
    # --- robustness sweeps
    for kind, unit in (("pose", "deg/m"), ("latency", "ms")):
        for v, curve in ((sweeps or {}).get(kind) or {}).items():
            if not curve:
                continue
            vals = sorted(curve)
            base, worst = vals[0], vals[-1]
            spec = ClaimSpec(f"{kind}_{v}", f"{kind} robustness {ROBUST.text}", ">", ROBUST.margin, "%")
            out.append(result_from_interval(spec, f"{label(v)}: {worst:g} vs {base:g} {unit}, AP@0.5 C",
                                            effect(curve[base], curve[worst], "rel") if worst != base else None))
    # --- latency of the Doppler modules
    if forward_ms is not None:
        for att, plain in FUSION_PAIRS:
            a, b = forward_ms(plain), forward_ms(att)
            spec = ClaimSpec(f"doppler_cost_{att}", LATENCY.text, "<", LATENCY.margin, "%")
            r = B.bootstrap_mean_ratio(a, b, n=n, seed=seed, level=level) if a and b else None
            out.append(result_from_interval(spec, f"forward time {label(att)} / {label(plain)} - 1", r))
    return out


def fog_drop_difference(a_clear, a_fog, b_clear, b_fog, **kw) -> Optional[Dict[str, float]]:
    """(AP_fog / AP_clear - 1) of model a minus the same of model b, with its bootstrap interval (the four
    arms resampled together: the fog sets are weather copies of the clear scenarios, so the draw is paired);
    None when an arm is missing or a clear AP is 0."""
    arms = {"ac": a_clear, "af": a_fog, "bc": b_clear, "bf": b_fog}
    if any(v is None for v in arms.values()):
        return None

    def stat(x):
        if x["ac"] <= 0 or x["bc"] <= 0:
            return float("nan")
        return (x["af"] / x["ac"] - 1.0) - (x["bf"] / x["bc"] - 1.0)
    return B.bootstrap_statistic(arms, stat, **kw)


HEADER = ["Claim", "Measured", "Effect", "95 % interval", "Claimed", "Verdict"]


def claims_table(results: Sequence[ClaimResult], note: str = ""):
    """The claims as a :class:`opencood_radar.eval.tables.Table` (Markdown / CSV)."""
    ran = [r for r in results if r.verdict != NOT_RUN]
    skipped = [r for r in results if r.verdict == NOT_RUN]
    txt = note or ("verdict from the 95 % bootstrap interval of the effect (scenarios resampled, paired; seeds "
                   "resampled when several): holds = interval wholly on the claimed side of the margin, fails = "
                   "wholly on the other side, inconclusive = it contains the margin (or fewer than "
                   f"{B.MIN_SCENARIOS} scenarios)")
    if skipped:
        txt += "; not checkable in this run (variant or set not run): " + ", ".join(r.key for r in skipped)
    return Table("Claims of the paper, checked on this run", HEADER, [r.cells() for r in ran], txt)


def reproduction_claims(rep, zero_all, pooled_arms, sweep_arms, clear_all, weathers) -> List[ClaimResult]:
    """The claims of a :class:`~opencood_radar.paper.reproduction.Reproduction` run: its evaluation records
    (``zero_all[variant][weather]``, ``clear_all[variant]``, one per seed), pooled arms and sweep arms."""
    def stats(v, set_name):
        if v not in rep.plan.variants:
            return None
        if set_name == "pooled":
            return pooled_arms.get(v)
        recs = zero_all[v].get(set_name)
        return rep.arm(recs) if recs else None

    def fwd(v):
        if v not in clear_all:
            return None
        return [t for r in clear_all[v] for t in rep.stats(r).get("forward_ms", [])] or None

    fog = "fog" if "fog" in weathers else "fog_rain"
    # the robustness claim is about our models; the baselines' curves are in the sweep table and figure only
    ours = {k: {v: a for v, a in (d or {}).items() if v in PAPER_VARIANTS} for k, d in (sweep_arms or {}).items()}
    return compute_claims(stats, weathers, variant_label, sweeps=ours, forward_ms=fwd, fog=fog,
                          n=rep.plan.bootstrap or 0, seed=rep.plan.bootstrap_seed)
