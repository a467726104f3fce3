"""``opencood-radar bench``: smoke runs of ``--quick`` (JSON keys exist, figures are positive numbers) and the
pure helpers (voxel-set comparison, overhead ratios, targets). No timing is asserted: the figures are printed."""
import json
import math
import numbers

import numpy as np
import pytest
import torch

from opencood_radar.bench.common import PAPER_RANGE, PAPER_VOXEL, overhead_ratios
from opencood_radar.bench.report import evaluate_targets
from opencood_radar.bench.voxeliser import _spconv_generator, compare_voxel_sets, make_cloud
from opencood_radar.tools import cli
from opencood_radar.bench.weather_reference import BENCH_CONDITIONS


def _positive(x) -> bool:
    return isinstance(x, numbers.Real) and not isinstance(x, bool) and math.isfinite(x) and x > 0


def _run(tmp_path, *extra):
    out = tmp_path / "bench.json"
    rc = cli.main(["bench", "--quick", "--json", str(out), *extra])
    return rc, json.loads(out.read_text())


def test_quick_voxeliser_and_weather_json(tmp_path, capsys):
    rc, res = _run(tmp_path, "--sections", "voxeliser", "weather", "--repeats", "1")
    assert rc == 0
    assert res["machine"]["nproc"] >= 1 and res["machine"]["torch"] == torch.__version__
    vox = res["voxeliser"]
    assert [r["n_points"] for r in vox["rows"]] == [10_000, 50_000, 120_000]
    for r in vox["rows"]:
        assert _positive(r["ours_ms"]) and r["voxels"] > 0
        if "spconv_ms" in r:  # only where spconv is installed
            # our voxeliser reproduces spconv's voxels exactly (docs/benchmarks.md): same coordinates and points
            assert _positive(r["ours/spconv"]) and r["coords_equal"] is True and r["points_equal"] is True, r
    assert _positive(vox["peak_rss_mb"]) and _positive(vox["section_seconds"])
    w = res["weather"]
    assert w["n_points"] == 100_000
    assert [r["condition"] for r in w["rows"]] == list(BENCH_CONDITIONS)
    assert all(_positive(r["points_per_s"]) and 0 < r["kept_points"] <= 100_000 for r in w["rows"])
    assert _positive(w["peak_rss_mb"])
    printed = capsys.readouterr().out
    assert "## voxeliser" in printed and "## weather" in printed and "## targets" in printed


@pytest.mark.slow
def test_quick_models_data_simulator_json(tmp_path):
    rc, res = _run(tmp_path, "--sections", "models", "data", "simulator", "--repeats", "1")
    assert rc == 0, {k: res[k].get("error") for k in ("models", "data", "simulator")}
    m = res["models"]
    timed = {r["variant"]: r for r in m["rows"] if "latency_ms" in r}
    assert "tiny/pp_lr" in timed and "tiny/pp_lr_a_vel_temp" in timed
    assert all(_positive(r["latency_ms"]) for r in timed.values())
    assert _positive(m["ratios"]["tiny: PP-LR+A+Vel+Temp/PP-LR"])
    # the per-part breakdown finds the radar VFE, the mask and the gates (LR has no gates, LRA has them)
    for pair in ("tiny: LRA/LR", "tiny: RCA/RC", "tiny: PP-LR+A+Vel+Temp/PP-LR"):
        parts = {r["part"]: r for r in m["breakdown"] if r["pair"] == pair}
        assert set(parts) == {"radar VFE", "Doppler mask", "gates", "rest", "total"}, pair
        assert parts["gates"]["baseline_ms"] == 0 and parts["gates"]["variant_ms"] > 0, parts["gates"]
        assert parts["radar VFE"]["baseline_ms"] > 0 and parts["Doppler mask"]["variant_ms"] > 0, pair
    d = res["data"]
    for k in ("getitem_samples_per_s", "wait_share", "loader_median_step_ms", "peak_rss_mb"):
        assert _positive(d[k]) or (k == "wait_share" and 0 <= d[k] < 1), k
    assert d["mean_cavs"] > 1
    s = res["simulator"]["rows"][0]
    assert _positive(s["frames_per_s"]) and _positive(s["cav_frames_per_s"])
    assert any(t["target"].startswith("data:") for t in res["targets"])


def _vox(coords, feats, nums):
    return {"voxel_coords": np.asarray(coords, np.int32), "voxel_features": np.asarray(feats, np.float32),
            "voxel_num_points": np.asarray(nums, np.int32)}


def test_compare_voxel_sets_finds_each_kind_of_difference():
    grid = (4, 4, 1)
    f = np.zeros((2, 2, 1))
    f[0, :2, 0] = [1, 2]
    f[1, 0, 0] = 3
    a = _vox([[0, 0, 0], [0, 1, 2]], f, [2, 1])
    assert compare_voxel_sets(a, a, grid) == {"coords_equal": True, "points_equal": True, "order_equal": True}
    # same voxels in another order, points swapped inside a voxel: sets equal, order not
    f2 = np.zeros((2, 2, 1))
    f2[0, 0, 0] = 3
    f2[1, :2, 0] = [2, 1]
    b = _vox([[0, 1, 2], [0, 0, 0]], f2, [1, 2])
    assert compare_voxel_sets(a, b, grid) == {"coords_equal": True, "points_equal": True, "order_equal": False}
    # one point differs
    f3 = f.copy()
    f3[1, 0, 0] = 4
    assert compare_voxel_sets(a, _vox(a["voxel_coords"], f3, [2, 1]), grid)["points_equal"] is False
    # a voxel moved
    assert compare_voxel_sets(a, _vox([[0, 0, 0], [0, 2, 1]], f, [2, 1]), grid)["coords_equal"] is False


def test_voxeliser_equals_itself_on_a_cloud_and_spconv_when_installed():
    from opencood_radar.ops.voxelize import grid_size_of, voxelize_torch

    pts = torch.from_numpy(make_cloud(3000, "lidar", seed=1))
    out = voxelize_torch(pts, PAPER_VOXEL, PAPER_RANGE, 4, 500)
    grid = grid_size_of(PAPER_RANGE, PAPER_VOXEL)
    ref = {k: v.numpy() for k, v in out.items()}
    assert all(compare_voxel_sets(out, ref, grid).values())
    gen = _spconv_generator(PAPER_VOXEL, PAPER_RANGE, 4, 4, 500, "cpu")
    if gen is None:
        pytest.skip("spconv not installed: the ours-vs-spconv comparison runs in the bench only")
    f, c, n = gen(pts)
    sp = {"voxel_features": f.numpy(), "voxel_coords": c.numpy(), "voxel_num_points": n.numpy()}
    assert compare_voxel_sets(out, sp, grid)["points_equal"]


def test_overhead_ratios_and_targets():
    lat = {"tiny/where2comm_lra": 11.0, "tiny/where2comm_lr": 10.0, "tiny/pp_lr": 4.0,
           "tiny/pp_lr_a_vel_temp": 6.0, "opv2v_r/bm2cp_rca": 9.0}  # no opv2v_r/bm2cp_rc: no ratio
    r = overhead_ratios(lat)
    assert r == pytest.approx({"tiny: LRA/LR": 1.1, "tiny: PP-LR+A+Vel+Temp/PP-LR": 1.5})
    t = evaluate_targets({"models": {"ratios": r}, "data": {"wait_share": 0.3, "getitem_cold_samples_per_s": 12.0},
                                "voxeliser": {"max_ratio": 0.9, "max_ratio_at": "lidar 250000",
                                              "all_voxel_sets_equal": True}})
    assert [x["target"].split(":")[0] for x in t] == ["voxeliser", "models", "models", "data", "data"]
    # LRA/LR 1.1 is over the 1.05 target; cold getitem 12/s meets 12/s; wait share 0.3 misses 0.1
    assert [x["met"] for x in t] == [True, False, False, True, False], t
    # the carla-density figure and the realistic one beside it, each with met / not met; wait 0.09 meets 0.1
    t = evaluate_targets({"data": {"wait_share": 0.09, "getitem_cold_samples_per_s": 11.9, "radar_profile": "carla",
                                   "getitem_cold_realistic_samples_per_s": 14.0}})
    assert [(("carla" in x["target"]) or ("realistic" in x["target"]), x["met"]) for x in t] == \
        [(True, False), (True, True), (False, True)], t
    # the loader through its workers: one row per route, the worker count named
    t = evaluate_targets({"data": {"loader_cold_dataset_samples_per_s": 9.0, "loader_cold_device_samples_per_s": 12.5,
                                   "loader_cold_workers": 2}})
    assert [(("2 workers on 2 cores" in x["target"]), x["met"]) for x in t] == [(True, False), (True, True)], t
    # unequal voxel sets fail the voxeliser target whatever the time
    t = evaluate_targets({"voxeliser": {"max_ratio": 0.5, "all_voxel_sets_equal": False}})
    assert t[0]["met"] is False


def test_bad_arguments_fail_clearly(capsys):
    assert cli.main(["bench", "--quick", "--groups", "no_such_group"]) == 2
    assert "no_such_group" in capsys.readouterr().err
    assert cli.main(["bench", "--quick", "--repeats", "0"]) == 2
    assert cli.main(["bench", "--quick", "--variants", "opv2v_r/no_such_variant"]) == 2
    assert "no_such_variant" in capsys.readouterr().err
    from opencood_radar.bench.common import variant_files
    assert sorted(variant_files(variants=["opv2v_r/where2comm_lra", "tiny/pp_lr"])) == ["opv2v_r/where2comm_lra",
                                                                                         "tiny/pp_lr"]


def test_official_section_needs_a_checkout(tmp_path):
    """Without --official_repo the section is skipped with the reason; a folder that is no V2X-R checkout is a
    ValueError naming the missing file; the target row reads the step ratio."""
    from opencood_radar.bench.official import build_official, section_official
    r = section_official(quick=True, repeats=1)
    assert "--official_repo" in r["skipped"] and r["rows"] == []
    with pytest.raises(ValueError, match=r"point_pillar_where2comm\.py not found.*ylwhxht/V2X-R"):
        build_official(str(tmp_path))
    t = evaluate_targets({"official": {"step_ratio_wall": 0.85, "step_ratio_cpu": 0.86, "cavs": 3}})
    assert t[0]["met"] is True and "0.9x" in t[0]["target"]
    assert evaluate_targets({"official": {"step_ratio_wall": 0.95, "step_ratio_cpu": 0.9}})[0]["met"] is False
    assert evaluate_targets({"official": r})[0]["met"] == "not measured"


def test_official_configuration_is_the_official_geometry():
    """The configuration timed next to the official model: V2X-R's range, voxel, backbone and feature stride."""
    from opencood_radar.bench.official import where2comm_v2xr_hypes
    h = where2comm_v2xr_hypes()
    a = h["model"]["args"]
    assert h["preprocess"]["cav_lidar_range"] == [-140.8, -38.4, -3.0, 140.8, 38.4, 1.0]
    assert a["base_bev_backbone"]["layer_nums"] == [3, 5, 8] and a["base_bev_backbone"]["resnet"] is False
    assert h["postprocess"]["anchor_args"]["W"] == 704 // 4 and h["postprocess"]["anchor_args"]["H"] == 192 // 4
