"""One AP unit where a person reads (per cent with %), fractions in files with the unit named, one rule for
intervals with few scenarios in every printer, and plain YAML (no anchors) in the files we write."""
import yaml

from opencood_radar.eval import metrics, record
from opencood_radar.eval.evaluate import summary_lines
from opencood_radar.eval.tables import fmt_cell, fmt_pct_ci, table1
from opencood_radar.utils.safe_yaml import dump_yaml


def _scenario(tp_scores, fp_scores, gt):
    from opencood_radar.eval.ap import new_result_stat

    st = new_result_stat()
    for thr in metrics.IOU_THRESHOLDS:
        st[thr]["tp"] += [1] * len(tp_scores) + [0] * len(fp_scores)
        st[thr]["fp"] += [0] * len(tp_scores) + [1] * len(fp_scores)
        st[thr]["score"] += list(tp_scores) + list(fp_scores)
        st[thr]["gt"] += gt
    return st


def _result(n_scen):
    scen = {f"s{i}": _scenario([0.9, 0.8 - 0.1 * i], [0.5], 4) for i in range(n_scen)}
    merged = metrics.merge_result_stats(*scen.values())
    split = dict(metrics.final_aps(merged), frames=2 * n_scen)
    return {"splits": {"C": dict(split)}, "comm_rate": 0.25, "latency_ms": 3.0, "frames": 2 * n_scen,
            "scenario_stats": {"C": scen}, "resample_unit": "scenario"}


def test_one_scenario_gets_no_interval_in_file_terminal_and_table():
    rec = record.eval_record(_result(1), bootstrap=100, bootstrap_seed=0)
    assert rec["ap_50_ci"] == [None, None] and rec["splits"]["C"]["ap_50_ci"] == [None, None]
    assert rec["ci_note"] == "1 scenario: no interval"
    line = summary_lines(rec, "eval.yaml")[0]
    ap = 100 * rec["ap_30"]
    assert f"AP@0.3 {ap:.2f} % [1 scenario: no interval]" in line, line
    assert f"[{ap:.2f}, {ap:.2f}]" not in line
    cell = fmt_cell({"value": rec["ap_50"], "lo": 0.1, "hi": 0.2, "n": 100, "n_scenarios": 1})
    assert cell == f"{100 * rec['ap_50']:.2f} [1 scenario: no interval]"


def test_three_scenarios_get_an_interval_with_the_percent_sign():
    rec = record.eval_record(_result(3), bootstrap=200, bootstrap_seed=0)
    lo, hi = rec["ap_50_ci"]
    assert lo is not None and lo <= rec["ap_50"] <= hi and "ci_note" not in rec
    line = summary_lines(rec, "eval.yaml")[0]
    assert f"AP@0.5 {100 * rec['ap_50']:.2f} % [{100 * lo:.2f}, {100 * hi:.2f}]" in line, line
    assert fmt_pct_ci(None) == "n/a" and fmt_pct_ci(0.5) == "50.00 %"


def test_eval_yaml_names_its_units_and_has_no_anchors(tmp_path):
    rec = record.eval_record(_result(3), bootstrap=50, bootstrap_seed=0)
    assert rec["units"]["ap"].startswith("fraction") and 0.0 <= rec["ap_50"] <= 1.0
    rec["splits"]["S"] = rec["splits"]["C"]  # the same object twice: PyYAML's safe_dump would write &id001
    p = tmp_path / "eval.yaml"
    record.write_eval_yaml(str(p), rec)
    text = p.read_text()
    assert "&id" not in text and "*id" not in text
    assert yaml.safe_load(text)["splits"]["S"] == rec["splits"]["C"]
    assert "&id" in yaml.safe_dump({"a": rec["units"], "b": rec["units"]})  # (what the plain dumper avoids)
    assert "&id" not in dump_yaml({"a": rec["units"], "b": rec["units"]})


def test_tables_say_the_unit():
    t = table1({"where2comm_l": {"ap_30": 0.5, "ap_50": 0.25, "ap_70": 0.125}}, ["where2comm_l"])
    md = t.markdown()
    assert "AP in %" in md and "| 50.00 | 25.00 | 12.50 |" in md
