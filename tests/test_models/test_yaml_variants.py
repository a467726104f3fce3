"""The Where2comm and BM2CP hypes families: complete OpenCOOD-schema files whose variants differ only in
the keys the paper's variant changes; paper geometry in hypes_yaml/opv2v_r."""
import os

import pytest
import yaml

from opencood_radar.config import load_hypes

ROOT = os.path.join(os.path.dirname(__file__), "..", "..", "hypes_yaml")
GEOS = ["opv2v_r", "tiny"]
FAMILIES = {"where2comm": ["l", "lr", "lra"], "bm2cp": ["lc", "rc", "rca"]}
#: the Where2comm ablation ladder (docs/reproduce.md, "Ablation ladder"): each row adds one named component
W2C_LADDER = [("lr", None), ("lr_a", "A"), ("lr_vel_a", "Vel"), ("lra", "Temp")]
#: what each named component switches (the same keys on OPV2V-R and TruckScenes)
W2C_COMPONENT_KEYS = {
    "Vel": {"model.args.radar_pillar.pillar_vfe.use_velocity", "model.args.radar_pillar.pillar_vfe.use_velocity_mlp"},
    "Temp": {"radar.history_frames", "model.args.radar_pillar.pillar_vfe.use_time_lag"},
}
#: Table 4 baselines built on the Where2comm files: fuser, single scale, every cell sent
W2C_BASELINES = {"attfuse": "att_fuse", "fcooper": "fcooper", "s_adafusion": "s_adafusion"}
#: radar-only Where2comm: (row, the LiDAR-radar row it drops the LiDAR branch of)
RADAR_ONLY = {"r": "lr", "r_a": "lr_a"}
TOP_KEYS = {"name", "root_dir", "validate_dir", "test_dir", "yaml_parser", "train_params", "fusion", "modality",
            "radar", "camera", "preprocess", "data_augment", "postprocess", "model", "loss", "optimizer",
            "lr_scheduler", "wild_setting"}


def raw(geo, family, var):
    with open(os.path.join(ROOT, geo, f"{family}_{var}.yaml")) as f:
        return yaml.safe_load(f)


def leaves(d, prefix=""):
    """{dotted key path: value} of every non-mapping value (lists are leaves)."""
    out = {}
    for k, v in d.items():
        p = f"{prefix}{k}"
        if isinstance(v, dict) and v:
            out.update(leaves(v, p + "."))
        else:
            out[p] = v
    return out


def differing(a, b):
    la, lb = leaves(a), leaves(b)
    return {k for k in set(la) | set(lb) if la.get(k, "<absent>") != lb.get(k, "<absent>")}


def _under(paths, prefix):
    return {p for p in paths if p.startswith(prefix + ".")}


@pytest.mark.parametrize("geo", GEOS)
def test_where2comm_family_differs_only_in_variant_keys(geo):
    l, lr, lra = (raw(geo, "where2comm", v) for v in FAMILIES["where2comm"])
    radar_keys = _under(leaves(lr), "model.args.radar_pillar") | _under(leaves(lr), "model.args.doppler_mask")
    assert radar_keys and differing(l, lr) == {"name", "modality.radar"} | radar_keys
    assert differing(lr, lra) - {"name"} == (_under(leaves(lra), "model.args.attention")
                                             | W2C_COMPONENT_KEYS["Vel"] | W2C_COMPONENT_KEYS["Temp"])


@pytest.mark.parametrize("geo", GEOS)
def test_where2comm_ablation_ladder_adds_one_component_per_row(geo):
    rows = [(v, comp, raw(geo, "where2comm", v)) for v, comp in W2C_LADDER]
    for (_, _, above), (var, comp, here) in zip(rows, rows[1:]):
        diff = differing(above, here) - {"name"}
        want = _under(leaves(here), "model.args.attention") if comp == "A" else W2C_COMPONENT_KEYS[comp]
        assert want and diff == want, (geo, var, comp, sorted(diff))
    # Vel off really means no velocity channel (not only no MLP); Temp on adds the history and dt channel
    lr_vfe = rows[0][2]["model"]["args"]["radar_pillar"]["pillar_vfe"]
    assert lr_vfe["use_velocity"] is False and lr_vfe["use_velocity_mlp"] is False
    full = rows[-1][2]
    assert full["radar"]["history_frames"] > 0 and full["model"]["args"]["radar_pillar"]["pillar_vfe"]["use_time_lag"] is True


@pytest.mark.parametrize("geo", GEOS)
@pytest.mark.parametrize("base", ["l", "lr"])
@pytest.mark.parametrize("label", sorted(W2C_BASELINES))
def test_table4_baselines_differ_from_where2comm_only_in_the_fusion(geo, base, label):
    ref, bl = raw(geo, "where2comm", base), raw(geo, "where2comm", f"{base}_{label}")
    diff = differing(ref, bl) - {"name"}
    assert diff == ({"model.args.fusion_args.fuser.core_method", "model.args.fusion_args.multi_scale",
                     "model.args.fusion_args.downsample_rate", "model.args.fusion_args.communication"}
                    | _under(leaves(ref), "model.args.fusion_args.communication"))
    assert bl["model"]["args"]["fusion_args"]["fuser"]["core_method"] == W2C_BASELINES[label]
    assert bl["model"]["args"]["fusion_args"]["communication"] is None


@pytest.mark.parametrize("var", ["l", "lr", "lra"])
def test_paper_scale_where2comm_uses_the_resnet_backbone(var):
    bb = raw("opv2v_r", "where2comm", var)["model"]["args"]["base_bev_backbone"]
    assert bb["resnet"] is True and bb["layer_nums"] == [3, 4, 5]


#: the BM2CP ablation ladder (paper Table 5): each row adds one named component; Vel / Temp as for Where2comm
BM2CP_LADDER = [("rc", None), ("rc_a", "A"), ("rc_vel_a", "Vel"), ("rca", "Temp")]
BM2CP_COMPONENT_KEYS = {
    "Vel": {"model.args.pc_params.pillar_vfe.use_velocity", "model.args.pc_params.pillar_vfe.use_velocity_mlp"},
    "Temp": {"radar.history_frames", "model.args.pc_params.pillar_vfe.use_time_lag"},
}


@pytest.mark.parametrize("geo", GEOS)
def test_bm2cp_family_differs_only_in_variant_keys(geo):
    """LC -> RC: radar replaces the LiDAR branch (modality, pillar VFE, the point cloud guiding the camera depth;
    the Doppler mask is computed, unused, as in Where2comm's LR); RC -> RCA: A (the attention section) + Vel +
    Temp, since RCA is the paper's full model (Table 5). Nothing else may differ (backbone, fusion, optimiser...)."""
    lc, rc, rca = (raw(geo, "bm2cp", v) for v in FAMILIES["bm2cp"])
    vfe = _under(leaves(lc), "model.args.pc_params.pillar_vfe") | _under(leaves(rc), "model.args.pc_params.pillar_vfe")
    # the two VFEs share use_norm and num_filters: only the keys that differ are listed
    vfe_diff = {p for p in vfe if leaves(lc).get(p, "<absent>") != leaves(rc).get(p, "<absent>")}
    assert {"model.args.pc_params.pillar_vfe.velocity_scale", "model.args.pc_params.pillar_vfe.use_velocity"} <= vfe_diff
    assert not {p for p in vfe_diff if p.endswith(("num_filters", "use_norm"))}
    dop = _under(leaves(rc), "model.args.doppler_mask")
    assert dop and differing(lc, rc) == {"name", "modality.lidar", "modality.radar", "camera.depth_source",
                                         "model.args.pillar_modality"} | vfe_diff | dop
    att = _under(leaves(rca), "model.args.attention")
    assert att and differing(rc, rca) - {"name"} == att | BM2CP_COMPONENT_KEYS["Vel"] | BM2CP_COMPONENT_KEYS["Temp"]


@pytest.mark.parametrize("geo", GEOS)
def test_bm2cp_ablation_ladder_adds_one_component_per_row(geo):
    rows = [(v, comp, raw(geo, "bm2cp", v)) for v, comp in BM2CP_LADDER]
    for (_, _, above), (var, comp, here) in zip(rows, rows[1:]):
        diff = differing(above, here) - {"name"}
        want = _under(leaves(here), "model.args.attention") if comp == "A" else BM2CP_COMPONENT_KEYS[comp]
        assert want and diff == want, (geo, var, comp, sorted(diff))
        load_hypes(os.path.join(ROOT, geo, f"bm2cp_{var}.yaml"))
    rc_vfe = rows[0][2]["model"]["args"]["pc_params"]["pillar_vfe"]
    assert rc_vfe["use_velocity"] is False and rc_vfe["use_velocity_mlp"] is False and rc_vfe["use_time_lag"] is False
    full = rows[-1][2]
    assert full["radar"]["history_frames"] > 0 and full["model"]["args"]["pc_params"]["pillar_vfe"]["use_time_lag"] is True


@pytest.mark.parametrize("geo", GEOS)
@pytest.mark.parametrize("name", [f"{f}_{v}" for f, vs in FAMILIES.items() for v in vs]
                         + [f"where2comm_{v}" for v, _ in W2C_LADDER[1:3]]
                         + [f"where2comm_{b}_{lab}" for b in ("l", "lr") for lab in W2C_BASELINES]
                         + [f"where2comm_{v}" for v in RADAR_ONLY])
def test_complete_schema_loads_and_parses(geo, name):
    path = os.path.join(ROOT, geo, f"{name}.yaml")
    with open(path) as f:
        text = f.read()
    assert "_base_" not in text  # no inheritance: OpenCOOD cannot resolve it
    plain = yaml.safe_load(text)  # OpenCOOD's own loader reads plain YAML (anchors resolved)
    assert set(plain) == TOP_KEYS
    assert plain["fusion"]["core_method"] == "RadarIntermediateFusionDataset"
    assert plain["preprocess"]["core_method"] == "RadarVoxelPreprocessor"
    assert plain["postprocess"]["core_method"] == "VoxelPostprocessor"
    assert plain["loss"]["core_method"] == "point_pillar_loss"
    assert plain["data_augment"] == []
    h = load_hypes(path)  # validation + load_radar_point_pillar_params
    rng, vox = h["preprocess"]["cav_lidar_range"], h["preprocess"]["args"]["voxel_size"]
    grid = [round((rng[i + 3] - rng[i]) / vox[i]) for i in range(3)]
    args = h["model"]["args"]
    for key in ("lidar_pillar", "radar_pillar", "pc_params"):
        if key in args:
            assert args[key]["point_pillar_scatter"]["grid_size"] == grid
    assert args["lidar_range"] == rng and args["voxel_size"] == vox
    assert h["postprocess"]["anchor_args"]["cav_lidar_range"] == rng


@pytest.mark.parametrize("name", [f"{f}_{v}" for f, vs in FAMILIES.items() for v in vs])
def test_paper_settings(name):
    h = raw("opv2v_r", *name.split("_"))
    assert h["preprocess"]["cav_lidar_range"] == [-140.0, -40.0, -4.0, 140.0, 40.0, 4.0]
    assert h["preprocess"]["args"]["voxel_size"] == [0.4, 0.4, 4.0]
    assert h["fusion"]["args"]["comm_range"] == 70.0 and h["train_params"]["max_cav"] == 5
    a = h["postprocess"]["anchor_args"]
    assert (a["l"], a["w"], a["h"], a["r"]) == (3.9, 1.6, 1.56, [0, 90])
    m = h["model"]["args"]
    if name.startswith("bm2cp"):
        assert m["img_params"]["grid_conf"]["ddiscr"] == [2.0, 50.0, 48] and m["img_params"]["grid_conf"]["mode"] == "LID"
        assert m["img_params"]["grid_conf"]["xbound"][:2] == [-140.0, 140.0]
        # BM2CP's official OPV2V recipe (opv2v_bm2cp.yaml)
        assert h["train_params"]["batch_size"] == 1 and h["train_params"]["epoches"] == 50
        assert m["img_params"]["img_downsample"] == 8 and m["img_params"]["bev_dim"] == 64
        assert h["optimizer"]["core_method"] == "Adam" and h["optimizer"]["lr"] == 0.002
        assert h["optimizer"]["args"]["weight_decay"] == 1.0e-2
        assert h["lr_scheduler"] == {"core_method": "multistep", "gamma": 0.2, "step_size": [10, 20]}
        bb = m["modality_fusion"]["bev_backbone"]
        assert (bb["layer_nums"], bb["layer_strides"], bb["num_filters"]) == ([3, 4, 5], [2, 2, 2], [64, 128, 256])
        assert (bb["upsample_strides"], bb["num_upsample_filter"]) == ([1, 2, 4], [128, 128, 128])
        assert m["modality_fusion"]["shrink_header"]["dim"] == [256]
        assert m["collaborative_fusion"]["communication"] == {}  # adaptive threshold map, no fixed threshold
        assert m["img_params"]["image_encoder"]["name"] == "efficientnet-b0"  # BM2CP's official trunk
    else:
        assert m["fusion_args"]["communication"]["thre"] == 0.01


def test_tiny_bm2cp_recipes_use_a_schedule_that_decays_within_a_short_run():
    """The tiny runs last a few epochs: multistep [10, 20] would never decay; cosine ends at lr_min."""
    for v in FAMILIES["bm2cp"]:
        s = raw("tiny", "bm2cp", v)["lr_scheduler"]
        assert s["core_method"] == "cosineannealwarm" and s["lr_min"] < raw("tiny", "bm2cp", v)["optimizer"]["lr"]


@pytest.mark.parametrize("geo", GEOS)
@pytest.mark.parametrize("var", sorted(RADAR_ONLY))
def test_radar_only_rows_drop_only_the_lidar_branch(geo, var):
    """R (R+A) = LR (LR+A) with the LiDAR switched off and its pillar branch removed: the radar branch, the Doppler
    mask, the backbone, fusion, heads, recipe and (R+A) the attention section are LR's (LR+A's) exactly."""
    lr, r = raw(geo, "where2comm", RADAR_ONLY[var]), raw(geo, "where2comm", var)
    lidar = _under(leaves(lr), "model.args.lidar_pillar")
    assert lidar and differing(lr, r) == {"name", "modality.lidar"} | lidar
    assert r["modality"] == {"lidar": False, "radar": True, "camera": False}
    assert "lidar_pillar" not in r["model"]["args"] and r["name"] == f"{geo}_where2comm_{var}"


@pytest.mark.parametrize("geo", GEOS)
def test_radar_only_a_adds_only_the_attention(geo):
    r, ra, lra = (raw(geo, "where2comm", v) for v in ("r", "r_a", "lra"))
    att = _under(leaves(ra), "model.args.attention")
    assert att and differing(r, ra) - {"name"} == att
    assert ra["model"]["args"]["attention"] == lra["model"]["args"]["attention"]  # the attention as LRA has it
    vfe = ra["model"]["args"]["radar_pillar"]["pillar_vfe"]
    assert vfe["use_velocity_mlp"] is False and ra["radar"]["history_frames"] == 0  # no Vel, no Temp
