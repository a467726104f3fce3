"""reproduce: step cache, ablation derivation, and (slow) the tiny preset end to end; a real tiny model learns."""
import json
import os

import pytest

from opencood_radar.paper.datasets import convert_weather
from opencood_radar.paper.presets import PRESETS, REPO, default_fog_mor
from opencood_radar.paper.reproduction import Plan, Reproduction
from opencood_radar.paper.steps import Steps
from opencood_radar.config.validate import set_dotted
from opencood_radar.paper.variants import baseline_variants, default_variants, module_flags, variant_hypes

TINY = os.path.join(REPO, "hypes_yaml", "tiny")


def test_steps_cache_reruns_only_on_changed_config(tmp_path):
    calls = []
    steps = Steps(str(tmp_path), log=lambda *_: None)
    fn = lambda d, fresh: calls.append(fresh) or {"n": len(calls)}  # noqa: E731
    assert steps.run("a", {"x": 1}, fn) == {"n": 1}
    assert steps.run("a", {"x": 1}, fn) == {"n": 1} and calls == [True]
    assert steps.cached == ["a"]
    assert steps.run("a", {"x": 2}, fn) == {"n": 2} and calls == [True, True]
    with open(tmp_path / "steps" / "a" / "done.json") as fh:
        assert json.load(fh)["config"] == {"x": 2}


def test_interrupted_step_resumes_same_config(tmp_path):
    steps = Steps(str(tmp_path), log=lambda *_: None)

    def boom(d, fresh):
        open(os.path.join(d, "partial"), "w").close()
        raise RuntimeError("interrupted")

    with pytest.raises(RuntimeError):
        steps.run("t", {"k": 1}, boom)
    seen = []
    steps.run("t", {"k": 1}, lambda d, fresh: seen.append((fresh, os.path.exists(os.path.join(d, "partial")))) or 1)
    assert seen == [(False, True)]  # same config: the partial output is kept for resuming
    seen.clear()
    with pytest.raises(RuntimeError):
        steps.run("u", {"k": 1}, boom)
    steps.run("u", {"k": 2}, lambda d, fresh: seen.append((fresh, os.path.exists(os.path.join(d, "partial")))) or 1)
    assert seen == [(True, False)]  # other config: wiped


def test_ablation_variants_shipped_or_derived_from_rca(tmp_path):
    import shutil

    for hdir in (TINY, str(tmp_path)):
        if hdir != TINY:  # a folder that ships only the full model: the rows are derived by key overrides
            shutil.copy(os.path.join(TINY, "bm2cp_rca.yaml"), tmp_path / "bm2cp_rca.yaml")
        rca = variant_hypes("bm2cp_rca", hdir)
        a = variant_hypes("bm2cp_rc_a", hdir)
        va = variant_hypes("bm2cp_rc_vel_a", hdir)
        assert module_flags(rca) == (True, True, True)
        assert module_flags(va) == (True, True, False)
        assert module_flags(a) == (False, True, False)
        assert a["radar"]["history_frames"] == 0 and a["name"].endswith("bm2cp_rc_a")
        vfe = a["model"]["args"]["pc_params"]["pillar_vfe"]
        assert vfe["use_velocity_mlp"] is False and vfe["use_velocity"] is False and vfe["use_time_lag"] is False
        assert va["model"]["args"]["pc_params"]["pillar_vfe"]["use_velocity_mlp"] is True
    assert a["name"].endswith("__bm2cp_rc_a")  # the derived one says so
    assert module_flags(variant_hypes("where2comm_l", TINY)) == (False, False, False)


def test_table4_baselines_are_variants_when_their_yaml_ships(tmp_path):
    shipped = baseline_variants(TINY)
    assert "where2comm_l_attfuse" in shipped and "where2comm_lr_fcooper" in shipped
    assert set(shipped) <= set(default_variants("tiny"))
    rep = Reproduction(Plan(preset="tiny", out=str(tmp_path), variants=["where2comm_lr_attfuse"]))
    assert rep.hypes["where2comm_lr_attfuse"]["name"].endswith("attfuse")
    from opencood_radar.eval.tables import label

    assert label("where2comm_lr_attfuse") == "AttFuse (LiDAR-radar)"


def test_bad_seeds_bootstrap_and_split_map_are_refused(tmp_path):
    with pytest.raises(ValueError, match="--seeds"):
        Reproduction(Plan(preset="tiny", out=str(tmp_path), variants=["where2comm_l"], seeds=0))
    with pytest.raises(ValueError, match="--bootstrap"):
        Reproduction(Plan(preset="tiny", out=str(tmp_path), variants=["where2comm_l"], bootstrap=-1))
    bad = tmp_path / "map.yaml"
    bad.write_text("scene_a: {density: medium}\n")
    with pytest.raises(ValueError, match="map.yaml: scene_a.density"):
        Reproduction(Plan(preset="tiny", out=str(tmp_path), variants=["where2comm_l"], split_map=str(bad)))
    with pytest.raises(ValueError, match="range bins"):
        Reproduction(Plan(preset="tiny", out=str(tmp_path), variants=["where2comm_l"], range_edges=[0, 10, 5]))


def test_set_dotted_names_missing_key():
    with pytest.raises(KeyError, match="model.argz: key not found"):
        set_dotted({"model": {"args": {}}}, "model.argz.x", 1, "f.yaml")


def test_bad_variant_is_listed(tmp_path):
    with pytest.raises(ValueError, match="unknown \\['where2comm_x'\\].*where2comm_lra"):
        Reproduction(Plan(preset="tiny", out=str(tmp_path), variants=["where2comm_x"]))
    with pytest.raises(ValueError, match="needs|give --data_dir"):
        Reproduction(Plan(preset="paper", out=str(tmp_path), variants=["where2comm_l"]))


@pytest.mark.slow
def test_reproduce_tiny_writes_every_table_and_figure(tmp_path, capsys):
    from opencood_radar.tools.cli import main

    argv = ["reproduce", "--preset", "tiny", "--out", str(tmp_path), "--device", "cpu", "--no_progress",
            "--variants", "where2comm_l", "where2comm_lra", "bm2cp_rc_a", "where2comm_lr_attfuse",
            "--weathers", "clear", "fog", "fog_rain", "--bootstrap", "100"]
    assert main(argv) == 0
    for t in ("table1", "table3", "table3_ranges", "table4", "table5", "fig6_sweeps", "claims"):
        for ext in ("md", "csv"):
            assert os.path.getsize(tmp_path / "tables" / f"{t}.{ext}") > 0
    for f in ("fig1_lidar_radar_fog", "fig3_radar_history", "fig5_doppler_attention", "fig6_robustness"):
        with open(tmp_path / "figures" / f"{f}.png", "rb") as fh:
            assert fh.read(8) == b"\x89PNG\r\n\x1a\n"
    t5 = (tmp_path / "tables" / "table5.md").read_text()
    assert "| RC + A |  | x |  | n/a |" not in t5  # trained here, so a number
    t4 = (tmp_path / "tables" / "table4.md").read_text()
    row = next(line for line in t4.splitlines() if line.startswith("| AttFuse (LiDAR-radar) | LiDAR-radar |"))
    assert "n/a" not in row.split("|")[3] and "[" in row  # a registered-fuser baseline, with its interval
    claims = (tmp_path / "tables" / "claims.md").read_text()
    assert "| LiDAR-only AP falls in fog |" in claims and "pose robustness" in claims
    out = capsys.readouterr().out
    assert "Table 3" in out
    # a training is keyed by the model's code revision too (BM2CP: 2), so older model code is not reused
    cfg = {v: json.load(open(tmp_path / "steps" / f"train_{v}" / "done.json"))["config"]
           for v in ("bm2cp_rc_a", "where2comm_l")}
    assert cfg["bm2cp_rc_a"]["model_code_revision"] == 2 and "model_code_revision" not in cfg["where2comm_l"]
    # a rerun finds every step cached
    assert main(argv) == 0
    assert "steps run 0," in capsys.readouterr().out


@pytest.mark.slow
def test_cli_train_then_inference_reports_the_protocol_numbers(tiny_opv2v, tmp_path, capsys):
    """CLI train (10 epochs on the 4 tiny train frames), CLI inference on the test split: eval.yaml holds exactly
    the APs and intervals that the protocol computes for that checkpoint (a CLI that loads another epoch, reads
    another split or drops boxes fails), with the scenario-bootstrap settings. Whether the detector learns is
    checked by ``test_tiny_where2comm_overfits_one_scenario`` (10 epochs on 4 frames is too short to say:
    AP@0.3 on the training frames came out 0.9 on one machine and 0.01 on another)."""
    import torch
    import yaml

    from opencood_radar.eval.record import eval_record
    from opencood_radar.eval.runner import evaluate_split
    from opencood_radar.tools.cli import main
    from opencood_radar.training.checkpoint import load_trained

    assert main(["train", "--hypes_yaml", os.path.join(TINY, "where2comm_l.yaml"), "--data_dir", str(tiny_opv2v),
                 "--epochs", "10", "--device", "cpu", "--logs_dir", str(tmp_path), "--no_progress"]) == 0
    (run,) = [tmp_path / d for d in os.listdir(tmp_path)]
    assert os.path.isfile(run / "net_epoch10.pth") and os.path.isfile(run / "config.yaml")
    assert main(["inference", "--model_dir", str(run), "--data_dir", str(tiny_opv2v), "--device", "cpu",
                 "--no_progress", "--bootstrap", "200", "--bootstrap_seed", "3"]) == 0
    rec = yaml.safe_load((run / "eval.yaml").read_text())
    assert {"ap_30", "ap_50", "ap_70", "comm_rate", "latency_ms", "ap_30_ci", "ranges", "bootstrap"} <= set(rec)
    hypes, model, ep = load_trained(str(run), torch.device("cpu"))
    res = evaluate_split(model, hypes, str(tiny_opv2v / "test"), "cpu", progress=False)
    ref = eval_record(res, bootstrap=200, bootstrap_seed=3)
    for k in ("ap_30", "ap_50", "ap_70", "ap_30_ci", "ap_50_ci", "ap_70_ci", "splits", "ranges", "frames"):
        assert rec[k] == ref[k], k
    assert rec["epoch"] == ep == 10
    assert rec["bootstrap"]["unit"] == "scenario" and rec["bootstrap"]["replicates"] == 200
    print(capsys.readouterr().out)


def test_truckscenes_skips_with_a_message(tmp_path, capsys):
    from opencood_radar.tools.cli import main

    assert main(["reproduce", "--preset", "truckscenes", "--out", str(tmp_path / "o"), "--device", "cpu"]) == 0
    assert "Table 6 skipped: --preset truckscenes needs --data_dir" in capsys.readouterr().out
    (tmp_path / "ts" / "train").mkdir(parents=True)
    assert main(["reproduce", "--preset", "truckscenes", "--data_dir", str(tmp_path / "ts"), "--out",
                 str(tmp_path / "o"), "--device", "cpu"]) == 0
    out = capsys.readouterr().out
    assert "Table 6 skipped:" in out and "cannot read" in out
    assert not (tmp_path / "o" / "tables" / "table6.md").exists()


def test_demo_fog_visibility_reaches_the_converter_and_the_captions(tmp_path, monkeypatch):
    """The demo preset's fog MOR goes to the converter for fog / fog_rain only, into the step's cache key,
    and into the captions; presets without it keep the converter's default fog."""
    from opencood_radar.weather import convert

    vis = PRESETS["demo"].fog_visibility
    assert vis is not None and 10.0 <= vis <= 60.0
    rep = Reproduction(Plan(preset="demo", out=str(tmp_path), variants=["where2comm_l"],
                                weathers=["clear", "fog"]))
    assert rep.fog_visibility("fog") == vis and rep.fog_visibility("fog_rain") == vis
    assert rep.fog_visibility("clear") is None and rep.fog_visibility("heavy_rain") is None
    assert f"{vis:g} m" in rep.weather_note() and "x +-32 m" in rep.weather_note()
    assert Reproduction(Plan(preset="tiny", out=str(tmp_path / "t"), variants=["where2comm_l"],
                                 weathers=["fog"])).weather_note() == ""
    seen = {}

    class S:
        failed, stopped_early, total, lidar = {}, False, 1, {"kept": 1, "points_in": 2}

    def fake(src, dst, condition, **kw):
        seen[condition] = kw.get("visibility")
        return S()

    monkeypatch.setattr(convert, "convert_dataset", fake)
    assert convert_weather("a", str(tmp_path / "b"), "fog", 0, False, True, vis)["visibility_m"] == vis
    convert_weather("a", str(tmp_path / "c"), "clear", 0, False, True)
    assert seen == {"fog": vis, "clear": None}


def test_demo_table_caption_names_the_fog(tmp_path):
    from opencood_radar.paper import demo

    split = {t: {"ap_50": 0.5} for t in ("S", "D", "C")}
    summary = {"zero_shot": {v: {w: {"splits": split} for w in demo.DEMO_WEATHERS} for v in demo.DEMO_VARIANTS}}
    md = demo.demo_table(summary, 30.0).markdown()
    assert "30 m visibility" in md and "+0.00" in md
    assert f"~{default_fog_mor():.0f} m" in demo.demo_table(summary, None).markdown()


def test_demo_rejects_negative_threads(capsys):
    from opencood_radar.tools.cli import main

    assert main(["demo", "--threads", "-1", "--out", "unused"]) == 2
    assert "--threads" in capsys.readouterr().err


@pytest.mark.slow
def test_tiny_where2comm_overfits_one_scenario(tiny_opv2v, tmp_path):
    """Learning check of the whole LiDAR path (targets, loss, decoding, NMS, range filters): 300 epochs (600
    iterations) on the 4 train frames, evaluated on the same frames, reach a high AP@0.5 (600 iterations gave
    98.8 % on an 8-frame scenario).
    A broken target encoding, anchor convention or post-processing filter keeps it near 0."""
    import torch

    from opencood_radar import training
    from opencood_radar.eval.runner import evaluate_split
    from opencood_radar.training.checkpoint import load_trained

    h = variant_hypes("where2comm_l", TINY)
    h = training.override_data_dirs(h, str(tiny_opv2v))
    del h["lr_scheduler"]  # constant learning rate: an overfit check, not the recipe
    h["train_params"].update(eval_freq=1000, save_freq=1000)
    run = tmp_path / "run"
    run.mkdir()
    training.train(h, model_dir=str(run), epochs=300, seed=0, device="cpu", progress=False, log=lambda m: None)
    _, model, _ = load_trained(str(run), torch.device("cpu"))
    res = evaluate_split(model, h, str(tiny_opv2v / "train"), "cpu", progress=False)
    assert res["splits"]["C"]["ap_50"] > 0.6, res["splits"]


def _copy_without_depth(src, dst):
    import shutil

    shutil.copytree(src, dst)
    gone = 0
    for dirpath, _, files in os.walk(dst):
        for f in files:
            if f.endswith("_depth.npy"):
                os.remove(os.path.join(dirpath, f))
                gone += 1
    return gone


@pytest.mark.slow
def test_reproduce_tiny_without_depth_maps_and_two_seeds(tiny_opv2v, tmp_path, capsys):
    """Real-layout data has no depth maps: camera fog takes the LiDAR-projected depth (the run says so), and
    the run finishes; --seeds 2 keeps both seeds' runs and reports mean +- std."""
    from opencood_radar.tools.cli import main

    data = tmp_path / "data"
    assert _copy_without_depth(tiny_opv2v, data) > 0
    out = tmp_path / "out"
    argv = ["reproduce", "--preset", "tiny", "--data_dir", str(data), "--out", str(out), "--device", "cpu",
            "--no_progress", "--no_figures", "--no_sweeps", "--variants", "where2comm_l", "--weathers", "clear", "fog",
            "--seeds", "2", "--bootstrap", "50"]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "weather route: fog: synthesised" in printed and "lidar_projection" in printed
    assert "lidar_projection" in (out / "tables" / "table3.md").read_text()
    for step in ("train_where2comm_l", "train_where2comm_l_seed1", "eval_where2comm_l_adver_fog_seed1"):
        assert os.path.isfile(out / "steps" / step / "done.json"), step
    seeds = (out / "tables" / "seeds.md").read_text()
    assert "seed 0" in seeds and "seed 1" in seeds and "+-" in seeds
    assert "2 training seeds (0, 1)" in (out / "tables" / "table1.md").read_text()
    assert os.path.getsize(out / "tables" / "claims.csv") > 0


@pytest.mark.slow
def test_reproduce_evaluates_labelled_weather_scenarios_without_synthesis(tiny_opv2v, tmp_path, capsys):
    """An Adver-City-like --adver_dir whose scenario labels carry the weather: every weather set is the
    scenarios labelled with it, nothing is converted, S / D come from the labels, and a scenario without a
    known density is listed in the notes."""
    import shutil

    from opencood_radar.tools.cli import main

    src = tiny_opv2v / "test" / sorted(os.listdir(tiny_opv2v / "test"))[0]
    adver = tmp_path / "adver" / "test"
    for label in ("unj_cd_s", "ui_cd_d", "unj_fd_s", "ri_fd_d", "rsnj_hrd_s"):
        shutil.copytree(src, adver / label)
        proto = adver / label / "data_protocol.yaml"
        if proto.exists():
            proto.unlink()  # the label alone says density and weather
    shutil.copytree(src, adver / "run7" / "mystery_fog")  # nested, no label: listed, in no set
    smap = tmp_path / "map.yaml"
    smap.write_text("ri_fd_d: {density: sparse}\n")  # override: ri_fd_d counts as sparse
    out = tmp_path / "out"
    assert main(["reproduce", "--preset", "tiny", "--out", str(out), "--adver_dir", str(tmp_path / "adver"),
                 "--device", "cpu", "--no_progress", "--no_figures", "--no_sweeps", "--variants", "where2comm_l",
                 "--weathers", "clear", "fog", "soft_rain", "--bootstrap", "50", "--split_map", str(smap)]) == 0
    printed = capsys.readouterr().out
    assert not any(n.startswith("weather_") for n in os.listdir(out / "steps"))  # nothing synthesised
    assert "fog: the 2 scenario(s)" in printed and "labelled fog (nothing synthesised)" in printed
    assert "soft_rain: no scenario" in printed and "run7/mystery_fog" in printed
    t3 = (out / "tables" / "table3.md").read_text()
    assert "| Soft Rain |" not in t3 and "| Fog |" in t3
    fog_rec = json.load(open(out / "steps" / "eval_where2comm_l_adver_fog" / "done.json"))["result"]
    assert set(fog_rec["splits"]) == {"S", "C"}  # ri_fd_d is sparse by the split map
    clear_rec = json.load(open(out / "steps" / "eval_where2comm_l_adver_clear" / "done.json"))["result"]
    assert set(clear_rec["splits"]) == {"S", "D", "C"}


def test_reproduce_attfuse_mdd_trains_on_a_weather_copy_against_the_clear_split(tmp_path):
    """The opt-in AttFuse w/MDD row: trained on a fog copy of the training split with the clear split as its
    reference LiDAR (so the run folder's config says so), evaluated like every row (no reference needed), and
    Table 4 names it, its modality and that it is not zero-shot."""
    import yaml

    from opencood_radar.tools.cli import main

    argv = ["reproduce", "--preset", "tiny", "--out", str(tmp_path), "--device", "cpu", "--no_progress",
            "--variants", "where2comm_l", "attfuse_lr_mdd", "--weathers", "fog", "--epochs", "1",
            "--no_sweeps", "--no_figures", "--bootstrap", "0"]
    assert main(argv) == 0
    cfg = yaml.safe_load((tmp_path / "steps" / "train_attfuse_lr_mdd" / "run" / "config.yaml").read_text())
    clear = tmp_path / "steps" / "data_opv2v_r" / "opv2v_r"
    fog = tmp_path / "steps" / "data_train_fog" / "weather"
    assert os.path.samefile(cfg["reference_lidar"]["root_dir"], clear / "train")
    assert os.path.samefile(cfg["root_dir"], fog / "train") and os.path.samefile(cfg["validate_dir"], fog / "validate")
    assert yaml.safe_load((fog / "weather_manifest.yaml").read_text())["parameters"]["condition"] == "fog"
    plain = yaml.safe_load((tmp_path / "steps" / "train_where2comm_l" / "run" / "config.yaml").read_text())
    assert "reference_lidar" not in plain and os.path.samefile(plain["root_dir"], clear / "train")  # zero-shot rows
    t4 = (tmp_path / "tables" / "table4.md").read_text()
    assert "| AttFuse w/MDD (LiDAR-radar) | LiDAR-radar |" in t4 and "AttFuse w/MDD is not zero-shot" in t4


def test_wide_preset_puts_its_geometry_into_every_variant(tmp_path):
    """``--preset wide``: the tiny YAMLs on x +-72 m at 1.2 m voxels, every copy of the range / voxel size
    replaced, the grid sizes and anchors refilled, the model built on that grid; the shipped files untouched."""
    from opencood_radar.paper.presets import WIDE_GEOMETRY
    from opencood_radar.registry import create_model
    from opencood_radar.testing.synthetic_batch import make_batch

    pre = PRESETS["wide"]
    assert pre.geometry is WIDE_GEOMETRY and pre.sim is not None
    rng, vox = list(WIDE_GEOMETRY.lidar_range), list(WIDE_GEOMETRY.voxel_size)
    assert rng[3] >= 70.0 and vox[0] >= 0.8  # wider than small's x +-32 m, coarser than the paper's 0.4 m voxels
    rep = Reproduction(Plan(preset="wide", out=str(tmp_path), variants=["where2comm_l", "where2comm_r", "bm2cp_rca"]))
    assert rep.range_edges[-1] > 70.0
    nx, ny = round((rng[3] - rng[0]) / vox[0]), round((rng[4] - rng[1]) / vox[1])
    for v, h in rep.hypes.items():
        m = h["model"]["args"]
        assert h["preprocess"]["cav_lidar_range"] == rng and h["postprocess"]["gt_range"] == rng
        assert h["postprocess"]["anchor_args"]["cav_lidar_range"] == rng and m["lidar_range"] == rng
        assert h["preprocess"]["args"]["voxel_size"] == vox and m["voxel_size"] == vox
        assert h["preprocess"]["args"]["max_voxel_train"] == WIDE_GEOMETRY.overrides["preprocess.args.max_voxel_train"]
        a = h["postprocess"]["anchor_args"]
        assert (a["W"], a["H"]) == (nx // a["feature_stride"], ny // a["feature_stride"])
        for key in ("lidar_pillar", "radar_pillar", "pc_params"):
            if key in m:
                assert m[key]["point_pillar_scatter"]["grid_size"] == [nx, ny, 2]
        if "img_params" in m:
            assert m["img_params"]["grid_conf"]["xbound"] == [rng[0], rng[3], vox[0]]
        out = create_model(h).eval()(make_batch(h, record_len=(2,), proj_first=False, n_pillars=40))
        assert out["psm"].shape[-2:] == (a["H"], a["W"]), v
    assert variant_hypes("where2comm_l", TINY)["preprocess"]["cav_lidar_range"][3] == 32.0  # no shared state edited


def test_radar_profile_reaches_the_simulator_and_the_cache_keys(tmp_path, monkeypatch):
    """``--radar_profile`` goes through the SimSpecs into the simulator and into the data steps' configuration, so
    a cache of one profile is never taken for the other; an unknown profile is refused naming the flag."""
    import argparse

    from opencood_radar import sim
    from opencood_radar.paper.presets import with_radar_profile
    from opencood_radar.tools import demo as demo_tool
    from opencood_radar.tools import reproduce as rep_tool

    seen = []

    def fake_generate(root, split, **kw):
        seen.append(kw["radar_profile"])
        os.makedirs(os.path.join(root, split, "scene_0000"), exist_ok=True)
        return []

    monkeypatch.setattr(sim, "generate", fake_generate)
    keys = {}
    for prof in ("carla", "realistic"):
        rep = Reproduction(Plan(preset="tiny", out=str(tmp_path / prof), variants=["where2comm_l"],
                                radar_profile=prof))
        assert {s.radar_profile for s in rep.preset.sim.values()} == {prof} == {rep.preset.adver.radar_profile}
        seen.clear()
        rep.data()
        assert seen and set(seen) == {prof}
        keys[prof] = (rep.steps.keys["data_opv2v_r"], rep.steps.keys["data_adver_src"])
        done = json.load(open(tmp_path / prof / "steps" / "data_opv2v_r" / "done.json"))
        assert {s["radar_profile"] for s in done["config"]["sim"].values()} == {prof}
    assert keys["carla"][0] != keys["realistic"][0] and keys["carla"][1] != keys["realistic"][1]
    assert PRESETS["tiny"].sim["train"].radar_profile == "carla"  # the preset itself is not edited
    with pytest.raises(ValueError, match="--radar_profile"):
        with_radar_profile(PRESETS["tiny"], "lidar")
    for tool, argv in ((rep_tool, ["--preset", "wide"]), (demo_tool, [])):
        p = argparse.ArgumentParser()
        tool.add_arguments(p)
        assert p.parse_args(argv).radar_profile == "carla"
        assert p.parse_args(argv + ["--radar_profile", "realistic"]).radar_profile == "realistic"
        with pytest.raises(SystemExit):
            p.parse_args(argv + ["--radar_profile", "lidar"])
    p = argparse.ArgumentParser()
    rep_tool.add_arguments(p)
    plan = rep_tool.plan_from_args(p.parse_args(["--radar_profile", "realistic", "--variants", "where2comm_r"]))
    assert plan.radar_profile == "realistic" and plan.variants == ["where2comm_r"]


def test_radar_only_variants_are_opt_in_rows(tmp_path):
    from opencood_radar.eval.tables import label
    from opencood_radar.paper.variants import RADAR_ONLY_VARIANTS, radar_only_variants

    assert radar_only_variants(TINY) == list(RADAR_ONLY_VARIANTS)
    assert not set(RADAR_ONLY_VARIANTS) & set(default_variants("small"))  # opt-in: not in every default run
    rep = Reproduction(Plan(preset="small", out=str(tmp_path), variants=["where2comm_l", "where2comm_r"]))
    assert rep.hypes["where2comm_r"]["modality"]["lidar"] is False
    assert module_flags(rep.hypes["where2comm_r"]) == (False, False, False)
    assert module_flags(variant_hypes("where2comm_r_a", TINY)) == (False, True, False)
    assert label("where2comm_r") == "Where2comm-R (radar)"
