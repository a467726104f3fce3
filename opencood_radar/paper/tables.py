"""The reproduction's tables: Tables 1, 3 (and by range), 4, 5, the per-seed table, the Fig. 6 sweep table and
their notes (how intervals were computed, the weather routes, scenarios without a known density).

The table layouts themselves (:class:`~opencood_radar.eval.tables.Table`, ``table1`` ... ``table6``) live in
:mod:`opencood_radar.eval.tables`; this module fills them with a run's cells and writes the notes.
"""
from __future__ import annotations

from typing import Dict, List, Tuple

from opencood_radar.eval import tables as T
from opencood_radar.eval.splits import scenario_densities
from opencood_radar.paper.presets import SWEEP_SET
from opencood_radar.paper.variants import (ALL_VARIANTS, MDD_TRAIN_WEATHER, PAPER_VARIANTS, RADAR_ONLY_VARIANTS,
                                           module_flags, needs_reference)


class TableNotes:
    """Notes and the per-seed table of :class:`~opencood_radar.paper.reproduction.Reproduction` (a mixin)."""

    def preset_note(self) -> str:
        """The preset's note, with the ``--epochs`` override when one replaced the preset's epochs."""
        note = self.preset.note
        if self.plan.epochs and self.plan.epochs != self.preset.epochs:
            was = f"the preset's {self.preset.epochs}" if self.preset.epochs else "the YAMLs' own"
            note += f"; trained {self.plan.epochs} epochs (--epochs, instead of {was})"
        return note

    def interval_note(self) -> str:
        n = self.plan.bootstrap
        seeds = f"{len(self.seeds)} training seeds ({', '.join(map(str, self.seeds))})"
        if not n:
            return f"no intervals (--bootstrap 0); {seeds}"
        txt = (f"AP [95 % interval]: percentile bootstrap, {n} replicates resampling scenarios (seed "
               f"{self.plan.bootstrap_seed})")
        if len(self.seeds) > 1:
            txt += f"; mean +- std over {seeds}, the interval pools scenarios and seeds"
        else:
            txt += f"; one training seed ({self.seeds[0]}), so training-seed variation is not in the interval"
        return txt

    def density_note(self, wsets: Dict[str, str]) -> str:
        """Scenarios of the weather sets without a known density (listed, never silently dropped)."""
        unknown = set()
        for w, d in wsets.items():
            for scen, dens in scenario_densities(d, self.plan.split_map).items():
                if dens is None:
                    unknown.add(scen)
        if not unknown:
            return ""
        names = sorted(unknown)
        return (f"; {len(names)} scenario(s) without a known density (in C only, not in S or D): "
                f"{', '.join(names[:12])}{' ...' if len(names) > 12 else ''}")

    def route_note(self) -> str:
        return "; ".join(self.routes)

    def seeds_table(self, clear_all, zero_all, weathers) -> T.Table:
        """Per seed AP@0.5 (combined split) on the clear test split and every weather set."""
        import numpy as np

        rows = []
        for v in self.plan.variants:
            sets = [("clear test", clear_all[v])] + [(T.WEATHER_LABELS.get(w, w), zero_all[v][w]) for w in weathers]
            for name, recs in sets:
                per = [float(r["ap_50"]) for r in recs]
                rows.append([T.label(v), name] + [T.fmt_ap(x) for x in per] +
                            [f"{100 * np.mean(per):.2f} +- {100 * np.std(per, ddof=1):.2f}"])
        return T.Table("Seeds: AP@0.5 (%, combined split) of every training seed",
                       ["Model", "Set"] + [f"seed {s}" for s in self.seeds] + ["mean +- std"], rows,
                       "std: sample standard deviation over the seeds")


def sweep_table(rep, sweep: dict) -> T.Table:
    """The Fig. 6 data: AP@0.5 per model, sweep and setting."""
    rows = []
    for kind, unit in (("pose", "deg/m"), ("latency", "ms")):
        for v, curve in sweep.get(kind, {}).items():
            for val in sorted(curve):
                rows.append([T.label(v), kind, f"{val:g} {unit}", T.fmt_cell(curve[val])])
    return T.Table(f"Fig. 6 data: AP@0.5 (%) on the {SWEEP_SET} set (combined split)",
                   ["Model", "sweep", "setting", "AP@0.5"], rows,
                   rep.preset_note() + "; " + rep.interval_note())


def paper_tables(rep, wsets: Dict[str, str], weathers: List[str], cells: dict) -> Tuple[Dict[str, T.Table], dict]:
    """Tables 1, 3, 3 by range, 4 and 5 of a run from its interval ``cells`` (``t1``, ``zero_shot``, ``pooled``,
    ``ranges``, ``bands``); also returns the Table 3 cells (``{variant: {weather: {S|D: cell}}}``)."""
    p = rep.plan
    # the paper's rows, then the opt-in radar-only Where2comm rows (the radar-only diagnostic) when they ran
    paper_vars = [v for v in PAPER_VARIANTS + RADAR_ONLY_VARIANTS if v in p.variants]
    t4_vars = paper_vars + [v for v in p.variants if v not in ALL_VARIANTS and v not in paper_vars]  # + baselines
    note1 = rep.preset_note() + (" (synthetic stand-in data)" if not p.data_dir else "")
    note1 += "; " + rep.interval_note()
    note = note1 + ("; " + rep.weather_note() if rep.weather_note() else "") + \
        ("; " + rep.route_note() if rep.route_note() else "")
    t1 = T.table1({v: cells["t1"][v] for v in paper_vars}, paper_vars, note1)
    zs_cells, pooled = cells["zero_shot"], cells["pooled"]
    t3_res = {v: {w: {t: zs_cells[v][w][t] for t in ("S", "D")} for w in weathers} for v in paper_vars}
    t3 = T.table3(t3_res, paper_vars, weathers, note + rep.density_note(wsets))
    t3r = T.table_ranges(cells["ranges"], list(p.variants), weathers, cells["bands"], note)
    mdd_note = ""
    if any(needs_reference(rep.hypes[v]) for v in t4_vars):
        mdd_note = (f"; AttFuse w/MDD is not zero-shot: trained on a {MDD_TRAIN_WEATHER} copy of the training "
                    "split with the clear split as its reference LiDAR (its denoising target)")
    if any(v in T.SPEC_FROM_ABSTRACT for v in t4_vars):
        mdd_note += ("; * built from its paper's abstract (the method section was not available to us): "
                     "a reading of SlimComm, not its code (docs/models.md)")
    t4 = T.table4(pooled, t4_vars, note + "; pooled = every weather set's S and D frames together; "
                                          "latency = mean model forward on this machine" + mdd_note)
    t5_res = {v: pooled[v]["ap_50"] for v in p.variants}
    flags = {v: module_flags(rep.hypes[v]) for v in p.variants}
    t5 = T.table5(t5_res, note + "; Vel / A / Temp marks of the rows trained here are read from their "
                  "configs (velocity MLP, attention section, radar.history_frames > 0)", flags=flags)
    return {"table1": t1, "table3": t3, "table3_ranges": t3r, "table4": t4, "table5": t5}, t3_res
