"""The README's one-command demo (``opencood-radar demo``), built from the reproduction's cached steps.

On a fresh machine it simulates a small OPV2V-R-like dataset (sparse and dense scenarios), trains the tiny
LiDAR-only (``where2comm_l``) and LiDAR-radar (``where2comm_lra``) models on clear weather, makes clear and
fog copies of a held-out set with the LISA-style converter, evaluates both models zero-shot on them (S / D),
prints the table with 95 % bootstrap intervals (scenarios resampled), the claims table (what the paper claims
that these two models can check: LiDAR-only AP falls in fog, LRA >= LR is not checkable without LR, Doppler
latency) and writes the figures. Rerunning continues where it stopped. The numbers are whatever
this run measures on synthetic data with tiny CPU models; they are printed as measured.

The fog set uses the ``demo`` preset's ``fog_visibility`` (a MOR of 30 m) instead of the converter's default
moderate advection fog (about 80 m MOR): the tiny models see only x +-32 m, y +-16 m, where the default fog keeps almost
every LiDAR return; at 30 m the LISA model drops nearly all returns beyond ~20 m (docs/reproduce.md gives the
retention by range). The caption of the printed table states it.
"""
from __future__ import annotations

import time

from opencood_radar.eval import tables as T
from opencood_radar.paper.presets import PRESETS, default_fog_mor
from opencood_radar.paper.reproduction import Plan, Reproduction

DEMO_VARIANTS = ["where2comm_l", "where2comm_lra"]
DEMO_WEATHERS = ["clear", "fog"]


def demo_table(summary: dict, fog_visibility=None) -> T.Table:
    """Clear vs fog AP@0.5 (S / D / C) per model, and the fog - clear change of C; ``fog_visibility``
    (m, or None for the converter's default fog) goes into the caption."""
    rows = []
    cells = (summary.get("cells") or {}).get("zero_shot") or {}
    for v in DEMO_VARIANTS:
        zs = summary["zero_shot"].get(v, {})
        for w in DEMO_WEATHERS:
            sp = zs.get(w, {}).get("splits", {})
            cv = cells.get(v, {}).get(w, {})
            rows.append([T.label(v), T.WEATHER_LABELS[w]] +
                        [T.fmt_cell(cv[t]) if cv.get(t) else T.fmt_ap(sp.get(t, {}).get("ap_50"))
                         for t in ("S", "D", "C")])
        eff = (summary.get("fog_effect") or {}).get(v)
        if eff is not None:
            txt = f"{100.0 * eff['value']:+.2f}"
            if eff.get("lo") is not None and eff["lo"] == eff["lo"]:
                txt += f" [{100.0 * eff['lo']:+.2f}, {100.0 * eff['hi']:+.2f}]"
            rows.append([T.label(v), "Fog - Clear", "", "", txt])
        elif all(w in zs for w in DEMO_WEATHERS):
            d = zs["fog"]["splits"]["C"]["ap_50"] - zs["clear"]["splits"]["C"]["ap_50"]
            rows.append([T.label(v), "Fog - Clear", "", "", f"{100.0 * d:+.2f}"])
    mor = default_fog_mor()
    fog = (f"default moderate advection fog (~{mor:.0f} m visibility)" if fog_visibility is None else
           f"fog of {fog_visibility:g} m visibility (MOR), denser than the converter's default (~{mor:.0f} m) so that the "
           f"fog reaches into the tiny models' x +-32 m range (LiDAR retention by range: docs/reproduce.md)")
    return T.Table(f"Demo: zero-shot AP@0.5 (%) on the Adver-City-R-like clear and fog sets "
                          f"(fog: {fog_visibility:g} m visibility)" if fog_visibility is not None else
                          "Demo: zero-shot AP@0.5 (%) on the Adver-City-R-like clear and fog sets",
                          ["Model", "Weather", "S", "D", "C"], rows,
                          f"tiny CPU models trained on synthetic clear-weather data; {fog}; radar untouched by the "
                          f"weather (paper §4.1); measured, not tuned"
                          + (f"; {summary['interval_note']}; Fog - Clear: paired over the source scenarios"
                             if summary.get("interval_note") else ""))


def run_demo(out: str = "demo_out", epochs=None, seed: int = 0, device=None, progress: bool = True, seeds: int = 1,
             bootstrap: int = 1000, radar_profile: str = "carla") -> int:
    """Run (or continue) the demo under ``out`` and print its tables, figures and wall time."""
    t0 = time.time()
    plan = Plan(preset="demo", out=out, variants=list(DEMO_VARIANTS), weathers=list(DEMO_WEATHERS),
                seed=seed, device=device, epochs=epochs, sweeps=False, figures=True,
                progress=progress, seeds=seeds, bootstrap=bootstrap, radar_profile=radar_profile)
    summary = Reproduction(plan).run()
    t = demo_table(summary, PRESETS[plan.preset].fog_visibility)
    t.write(f"{out}/tables/demo")
    print(summary["tables"]["table1"].markdown())
    print(t.markdown())
    print(summary["tables"]["claims"].markdown())
    print("figures:", ", ".join(f for f in summary["files"] if f.endswith(".png")))
    print(f"demo wall time {time.time() - t0:.1f} s (steps run {len(summary['steps_ran'])}, "
          f"cached {len(summary['steps_cached'])})")
    return 0
