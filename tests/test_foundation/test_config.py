import copy

import pytest
import yaml

from opencood_radar.config import compute_grid_size, load_hypes, parse_hypes
from opencood_radar.errors import ConfigError

BASE = {
    "name": "t",
    "yaml_parser": "load_radar_point_pillar_params",
    "train_params": {"batch_size": 2, "epoches": 3, "eval_freq": 1, "save_freq": 1, "max_cav": 5},
    "fusion": {"core_method": "RadarIntermediateFusionDataset", "args": {"proj_first": False}},
    "preprocess": {
        "core_method": "RadarVoxelPreprocessor",
        "args": {"voxel_size": [0.4, 0.4, 4], "max_points_per_voxel": 32, "max_voxel_train": 32000,
                 "max_voxel_test": 70000},
        "cav_lidar_range": [-140, -40, -4, 140, 40, 4],
    },
    "postprocess": {
        "core_method": "VoxelPostprocessor",
        "anchor_args": {"cav_lidar_range": [-140, -40, -4, 140, 40, 4], "l": 3.9, "w": 1.6, "h": 1.56,
                        "r": [0, 90], "feature_stride": 2, "num": 2},
        "target_args": {"pos_threshold": 0.6, "neg_threshold": 0.45, "score_threshold": 0.2},
        "order": "hwl", "max_num": 100, "nms_thresh": 0.15,
    },
    "model": {"core_method": "point_pillar_where2comm_radar",
              "args": {"lidar": {"point_pillar_scatter": {"num_features": 64}}, "radar": {"grid_size": None}}},
    "loss": {"core_method": "point_pillar_loss", "args": {}},
    "optimizer": {"core_method": "Adam", "lr": 0.002, "args": {"eps": 1e-10}},
}


def write(tmp_path, hypes, text=None):
    p = tmp_path / "x.yaml"
    p.write_text(text if text is not None else yaml.safe_dump(hypes))
    return str(p)


def test_grid_and_anchor_sizes_paper_geometry(tmp_path):
    h = load_hypes(write(tmp_path, BASE))
    assert list(compute_grid_size([-140, -40, -4, 140, 40, 4], [0.4, 0.4, 4])) == [700, 200, 2]
    assert h["model"]["args"]["lidar"]["point_pillar_scatter"]["grid_size"] == [700, 200, 2]
    assert h["model"]["args"]["radar"]["grid_size"] == [700, 200, 2]
    a = h["postprocess"]["anchor_args"]
    assert (a["W"], a["H"], a["D"]) == (350, 100, 2)
    assert h["__file__"].endswith("x.yaml")


def test_scientific_floats_read_as_numbers(tmp_path):
    text = yaml.safe_dump(BASE).replace("lr: 0.002", "lr: 2e-3")
    assert "2e-3" in text
    h = load_hypes(write(tmp_path, BASE, text))
    assert h["optimizer"]["lr"] == pytest.approx(0.002)


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda h: h["preprocess"]["args"].__setitem__("voxel_size", [0.4, 0.4]),
         "preprocess.args.voxel_size: expected 3 numbers, got 2"),
        (lambda h: h["preprocess"].__setitem__("cav_lidar_range", [1, 0, 0, 0, 1, 1]),
         "preprocess.cav_lidar_range: expected [xmin"),
        (lambda h: h["train_params"].__setitem__("batch_size", "two"),
         "train_params.batch_size: expected an integer"),
        (lambda h: h["postprocess"].__setitem__("order", "xyz"), "postprocess.order: expected one of"),
        (lambda h: h["postprocess"]["anchor_args"].__setitem__("num", 3),
         "postprocess.anchor_args.num: expected the number of anchor yaws"),
        (lambda h: h["model"].pop("core_method"), "model.core_method: missing"),
        (lambda h: h["preprocess"]["args"].__setitem__("voxel_size", [0.3, 0.4, 4]),
         "preprocess.args.voxel_size: expected a voxel size that divides"),
        (lambda h: h.__setitem__("yaml_parser", "eval_me"), "yaml_parser: unknown parser 'eval_me'"),
    ],
)
def test_validation_messages_name_file_and_key(tmp_path, mutate, message):
    h = copy.deepcopy(BASE)
    mutate(h)
    path = write(tmp_path, h)
    with pytest.raises(ConfigError) as exc:
        load_hypes(path)
    assert str(exc.value).startswith(path + ": ")
    assert message in str(exc.value)


def test_missing_file_and_bad_yaml(tmp_path):
    with pytest.raises(ConfigError, match="no such hypes file"):
        load_hypes(str(tmp_path / "nope.yaml"))
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_hypes(write(tmp_path, None, "a: [1, 2"))


def test_parse_hypes_does_not_mutate_input():
    h = copy.deepcopy(BASE)
    out = parse_hypes(h, "mem")
    assert "grid_size" not in h["model"]["args"]["lidar"]["point_pillar_scatter"]
    assert out["model"]["args"]["lidar"]["point_pillar_scatter"]["grid_size"] == [700, 200, 2]


# -- top level and booleans ---------------------------------------------------------------------
from opencood_radar.config import TOP_LEVEL_KEYS, read_yaml, validate_booleans, validate_top_level  # noqa: E402
from opencood_radar.config.hypes_files import hypes_groups, shipped_hypes  # noqa: E402


@pytest.mark.parametrize("typo, meant", [("modalty", "modality"), ("wild_settings", "wild_setting"),
                                         ("lr_schedular", "lr_scheduler"), ("postprocesss", "postprocess")])
def test_top_level_typo_names_key_and_suggests(tmp_path, typo, meant):
    h = copy.deepcopy(BASE)
    h[typo] = {"x": 1}
    path = write(tmp_path, h)
    with pytest.raises(ConfigError) as exc:
        load_hypes(path)
    msg = str(exc.value)
    assert msg.startswith(f"{path}: {typo}: unknown top-level key; did you mean {meant!r}?"), msg
    assert "extras" in msg


def test_top_level_unknown_without_close_match_lists_known():
    with pytest.raises(ConfigError, match=r"zzz: unknown top-level key; known keys: .*train_params"):
        validate_top_level({"zzz": 1}, "mem")


def test_extras_and_private_keys_allowed():
    validate_top_level({"extras": {"anything": "false", "n": 3}, "__file__": "x", "name": "a"}, "mem")
    validate_booleans({"extras": {"flag": "false"}}, "mem")  # user keys are not ours to judge
    with pytest.raises(ConfigError, match="extras: expected a mapping"):
        validate_top_level({"extras": [1, 2]}, "mem")
    validate_top_level({"mine": 1}, "mem", extra_keys=("mine",))


@pytest.mark.parametrize("path, value", [
    ("modality.radar", "false"), ("fusion.args.proj_first", "false"), ("modality.lidar", "True"),
    ("fusion.args.proj_first", 0), ("model.args.lidar.pillar_vfe.use_norm", "yes"),
])
def test_booleans_must_be_booleans(tmp_path, path, value):
    h = copy.deepcopy(BASE)
    h["modality"] = {"lidar": True, "radar": True, "camera": False}
    node = h
    *head, last = path.split(".")
    for k in head:
        node = node.setdefault(k, {})
    node[last] = value
    p = write(tmp_path, h)
    with pytest.raises(ConfigError) as exc:
        load_hypes(p)
    assert f"{p}: {path}: expected a boolean true / false" in str(exc.value)


def test_quoted_true_false_anywhere_is_an_error():
    with pytest.raises(ConfigError, match=r"wild_setting.custom: .*got the string 'False'"):
        validate_booleans({"wild_setting": {"custom": "False"}}, "mem")
    validate_booleans({"camera": {"depth_source": "lidar"}, "modality": {"radar": False}}, "mem")


def test_every_shipped_yaml_still_loads():
    n = 0
    for group in hypes_groups():
        for path in shipped_hypes(group).values():
            load_hypes(path)
            n += 1
    assert n >= 22


def test_official_style_top_level_keys_are_known():
    """OpenCOOD / Where2comm / BM2CP top-level keys (our fixtures of their structure) stay valid."""
    import os
    from opencood_radar.config import FOREIGN_TOP_LEVEL_KEYS

    fx = os.path.join(os.path.dirname(__file__), "..", "test_tools", "fixtures")
    for f in sorted(os.listdir(fx)):
        if f.endswith(".yaml"):
            h = read_yaml(os.path.join(fx, f))
            foreign = sorted(set(h) & set(FOREIGN_TOP_LEVEL_KEYS))
            if foreign:  # V2X-R's weather-simulation switches: refused with what to use instead
                keys = "|".join(foreign)
                with pytest.raises(ConfigError, match=rf"({keys}): V2X-R's .* lidar.file_name .* reference_lidar"):
                    validate_top_level(h, f)
                h = {k: v for k, v in h.items() if k not in FOREIGN_TOP_LEVEL_KEYS}
            validate_top_level(h, f)
    for k in ("name", "root_dir", "validate_dir", "test_dir", "yaml_parser", "train_params", "fusion",
              "preprocess", "data_augment", "postprocess", "model", "loss", "optimizer", "lr_scheduler",
              "wild_setting", "comm_range", "noise_setting", "data_dir", "device", "train"):
        assert k in TOP_LEVEL_KEYS
