"""register_opencood(): OpenCOOD's own factories reach our parts; OpenCOOD's own parts keep working."""
from __future__ import annotations

import subprocess
import sys

import pytest

pytestmark = pytest.mark.host

LOSS_ARGS = {"cls_weight": 1.0, "reg": 2.0}


def test_models_and_losses_resolve_through_opencood_importlib_rule(host):
    import importlib

    from opencood.tools import train_utils

    from opencood_radar.registry import MODELS

    for core, name in (("point_pillar_where2comm_radar", "PointPillarWhere2commRadar"),
                       ("point_pillar_bm2cp_radar", "PointPillarBm2cpRadar"),
                       ("point_pillar_radar", "PointPillarRadar")):
        cls = MODELS.get(name)
        assert host.models[core] is cls
        mod = importlib.import_module(f"opencood.models.{core}")
        matches = [v for k, v in vars(mod).items() if k.lower() == core.replace("_", "")]
        assert matches == [cls]
    from opencood_radar.loss import PointPillarLoss as OurLoss

    crit = train_utils.create_loss({"loss": {"core_method": "radar_point_pillar_loss", "args": LOSS_ARGS}})
    assert isinstance(crit, OurLoss)


def test_opencood_own_parts_are_not_shadowed(host):
    from opencood.data_utils.datasets import build_dataset  # noqa: F401
    from opencood.data_utils.post_processor import build_postprocessor
    from opencood.data_utils.post_processor.voxel_postprocessor import VoxelPostprocessor as OCPost
    from opencood.loss.point_pillar_loss import PointPillarLoss as OCLoss
    from opencood.tools import train_utils

    crit = train_utils.create_loss({"loss": {"core_method": "point_pillar_loss", "args": LOSS_ARGS}})
    assert type(crit) is OCLoss
    anchor = {"core_method": "VoxelPostprocessor", "anchor_args": {"cav_lidar_range": [-8, -8, -3, 8, 8, 1], "l": 3.9,
                                                                "w": 1.6, "h": 1.56, "r": [0, 90], "num": 2},
              "target_args": {}, "order": "hwl", "max_num": 10, "nms_thresh": 0.15}
    assert type(build_postprocessor(anchor, False)) is OCPost
    from opencood.hypes_yaml import yaml_utils

    assert yaml_utils.load_point_pillar_params.__module__ == "opencood.hypes_yaml.yaml_utils"
    assert "radar_load_point_pillar_params" in host.yaml_parsers
    assert host.postprocessors.keys() >= {"RadarVoxelPostprocessor"}
    assert "VoxelPostprocessor" not in host.postprocessors


def test_builders_wrapped_once_and_rebound_in_tools(host):
    import opencood.data_utils.datasets as ds
    import opencood.data_utils.pre_processor as pre
    import opencood.tools.train as oc_train

    from opencood_radar.host import register_opencood

    wrapper = ds.build_dataset
    assert oc_train.build_dataset is wrapper  # name bound by `from ... import build_dataset`
    original = wrapper.__wrapped__
    assert original.__module__ == "opencood.data_utils.datasets" and not hasattr(original, "radar_table")
    again = register_opencood()
    assert ds.build_dataset is wrapper and wrapper.__wrapped__ is original  # idempotent: no double wrap
    assert again.as_table() == host.as_table()
    assert set(ds.__all__) >= {"IntermediateFusionDataset", "LateFusionDataset", "EarlyFusionDataset",
                               "RadarIntermediateFusionDataset"}
    assert "RadarVoxelPreprocessor" in pre.__all__ and "SpVoxelPreprocessor" in pre.__all__
    from opencood_radar.registry import RegistryError

    with pytest.raises(RegistryError, match="NoSuchDataset.*IntermediateFusionDataset.*RadarIntermediateFusionDataset"):
        ds.build_dataset({"fusion": {"core_method": "NoSuchDataset"}}, False, True)


def test_preprocessor_through_opencood_builder(host):
    import numpy as np
    from opencood.data_utils.pre_processor import build_preprocessor

    from opencood_radar.data.voxel_preprocessor import RadarVoxelPreprocessor

    cfg = {"core_method": "RadarVoxelPreprocessor",
           "args": {"voxel_size": [0.8, 0.8, 4.0], "max_points_per_voxel": 4, "max_voxel_train": 100,
                    "max_voxel_test": 100},
           "cav_lidar_range": [-8.0, -8.0, -4.0, 8.0, 8.0, 4.0]}
    pp = build_preprocessor(cfg, True)
    assert isinstance(pp, RadarVoxelPreprocessor)
    pts = np.array([[1.0, 1.0, 0.0, 0.5], [1.1, 1.1, 0.1, 0.2], [-5.0, 3.0, 0.0, 0.1]], np.float32)
    out = pp.preprocess(pts)
    assert out["voxel_features"].shape[0] == 2 and int(np.asarray(out["voxel_num_points"]).sum()) == 3


def test_yaml_parser_by_name_through_load_yaml(host, tiny_yaml):
    """OpenCOOD's load_yaml runs our parser by name; its grid and anchor grid match OpenCOOD's own parser's."""
    import copy

    import yaml
    from opencood.data_utils.post_processor.voxel_postprocessor import VoxelPostprocessor as OCPost
    from opencood.hypes_yaml.yaml_utils import load_point_pillar_params, load_yaml

    from opencood_radar.registry import build_postprocessor

    path = tiny_yaml("where2comm_lra.yaml")
    ours = load_yaml(path)
    assert ours["yaml_parser"] == "load_radar_point_pillar_params"
    grid = ours["model"]["args"]["lidar_pillar"]["point_pillar_scatter"]["grid_size"]
    with open(path) as fh:
        raw = yaml.safe_load(fh)
    oc = copy.deepcopy(raw)
    oc["model"]["args"]["point_pillar_scatter"] = {}
    oc = load_point_pillar_params(oc)  # OpenCOOD's own parser on the same file
    assert [int(v) for v in grid] == [int(v) for v in oc["model"]["args"]["point_pillar_scatter"]["grid_size"]]
    assert [int(v) for v in grid] == [80, 40, 2]  # (64 / 0.8, 32 / 0.8, 8 / 4)
    a_ours = build_postprocessor(ours["postprocess"], False).generate_anchor_box()
    a_oc = OCPost(oc["postprocess"], False).generate_anchor_box()
    assert a_ours.shape == a_oc.shape == (20, 40, 2, 7)  # (H, W) = grid / feature_stride 2, 2 yaws


def test_registration_before_opencood_tools_import(tmp_path):
    """In a fresh process: register first, import OpenCOOD's tools after: they bind our builder."""
    code = ("import opencood_radar.host as h; h.register_opencood(); import opencood.tools.train as t, "
            "opencood.tools.inference as i, opencood.data_utils.datasets as d; "
            "assert t.build_dataset is d.build_dataset is i.build_dataset and hasattr(d.build_dataset, 'radar_table')")
    try:
        import opencood  # noqa: F401
    except ImportError as exc:
        pytest.skip(f"opencood not importable: {exc}")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


def test_clear_error_without_opencood(monkeypatch, capsys):
    """Runs in every venv: with `opencood` made unimportable, the error names the install command."""
    from opencood_radar.host import opencood as host_mod

    for name in [m for m in sys.modules if m == "opencood" or m.startswith("opencood.")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "opencood", None)  # makes `import opencood` raise ImportError
    with pytest.raises(ImportError, match=r"install_opencood_host\.sh.*opencoodx==0\.1\.19"):
        host_mod.register_opencood()
    from opencood_radar.tools.cli import main

    assert main(["host-train", "--hypes_yaml", "x.yaml"]) == 2
    err = capsys.readouterr().err
    assert "could not be imported" in err and "install_opencood_host.sh" in err


def test_postprocessor_through_opencood_builder(host, tiny_yaml, opencood_hypes):
    from opencood.data_utils.post_processor import build_postprocessor

    from opencood_radar.registry import POSTPROCESSORS

    post = dict(opencood_hypes(tiny_yaml("where2comm_lr.yaml"))["postprocess"], core_method="RadarVoxelPostprocessor")
    pp = build_postprocessor(post, False)
    assert type(pp) is POSTPROCESSORS.get("VoxelPostprocessor")
    assert pp.generate_anchor_box().shape == (20, 40, 2, 7)
