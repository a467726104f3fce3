"""``opencood-radar hypes convert``: Where2comm- and BM2CP-structured hypes (fixtures written for these tests,
tests/test_tools/fixtures) converted to all six variants build with ``create_model`` and take one optimisation
step with our loss; every source key is accounted for; unknown keys are reported, never carried silently."""
import copy
import os

import numpy as np
import pytest
import torch
import yaml

from opencood_radar.config import load_hypes, parse_hypes, read_yaml
from opencood_radar.config.convert import VARIANTS, conversion_text, target_roles, convert_file, convert_hypes
from opencood_radar.config.validate import dotted_leaves, get_dotted
from opencood_radar.errors import ConfigError
from opencood_radar.config.hypes_files import shipped_hypes
from opencood_radar.testing.synthetic_batch import make_batch
from opencood_radar.registry import build_postprocessor, create_loss, create_model
from opencood_radar.tools.cli import main
from opencood_radar.training.optim import setup_lr_scheduler, setup_optimizer

FIX = os.path.join(os.path.dirname(__file__), "fixtures")
W2C_DAIR = os.path.join(FIX, "w2c_dair_like.yaml")
BM2CP = os.path.join(FIX, "bm2cp_opv2v_like.yaml")
BM2CP_W2C = os.path.join(FIX, "bm2cp_where2comm_like.yaml")
V2XR_W2C = os.path.join(FIX, "v2xr_where2comm_like.yaml")
V2XR_MDD = os.path.join(FIX, "v2xr_attfuse_mdd_like.yaml")
V2XR_SCOPE = os.path.join(FIX, "v2xr_scope_like.yaml")
FIXTURES = [W2C_DAIR, BM2CP, BM2CP_W2C, V2XR_W2C, V2XR_MDD, V2XR_SCOPE]


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def one_step(hypes: dict) -> float:
    """Build model + loss + optimiser from ``hypes``, one forward/backward/step on a synthetic batch with one
    GT car; returns the loss and checks that the step moved the weights."""
    torch.manual_seed(0)
    model = create_model(hypes).train()
    loss_fn = create_loss(hypes)
    opt = setup_optimizer(hypes, model)
    setup_lr_scheduler(hypes, opt, iters_per_epoch=1)
    post = build_postprocessor(hypes["postprocess"], True)
    anchors = post.generate_anchor_box()
    gt = np.zeros((hypes["postprocess"]["max_num"], 7), np.float32)
    gt[0] = [4.0, 2.0, -1.0, 1.56, 1.6, 3.9, 0.3]  # x y z h w l yaw
    mask = np.zeros(len(gt), np.float32)
    mask[0] = 1
    label = post.collate_batch([post.generate_label(gt, anchors, mask)])
    batch = make_batch(hypes, record_len=(2,), proj_first=bool(hypes["fusion"]["args"].get("proj_first", True)),
                       n_pillars=40)
    if "mdd_block" in hypes["model"]["args"]:  # AttFuse w/MDD trains against the clean LiDAR of the batch
        batch["processed_de_lidar"] = {k: v.clone() for k, v in batch["processed_lidar"].items()}
    if hypes.get("temporal"):  # Scope reads the ego's previous frames: copies of the current one here
        from opencood_radar.data.fusion.temporal_frames import repeat_current_as_history
        repeat_current_as_history(batch, hypes["temporal"]["frames"])
    before = [p.detach().clone() for p in model.parameters()]
    out = model(batch)
    loss = loss_fn(out, label)
    assert torch.isfinite(loss), float(loss)
    opt.zero_grad()
    loss.backward()
    opt.step()
    moved = sum(int(not torch.equal(a, p.detach())) for a, p in zip(before, model.parameters()))
    assert moved > len(before) // 2, f"only {moved} of {len(before)} parameter tensors changed"
    return float(loss.detach())


@pytest.mark.parametrize("src", FIXTURES, ids=os.path.basename)
@pytest.mark.parametrize("variant", list(VARIANTS))
def test_converted_builds_and_trains_one_step(src, variant, tmp_path):
    out = tmp_path / f"{variant}.yaml"
    assert main(["hypes", "convert", "--src", src, "--variant", variant, "--template", "tiny", "--out", str(out)]) == 0
    h = load_hypes(str(out))  # what a user then passes to `train --hypes_yaml`
    _, stem = VARIANTS[variant]
    assert h["model"]["core_method"] == read_yaml(shipped_hypes("tiny")[stem])["model"]["core_method"]
    one_step(h)


@pytest.mark.parametrize("src", FIXTURES, ids=os.path.basename)
@pytest.mark.parametrize("variant", list(VARIANTS))
def test_every_source_key_is_accounted_for(src, variant):
    raw = read_yaml(src)
    conv = convert_file(src, variant, "tiny")
    seen = {c.source for c in conv.changes if c.source}
    want = {k for k in dotted_leaves(raw) if k != "data_augment"}
    want |= {f"data_augment[{i}]" for i in range(len(raw.get("data_augment") or []))}
    assert want - seen == set()
    assert not conv.by_status("unknown"), conv.table()
    for c in conv.by_status("dropped"):
        assert c.reason, c


@pytest.mark.parametrize("src,variant", [(W2C_DAIR, "LRA"), (BM2CP, "RCA"), (BM2CP_W2C, "LC")],
                         ids=["w2c", "bm2cp", "bm2cp_w2c"])
def test_training_parameters_ranges_anchors_and_fusion_kept(src, variant):
    raw = read_yaml(src)
    h = convert_file(src, variant, "tiny").hypes
    assert h["train_params"] == raw["train_params"]
    assert h["preprocess"]["cav_lidar_range"] == raw["preprocess"]["cav_lidar_range"]
    assert h["preprocess"]["args"]["voxel_size"] == raw["preprocess"]["args"]["voxel_size"]
    for k in ("max_points_per_voxel", "max_voxel_train", "max_voxel_test"):
        assert h["preprocess"]["args"][k] == raw["preprocess"]["args"][k]
    assert h["model"]["args"]["lidar_range"] == raw["preprocess"]["cav_lidar_range"]
    assert h["postprocess"]["target_args"] == raw["postprocess"]["target_args"]
    assert h["postprocess"]["anchor_args"] == raw["postprocess"]["anchor_args"]
    for k in ("order", "max_num", "nms_thresh"):
        assert h["postprocess"][k] == raw["postprocess"][k]
    assert h["optimizer"] == raw["optimizer"] and h["lr_scheduler"] == raw["lr_scheduler"]
    assert h["loss"]["args"] == raw["loss"]["args"]
    roles = target_roles(h)  # where our template keeps each part
    collab = raw["model"]["args"].get("fusion_args") or raw["model"]["args"]["collaborative_fusion"]
    ours = get_dotted(h, roles["collab"], None)
    assert ours["in_channels"] == collab["in_channels"] and ours["multi_scale"] == collab["multi_scale"]
    backbone = raw["model"]["args"].get("base_bev_backbone") or raw["model"]["args"]["modality_fusion"]["bev_backbone"]
    for k in ("layer_nums", "layer_strides", "num_filters", "upsample_strides", "num_upsample_filter"):
        assert get_dotted(h, roles["backbone"], None)[k] == backbone[k]
    assert h["data_augment"] == raw["data_augment"]  # ours applies OpenCOOD's augmentations (Doppler-consistent)
    assert convert_file(src, variant, "tiny", keep_augment=False).hypes["data_augment"] == []


def test_bm2cp_camera_and_noise_mapping():
    h = convert_file(BM2CP, "RC", "tiny").hypes
    assert h["camera"]["final_dim"] == [48, 64] and h["camera"]["cams"] == [0, 1, 2, 3]
    assert h["model"]["args"]["img_params"]["grid_conf"]["ddiscr"] == [2, 40, 24]
    assert h["model"]["args"]["pillar_modality"] == "radar" and h["modality"] == {"lidar": False, "radar": True,
                                                                                   "camera": True}
    assert h["wild_setting"]["seed"] == 7 and h["wild_setting"]["backbone_delay"] == 5
    w = convert_file(W2C_DAIR, "L", "tiny").hypes
    assert w["wild_setting"]["xyz_std"] == 0.1 and w["wild_setting"]["ryp_std"] == 0.3
    assert w["fusion"]["args"]["comm_range"] == 90
    c = convert_file(BM2CP_W2C, "LR", "tiny").hypes
    fa = get_dotted(c, target_roles(c)["collab"], None)
    assert fa["communication"]["thre"] == 0.02
    assert fa["downsample_rate"] == 1  # ours: 1 for multi-scale (source: 4)


def test_unknown_key_reported_not_carried(tmp_path, capsys):
    raw = read_yaml(W2C_DAIR)
    raw["model"]["args"]["base_bev_backbone"]["my_gate"] = 3
    raw["my_top_level"] = {"x": 1}
    conv = convert_hypes(raw, "LR", "tiny")
    unknown = {c.key for c in conv.by_status("unknown")}
    assert unknown == {"model.args.base_bev_backbone.my_gate", "my_top_level.x"}
    assert "my_gate" not in str(conv.hypes) and "my_top_level" not in conv.hypes
    table = conv.table()
    assert "| unknown | model.args.base_bev_backbone.my_gate |" in table and "unknown 2" in table
    p = tmp_path / "src.yaml"
    p.write_text(yaml.safe_dump(raw))
    assert main(["hypes", "convert", "--src", str(p), "--variant", "LR", "--template", "tiny",
                 "--out", str(tmp_path / "o.yaml"), "--strict"]) == 3
    assert "| unknown | my_top_level.x |" in capsys.readouterr().out


def test_not_a_where2comm_or_bm2cp_file():
    raw = read_yaml(W2C_DAIR)
    raw["model"]["core_method"] = "point_pillar_v2xvit"
    with pytest.raises(ConfigError, match="model.core_method.*point_pillar_v2xvit"):
        convert_hypes(raw, "L", "tiny")
    with pytest.raises(ConfigError, match="--variant"):
        convert_hypes(read_yaml(W2C_DAIR), "LX", "tiny")


def test_stdout_mode_prints_yaml_and_table(capsys):
    assert main(["hypes", "convert", "--src", BM2CP, "--variant", "LC", "--template", "tiny", "--no_augment"]) == 0
    cap = capsys.readouterr()
    h = parse_hypes(yaml.safe_load(cap.out), validate=True, parse=True)
    assert h["model"]["args"]["pillar_modality"] == "lidar"
    assert "| dropped | data_augment[0] |" in cap.err and "random_world_flip" in cap.err


@pytest.mark.parametrize("group", ["tiny", "opv2v_r"])
@pytest.mark.parametrize("variant", list(VARIANTS))
def test_every_detector_part_found_in_our_templates(group, variant):
    """Each part of the source detector has a home in our template (found by path, so a re-organised
    template is followed): Where2comm has no camera branch, only AttFuse w/MDD has a denoiser (and neither a
    collaboration section nor a shrink header)."""
    fam, stem = VARIANTS[variant]
    roles = target_roles(read_yaml(shipped_hypes(group)[stem]))
    missing = {r for r, p in roles.items() if p is None}
    want = {"bm2cp": {"mdd"}, "where2comm": {"img", "mdd"}, "mdd": {"img", "collab", "shrink"},
            "scope": {"img", "mdd"}}[fam]
    assert missing == want, roles


def test_paper_geometry_template_builds():
    conv = convert_file(BM2CP, "RCA", "opv2v_r")
    create_model(copy.deepcopy(conv.hypes))


def test_max_aggregation_maps_to_our_max_fuser():
    """Where2comm's `agg_operator.mode: MAX` (its max multiscale files) keeps max fusion in ours."""
    raw = read_yaml(W2C_DAIR)
    raw["model"]["args"]["fusion_args"]["agg_operator"]["mode"] = "MAX"
    conv = convert_hypes(raw, "LR", "tiny")
    fa = get_dotted(conv.hypes, target_roles(conv.hypes)["collab"], None)
    if "fuser" in fa:
        assert fa["fuser"]["core_method"] == "fcooper"
    else:
        assert fa["agg_operator"]["mode"] == "MAX"
    one_step(load_hypes_dict(conv.hypes))


def load_hypes_dict(h):
    return parse_hypes(h, source="converted")


def test_unknown_augmentation_is_reported():
    raw = read_yaml(BM2CP)
    raw["data_augment"].append({"NAME": "random_world_shear", "SHEAR": 0.1})
    conv = convert_hypes(raw, "RC", "tiny")
    assert [c.key for c in conv.by_status("unknown")] == ["data_augment[3]"]
    assert [e["NAME"] for e in conv.hypes["data_augment"]] == [e["NAME"] for e in raw["data_augment"][:3]]


def test_bm2cp_dair_keys_are_known():
    """Keys of BM2CP's DAIR-V2X files (frame-rate copies, flow-loss weight) are dropped with a reason, not unknown."""
    raw = read_yaml(BM2CP)
    raw["model"]["args"]["pc_params"]["sample_freq"] = 10
    raw["model"]["args"]["collaborative_fusion"]["freq"] = 10
    raw["loss"]["args"]["flow_weight"] = 0
    conv = convert_hypes(raw, "LC", "tiny")
    assert not conv.by_status("unknown"), conv.table()
    dropped = {c.key for c in conv.by_status("dropped")}
    assert {"model.args.pc_params.sample_freq", "model.args.collaborative_fusion.freq", "loss.args.flow_weight"} <= dropped


def test_v2xr_where2comm_fusion_section_and_fov():
    """V2X-R's (OPV2V-style) Where2comm files name the collaboration section ``where2comm_fusion``: its keys map
    to ours like ``fusion_args``'s; ``fov`` (front-camera crop) is carried: our dataset applies it."""
    conv = convert_file(V2XR_W2C, "LRA", "tiny")
    by_src = {c.source: c for c in conv.changes}
    thre = by_src["model.args.where2comm_fusion.communication.threshold"]
    assert thre.status == "moved" and thre.key == "model.args.fusion_args.communication.thre"
    assert get_dotted(conv.hypes, "model.args.fusion_args.communication.thre", None) == 0.02
    assert get_dotted(conv.hypes, "model.args.fusion_args.in_channels", None) == 32
    fov = by_src["fov"]
    assert fov.status == "kept" and conv.hypes["fov"] is True  # our dataset crops to the ego's camera-0 FOV too
    assert not conv.by_status("unknown"), conv.table()
    assert [a["NAME"] for a in conv.hypes["data_augment"]] == ["random_world_flip", "random_world_rotation",
                                                              "random_world_scaling"]


def test_v2xr_attfuse_mdd_file_to_ours():
    """V2X-R's AttFuse-with-MDD file: the shared pillar_vfe goes to our LiDAR branch, the MDD block is carried
    with the beta range its code runs with, the denoiser width follows the LiDAR map, and its weather-simulation
    switches are dropped with what to set instead."""
    conv = convert_file(V2XR_MDD, "LR_MDD", "tiny")
    by_src = {c.source: c for c in conv.changes}
    h = conv.hypes
    assert h["model"]["core_method"] == "point_pillar_attfuse_mdd_radar" and h["loss"]["core_method"] == "point_pillar_loss_mdd"
    assert get_dotted(h, "model.args.lidar_pillar.pillar_vfe.num_filters", None) == [16]
    assert get_dotted(h, "model.args.mdd_block.diffusion", None) == {"beta_schedule": "linear", "beta_start": 0.005, "beta_end": 0.05,
                                                        "num_diffusion_timesteps": 2}
    assert by_src["model.args.mdd_block.diffusion.beta_start"].status == "changed"
    # one 4 m height slice in the source range: the denoiser is 16 x 1 wide
    assert get_dotted(h, "model.args.mdd_block.model.in_channels", None) == get_dotted(h, "model.args.mdd_block.model.out_ch", None) == 16
    dropped = {c.source: c for c in conv.by_status("dropped")}
    for k in ("train_sim", "sim_weather", "use_DeLidar", "eval_sim"):
        assert dropped[k].reason
    assert "reference_lidar" in dropped["use_DeLidar"].reason and h["fov"] is True
    assert get_dotted(h, "postprocess.anchor_args.feature_stride", None) == 2  # AttFuse's head reads the stride-2 map
    # the same file read for a Where2comm variant: the MDD block has nowhere to go and says so
    w = convert_file(V2XR_MDD, "LR", "opv2v_r")
    drops = {c.source: c.reason for c in w.by_status("dropped")}
    assert drops["model.args.mdd_block.model.ch"] == "the LR variant has no MDD denoiser"
    bb, sh = get_dotted(w.hypes, "model.args.base_bev_backbone", None), get_dotted(w.hypes, "model.args.shrink_header", None)
    want = bb["layer_strides"][0] / bb["upsample_strides"][0] * sh["stride"][0]  # backbone, then shrink header
    assert get_dotted(w.hypes, "postprocess.anchor_args.feature_stride", None) == want


def test_v2xr_scope_file_to_ours():
    """V2X-R's Scope file (point_pillar_scope): the previous-frame count, the communication and the cross-agent
    heads are carried, the temporal settings accounted for, augmentation dropped (temporal models train without),
    the grid of the temporal maps kept (ours checks it against the range), and the model builds and trains."""
    raw = read_yaml(V2XR_SCOPE)
    raw["preprocess"]["cav_lidar_range"] = [-140.8, -40, -3, 140.8, 40, 1]  # V2X-R's range (the fixture's is small)
    for k in ("gt_range",):
        raw["postprocess"][k] = raw["preprocess"]["cav_lidar_range"]
    raw["postprocess"]["anchor_args"]["cav_lidar_range"] = raw["preprocess"]["cav_lidar_range"]
    raw["model"]["args"]["lidar_range"] = raw["preprocess"]["cav_lidar_range"]
    raw["model"]["args"]["fusion_args"]["temporal_fusion"].update(height=100, width=352)
    conv = convert_hypes(copy.deepcopy(raw), "SCOPE_L", "opv2v_r")
    h = conv.hypes
    assert not conv.by_status("unknown"), conv.table()
    assert h["model"]["core_method"] == "point_pillar_scope_radar"
    assert h["temporal"] == {"frames": raw["train_params"]["frame"]}
    f = h["model"]["args"]["fusion_args"]
    assert f["communication"] == raw["model"]["args"]["fusion_args"]["communication"]
    assert f["cross_agent"]["heads"] == raw["model"]["args"]["fusion_args"]["agg_operator"]["n_head"]
    assert (f["temporal_fusion"]["height"], f["temporal_fusion"]["width"]) == (100, 352)
    assert h["data_augment"] == [] and h["fov"] is True
    assert h["preprocess"]["cav_lidar_range"] == raw["preprocess"]["cav_lidar_range"]
    assert {c.source for c in conv.by_status("dropped")} >= {"data_augment[0]", "model.args.fusion_args.frame",
                                                              "model.args.fusion_args.agg_operator.mode"}
    create_model(copy.deepcopy(h))
    # a Scope setting ours does not implement is refused, not dropped silently
    bad = copy.deepcopy(raw)
    bad["model"]["args"]["fusion_args"]["agg_operator"]["depth"] = 3
    conv = convert_hypes(bad, "SCOPE_L", "tiny")
    assert [c.source for c in conv.by_status("unknown")] == ["model.args.fusion_args.agg_operator.depth"]
    # and a Scope file into a variant without previous frames says why each temporal key goes
    conv = convert_file(V2XR_SCOPE, "LRA", "tiny")
    why = {c.source: c.reason for c in conv.by_status("dropped")}
    assert "reads none" in why["train_params.frame"] and "no previous frames" in why["model.args.fusion_args.frame"]


def test_camera_grid_follows_the_source_voxel_size():
    """BM2CP fuses camera and point voxels cell by cell: converting a 0.4 m source over a template of another voxel
    size (tiny: 0.8 m) must give a camera grid of 0.4 m cells over the source range (the template's step was kept
    before, and the model refused the file)."""
    raw = read_yaml(V2XR_SCOPE)
    raw["preprocess"]["cav_lidar_range"] = [-140.8, -40, -3, 140.8, 40, 1]
    for variant in ("LC", "RCA"):
        g = convert_hypes(copy.deepcopy(raw), variant, "tiny").hypes["model"]["args"]["img_params"]["grid_conf"]
        assert g["xbound"] == [-140.8, 140.8, 0.4] and g["ybound"] == [-40.0, 40.0, 0.4]
        assert g["zbound"] == [-3.0, 1.0, 4.0]


def test_a_bm2cp_camera_height_with_the_point_cloud_slice_count_is_kept():
    """BM2CP's own YAMLs lift into one [-10, 10] m slab over one 4 m pillar slice: ours fuses slice by slice and
    needs only as many slices, so the source's zbound is kept (it was recomputed to the point-cloud z before); one
    with another slice count follows the point-cloud z range and voxel height."""
    raw = read_yaml(BM2CP)
    conv = convert_hypes(copy.deepcopy(raw), "LC", "tiny")
    assert conv.hypes["model"]["args"]["img_params"]["grid_conf"]["zbound"] == [-10, 10, 20.0]
    assert not [c for c in conv.changes if c.key.endswith("grid_conf.zbound") and c.status == "derived"]
    create_model(copy.deepcopy(conv.hypes))
    raw["fusion"]["args"]["grid_conf"]["zbound"] = [-10, 10, 10.0]  # 2 slices over the source's 1
    conv = convert_hypes(raw, "LC", "tiny")
    assert conv.hypes["model"]["args"]["img_params"]["grid_conf"]["zbound"] == [-3.0, 1.0, 4.0]
    row = next(c for c in conv.changes if c.key == "model.args.img_params.grid_conf.zbound" and c.status == "derived")
    assert "1 height slice" in row.reason and "[-10, 10, 10.0]" in row.reason
    create_model(conv.hypes)


# ------------------------------------------------------------------ issue 29 / 31: conversions keep meaning, train
def _added_effects(conv):
    return [c for c in conv.by_status("added") if c.effect]


def test_what_the_source_left_unset_is_what_its_code_does():
    """No `resnet` key -> the plain backbone (V2X-R's and BM2CP's Where2comm files; before: our template's ResNet);
    no `communication` block -> every cell sent (MediaBrain's DAIR file; before: our threshold 0.01 + smoothing);
    no `gaussian_smooth` -> none; random top-K in training only where the source's code draws it (V2X-R)."""
    v = convert_file(V2XR_W2C, "LRA", "tiny")
    fa = get_dotted(v.hypes, "model.args.fusion_args", None)
    assert get_dotted(v.hypes, "model.args.base_bev_backbone.resnet", None) is False
    assert "gaussian_smooth" not in fa["communication"] and fa["communication"]["train_random_k"] is True
    b = convert_file(BM2CP_W2C, "LR", "tiny")
    fb = get_dotted(b.hypes, "model.args.fusion_args", None)
    assert get_dotted(b.hypes, "model.args.base_bev_backbone.resnet", None) is False
    assert fb["communication"]["train_random_k"] is False and fb["communication"]["gaussian_smooth"]["k_size"] == 5
    assert any("reads communication.thre" in w for w in b.warnings)  # BM2CP's own code would stop at this file
    d = convert_file(W2C_DAIR, "LRA", "tiny")
    assert get_dotted(d.hypes, "model.args.base_bev_backbone.resnet", None) is True
    assert "communication" not in get_dotted(d.hypes, "model.args.fusion_args", None)
    assert d.hypes["fusion"]["args"]["comm_range"] == 90  # the fixture sets one; the official DAIR file does not
    raw = read_yaml(W2C_DAIR)
    del raw["comm_range"]
    assert convert_hypes(raw, "LRA", "tiny").hypes["fusion"]["args"]["comm_range"] >= 1000  # no range in its code
    for conv in (v, b, d):
        assert conv.effects() == [] and _added_effects(conv) == [], conv.effects_text()
        assert conv.table().startswith("## Changes what the model does (0)")
        derived = {c.key: c.reason for c in conv.by_status("derived")}
        assert "model.args.base_bev_backbone.resnet" in derived or conv is d


def test_strict_refuses_changes_of_the_model(tmp_path, capsys):
    """A template key that makes the model differ from the source's code is listed first and refused by --strict
    (exit 2, one line each); so is a dropped source setting ours does not reproduce."""
    out = str(tmp_path / "o.yaml")
    assert main(["hypes", "convert", "--src", V2XR_W2C, "--variant", "LRA", "--template", "tiny", "--out", out,
                 "--strict"]) == 0
    conv = convert_file(BM2CP, "RCA", "opv2v_r")  # the camera trunk: ImageNet weights in BM2CP, none here
    keys = [c.key for c in conv.effects()]
    assert keys == ["model.args.img_params.image_encoder.pretrained"], conv.effects_text()
    assert conv.effects_text().splitlines()[1].startswith("- model.args.img_params.image_encoder.pretrained:")
    raw = read_yaml(W2C_DAIR)
    raw["model"]["args"]["compression"] = 4
    raw["model"]["args"]["backbone_fix"] = True
    p = tmp_path / "src.yaml"
    p.write_text(yaml.safe_dump(raw))
    capsys.readouterr()
    assert main(["hypes", "convert", "--src", str(p), "--variant", "LRA", "--template", "tiny", "--out",
                 str(tmp_path / "x.yaml"), "--strict"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all("--strict" in line for line in err)
    assert any("model.args.compression" in line for line in err) and any("backbone_fix" in line for line in err)
    assert not os.path.exists(tmp_path / "x.yaml")
    # without --strict the file is written, its header naming the change
    assert main(["hypes", "convert", "--src", str(p), "--variant", "LRA", "--template", "tiny", "--out",
                 str(tmp_path / "x.yaml")]) == 0
    assert "# CHANGES THE MODEL: model.args.compression" in (tmp_path / "x.yaml").read_text()


def test_lr_mdd_gets_its_clean_lidar_target(tmp_path):
    """LR_MDD trains against reference_lidar (before: dropped use_DeLidar, added nothing, failed at batch 1):
    V2X-R's clean <ts>.pcd next to its weather file; any other source its own splits, with the weather command."""
    v = convert_file(V2XR_MDD, "LR_MDD", "tiny")
    assert v.hypes["reference_lidar"] == {"file_name": "{ts}.pcd"}
    assert v.hypes["lidar"] == {"file_name": "{ts}_fog_0.060.pcd"}  # train_sim + sim_weather of the source
    assert [c.key for c in v.effects()] == ["lidar.file_name"]  # V2X-R swaps it into 3 of 7 samples only
    b = convert_file(BM2CP, "LR_MDD", "tiny")
    raw = read_yaml(BM2CP)
    assert b.hypes["reference_lidar"] == {"root_dir": raw["root_dir"], "validate_dir": raw["validate_dir"]}
    text = conversion_text(b, BM2CP)
    assert "# BEFORE TRAINING:" in text and "opencood-radar weather --src" in text
    assert "opencood-radar weather" in b.table()
    parse_hypes(yaml.safe_load(text), source="converted")  # the written file passes our checks


def test_v2xr_radar_format_and_paths_follow_the_source():
    """V2X-R's folders: radar.format pcd with its dynamic flag (before: the template's npy_multi); a split the
    source does not name is left for the user (before: the template's data/... test_dir)."""
    conv = convert_file(V2XR_W2C, "LRA", "opv2v_r")
    r = conv.hypes["radar"]
    assert r["format"] == "pcd" and r["velocity_encoding"] == "flag" and "num_sensors" not in r
    assert "test_dir" not in conv.hypes and conv.hypes["root_dir"] == read_yaml(V2XR_W2C)["root_dir"]
    assert any(n.startswith("set test_dir") for n in conv.notes)
    d = convert_file(W2C_DAIR, "LRA", "opv2v_r")  # names all three splits; its dataset has no radar
    assert d.hypes["test_dir"] == read_yaml(W2C_DAIR)["test_dir"] and d.hypes["radar"]["format"] == "npy_multi"
    assert any("has no 4D radar" in n for n in d.notes)


def test_scale_tiny_makes_a_cpu_model_with_the_source_structure(tmp_path):
    """--scale tiny: range, voxel and widths of our tiny template (before: the DAIR file kept 201.6 x 80 m and
    ~9 M parameters), the source's depth, strides, ResNet backbone and full communication kept."""
    raw = read_yaml(W2C_DAIR)  # the official DAIR geometry and widths on the fixture's structure
    rng = [-100.8, -40, -3, 100.8, 40, 1]
    raw["preprocess"]["cav_lidar_range"] = raw["postprocess"]["gt_range"] = rng
    raw["postprocess"]["anchor_args"]["cav_lidar_range"] = raw["model"]["args"]["lidar_range"] = rng
    raw["preprocess"]["args"]["voxel_size"] = raw["model"]["args"]["voxel_size"] = [0.4, 0.4, 4]
    a = raw["model"]["args"]
    a["pillar_vfe"]["num_filters"], a["point_pillar_scatter"]["num_features"] = [64], 64
    a["base_bev_backbone"].update(layer_nums=[3, 4, 5], num_filters=[64, 128, 256], num_upsample_filter=[128] * 3)
    a["shrink_header"].update(dim=[256], input_dim=384)
    a["fusion_args"].update(in_channels=256, layer_nums=[3, 4, 5], num_filters=[64, 128, 256])
    a["fusion_args"]["agg_operator"]["feature_dim"] = 256
    full = convert_hypes(copy.deepcopy(raw), "LRA", "opv2v_r")
    small = convert_hypes(copy.deepcopy(raw), "LRA", "opv2v_r", scale="tiny")
    tiny = read_yaml(shipped_hypes("tiny")["where2comm_lra"])
    h = small.hypes
    assert h["preprocess"]["cav_lidar_range"] == tiny["preprocess"]["cav_lidar_range"] == h["postprocess"]["gt_range"]
    assert h["preprocess"]["args"]["voxel_size"] == tiny["preprocess"]["args"]["voxel_size"]
    bb = h["model"]["args"]["base_bev_backbone"]
    assert bb["num_filters"] == tiny["model"]["args"]["base_bev_backbone"]["num_filters"]
    assert bb["layer_nums"] == [3, 4, 5] and bb["resnet"] is True  # the source's structure
    assert "communication" not in h["model"]["args"]["fusion_args"]
    n_full = sum(p.numel() for p in create_model(copy.deepcopy(full.hypes)).parameters())
    n_small = sum(p.numel() for p in create_model(copy.deepcopy(h)).parameters())
    assert n_small * 5 < n_full, (n_small, n_full)
    assert small.effects() == [] and small.effects(asked=True)  # asked for: listed apart, not refused
    assert "## Asked for by the command" in small.table()
    one_step(load_hypes_dict(h))


@pytest.mark.parametrize("variant", ["R", "R_A"])
def test_radar_only_variants(variant):
    """--variant R / R_A: the radar-only Where2comm templates; the source's pillar settings feed the radar branch."""
    conv = convert_file(V2XR_W2C, variant, "tiny")
    h = conv.hypes
    assert h["modality"]["lidar"] is False and "lidar_pillar" not in h["model"]["args"]
    assert h["model"]["args"]["radar_pillar"]["pillar_vfe"]["num_filters"] == [16]  # the source's width
    assert ("attention" in h["model"]["args"]) == (variant == "R_A")
    assert not conv.by_status("unknown"), conv.table()
    create_model(copy.deepcopy(h))


def _v2xr_single_modality(use_modality="processed_lidar"):
    """V2X-R's LiDAR/ and 4DRadar/V2XR_where2comm.yaml layout: point_pillar_where2comm with a where2comm_fusion
    section (the one its code reads) and a MediaBrain-style fusion_args beside it (read by none of its code), here
    with values that differ, so the test sees which section was converted."""
    src = read_yaml(V2XR_W2C)
    src["model"]["core_method"] = "point_pillar_where2comm"
    src["model"]["args"]["use_modality"] = use_modality
    fa = copy.deepcopy(src["model"]["args"]["where2comm_fusion"])
    fa["communication"] = {"thre": 0.3, "round": 1, "threshold": 0.3}
    fa["agg_operator"] = {"mode": "MAX", "feature_dim": 32}
    src["model"]["args"]["fusion_args"] = fa
    return src


def test_v2xr_single_modality_where2comm_reads_where2comm_fusion():
    src = _v2xr_single_modality()
    conv = convert_hypes(src, "L", "tiny", source="V2XR_where2comm.yaml")
    fa = conv.hypes["model"]["args"]["fusion_args"]
    # the threshold the official model runs with (where2comm_fusion.communication.threshold), not fusion_args' 0.3
    assert fa["communication"]["thre"] == pytest.approx(0.02)
    # V2X-R's code rules, not MediaBrain's: random top-K cells in training, the plain backbone
    assert fa["communication"]["train_random_k"] is True
    assert conv.hypes["model"]["args"]["base_bev_backbone"]["resnet"] is False
    rows = {ch.source: ch for ch in conv.changes if ch.source}
    assert rows["model.args.fusion_args.communication.thre"].status == "dropped"
    assert "where2comm_fusion" in rows["model.args.fusion_args.agg_operator.mode"].reason
    assert rows["model.args.use_modality"].status == "dropped"
    assert not [ch for ch in conv.changes if ch.status == "unknown"]
    assert any("fusion_args.communication.threshold = 0.3 differs" in w for w in conv.warnings), conv.warnings
    assert np.isfinite(one_step(parse_hypes(conv.hypes)))  # builds, steps, and the step moved the weights


def test_v2xr_radar_only_source_warns_on_a_lidar_variant():
    src = _v2xr_single_modality("processed_radar")
    assert not any("radar-only" in w for w in convert_hypes(copy.deepcopy(src), "R", "tiny").warnings)
    w = convert_hypes(copy.deepcopy(src), "LR", "tiny").warnings
    assert any("4D-radar-only Where2comm; --variant LR adds LiDAR" in x for x in w), w
    src["model"]["args"]["use_modality"] = "processed_camera"
    rows = {ch.source: ch for ch in convert_hypes(src, "L", "tiny").changes if ch.source}
    assert rows["model.args.use_modality"].status == "unknown"
