"""Protocol: table writers on hand-made results, S/D/C split views, result-stat merging, wild overrides."""
import csv
import io
import os

import pytest
import yaml

from opencood_radar.eval import metrics, overrides, splits, tables


def _scen(root, name, density):
    d = root / name
    d.mkdir(parents=True)
    if density is not None:
        (d / "data_protocol.yaml").write_text(yaml.safe_dump({"density": density, "frames": 3}))


def test_table1_markdown_and_csv(tmp_path):
    res = {"where2comm_l": {"ap_30": 0.871, "ap_50": 0.86, "ap_70": 0.735},
           "where2comm_lra": {"ap_30": 0.91, "ap_50": 0.9, "ap_70": 0.75}}
    t = tables.table1(res, ["where2comm_l", "where2comm_lr", "where2comm_lra"])
    md = t.markdown()
    assert "| Where2comm (LiDAR) | 87.10 | 86.00 | 73.50 |" in md
    assert "| Where2comm-LR | n/a | n/a | n/a |" in md
    paths = t.write(str(tmp_path / "table1"))
    assert [os.path.basename(p) for p in paths] == ["table1.md", "table1.csv"]
    rows = list(csv.reader(io.StringIO((tmp_path / "table1.csv").read_text())))
    assert rows[0] == ["Model Variant", "AP@0.3", "AP@0.5", "AP@0.7"]
    assert rows[3] == ["Where2comm-LRA", "91.00", "90.00", "75.00"]


def test_table3_cells_are_sparse_slash_dense():
    res = {"bm2cp_rca": {"fog": {"S": 0.6512, "D": 0.5337}, "clear": {"S": 0.6481}}}
    t = tables.table3(res, ["bm2cp_rca"], ["clear", "fog"])
    assert t.header == ["Weather", "BM2CP-RCA S/D"]
    assert t.rows == [["Clear", "64.81 / n/a"], ["Fog", "65.12 / 53.37"]]


def test_table4_5_6():
    t4 = tables.table4({"where2comm_lra": {"ap_50": 0.647, "ap_70": 0.5112, "latency_ms": 58.04}}, ["where2comm_lra"])
    assert t4.rows == [["Where2comm-LRA", "LiDAR-radar", "64.70", "51.12", "58.0"]]
    t5 = tables.table5({"bm2cp_lc": 0.4886, "bm2cp_rc_a": 0.528, "bm2cp_rca": 0.5536})
    assert [r[0] for r in t5.rows] == ["LC (LiDAR-camera baseline)", "RC (radar-camera)", "RC + A", "RC + Vel + A",
                                       "RCA (Full Model)"]
    assert t5.rows[2] == ["RC + A", "", "x", "", "52.80"] and t5.rows[4][1:] == ["x", "x", "x", "55.36"]
    assert t5.rows[1][-1] == "n/a"
    t6 = tables.table6({"pp_l": {"clear": 0.177, "foggy": 0.2582, "latency_ms": 14.0}}, [("pp_l", "PP-L (LiDAR-only)")])
    assert t6.rows == [["PP-L (LiDAR-only)", "17.70", "25.82", "14.0"]]


def test_table_rejects_ragged_rows():
    with pytest.raises(ValueError, match="row"):
        tables.Table("x", ["a", "b"], [["1"]])


def test_density_views_split_sparse_and_dense(tmp_path):
    split = tmp_path / "test"
    _scen(split, "a", "sparse")
    _scen(split, "b", "dense")
    _scen(split, "c", "dense")
    assert splits.scenario_densities(str(split)) == {"a": "sparse", "b": "dense", "c": "dense"}
    views = splits.make_density_views(str(split), str(tmp_path / "views"))
    assert sorted(os.listdir(views["S"])) == ["a"] and sorted(os.listdir(views["D"])) == ["b", "c"]
    assert os.path.realpath(os.path.join(views["D"], "b")) == os.path.realpath(split / "b")


def test_untagged_or_uniform_split_has_no_views(tmp_path):
    _scen(tmp_path / "u", "a", None)
    _scen(tmp_path / "u", "b", "dense")
    assert splits.make_density_views(str(tmp_path / "u"), str(tmp_path / "v1")) == {}
    _scen(tmp_path / "s", "a", "sparse")
    assert splits.make_density_views(str(tmp_path / "s"), str(tmp_path / "v2")) == {}
    assert splits.single_density(str(tmp_path / "s")) == "S" and splits.single_density(str(tmp_path / "u")) is None


def test_bad_density_tag_is_named(tmp_path):
    _scen(tmp_path / "x", "a", "medium")
    with pytest.raises(ValueError, match=r"data_protocol.yaml: density: unknown density 'medium'; expected 'sparse' or 'dense'"):
        splits.scenario_densities(str(tmp_path / "x"))


def test_merge_result_stats_concatenates_frames():
    from opencood_radar.eval import ap

    a, b = ap.new_result_stat(), ap.new_result_stat()
    a[0.5].update(tp=[1, 0], fp=[0, 1], score=[0.9, 0.8], gt=3)
    b[0.5].update(tp=[1], fp=[0], score=[0.7], gt=1)
    m = metrics.merge_result_stats(a, b)
    assert m[0.5] == {"tp": [1, 0, 1], "fp": [0, 1, 0], "gt": 4, "score": [0.9, 0.8, 0.7]}
    assert a[0.5]["tp"] == [1, 0]  # inputs untouched
    # AP of the merge = AP of one stat holding the same frames in that order
    ref = ap.new_result_stat()
    ref[0.5].update(tp=[1, 0, 1], fp=[0, 1, 0], score=[0.9, 0.8, 0.7], gt=4)
    assert metrics.final_aps(m)["ap_50"] == pytest.approx(metrics.final_aps(ref)["ap_50"])


def test_parse_and_apply_wild():
    w = overrides.parse_wild(["xyz_std=0.2", "async=true", "async_mode=sim"])
    assert w == {"xyz_std": 0.2, "async": True, "async_mode": "sim"}
    with pytest.raises(ValueError, match="unknown wild_setting key 'xyz'.*xyz_std"):
        overrides.parse_wild(["xyz=1"])
    with pytest.raises(ValueError, match="key=value"):
        overrides.parse_wild(["xyz_std"])
    h = {"wild_setting": {"seed": 20, "xyz_std": 0.0}}
    h2 = overrides.apply_wild(h, w)
    assert h2["wild_setting"] == {"seed": 20, "xyz_std": 0.2, "async": True, "async_mode": "sim"}
    assert h["wild_setting"]["xyz_std"] == 0.0
    assert overrides.pose_error_setting(0.4) == {"loc_err": True, "xyz_std": 0.4, "ryp_std": 0.4}
    assert overrides.latency_setting(200) == {"async": True, "async_mode": "sim", "async_overhead": 200.0}


def test_forward_timer_skips_warmup():
    from opencood_radar.eval.latency import ForwardTimer

    t = ForwardTimer(warmup=2)
    for ms in (100.0, 50.0, 10.0, 20.0):
        t.add(ms)
    assert t.mean_ms == 15.0
    t2 = ForwardTimer(warmup=2)
    t2.add(8.0)
    assert t2.mean_ms == 8.0  # too few calls: all of them count
    import math
    assert math.isnan(ForwardTimer().mean_ms)


def test_densities_from_adver_city_labels_and_split_map(tmp_path):
    split = tmp_path / "test"
    for name in ("unj_cd_s", "ui_fd_d", "scene_x"):
        (split / name).mkdir(parents=True)
    assert splits.scenario_densities(str(split)) == {"scene_x": None, "ui_fd_d": "dense", "unj_cd_s": "sparse"}
    assert splits.make_density_views(str(split), str(tmp_path / "v")) == {}  # scene_x has no known density
    smap = tmp_path / "map.yaml"
    smap.write_text(yaml.safe_dump({"scene_x": {"density": "sparse", "weather": "fog"}}))
    views = splits.make_density_views(str(split), str(tmp_path / "v2"), str(smap))
    assert sorted(os.listdir(views["S"])) == ["scene_x", "unj_cd_s"] and os.listdir(views["D"]) == ["ui_fd_d"]
    rows = {r["scenario"]: r for r in splits.scenario_rows(str(split), str(smap))}
    assert rows["scene_x"]["weather"] == "fog" and rows["scene_x"]["density_source"] == "split_map"
    assert rows["ui_fd_d"]["weather"] == "fog" and rows["ui_fd_d"]["weather_source"] == "label"


def test_interval_cells_in_markdown_and_csv():
    cell = {"value": 0.871, "lo": 0.80, "hi": 0.90, "n": 100, "n_scenarios": 12}
    seeds = {"value": 0.5, "lo": 0.4, "hi": 0.62, "std": 0.031, "n_seeds": 3, "n": 100, "n_scenarios": 12}
    few = {"value": 0.5, "lo": 0.5, "hi": 0.5, "n": 100, "n_scenarios": 2}
    t = tables.table1({"where2comm_l": {"ap_30": cell, "ap_50": seeds, "ap_70": few}}, ["where2comm_l"])
    assert t.rows[0] == ["Where2comm (LiDAR)", "87.10 [80.00, 90.00]", "50.00 +- 3.10 [40.00, 62.00]",
                         "50.00 [2 scenarios: no interval]"]
    rows = list(csv.reader(io.StringIO(t.csv())))
    assert rows[1][1] == "87.10 [80.00, 90.00]"
    assert tables.fmt_cell({"value": float("nan")}) == "n/a" and tables.fmt_cell(None) == "n/a"
    r = tables.table_ranges({"where2comm_l": {"fog": {"0-10": cell}}}, ["where2comm_l"], ["fog"], ["0-10", "10-20"])
    assert r.rows == [["Where2comm (LiDAR)", "Fog", "87.10 [80.00, 90.00]", "n/a"]]
