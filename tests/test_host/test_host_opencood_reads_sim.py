"""OpenCOOD's own IntermediateFusionDataset (LiDAR) loads a dataset written by our simulator, unmodified."""
from __future__ import annotations

import os

import numpy as np
import pytest

pytestmark = pytest.mark.host

GEOM = dict(voxel_size=[0.4, 0.4, 4.0], cav_lidar_range=[-32.0, -16.0, -3.0, 32.0, 16.0, 1.0])


def _opencood_lidar_hypes(root, preprocessor: str) -> dict:
    """A hypes dict in OpenCOOD 0.1.19's own schema (as its point_pillar_intermediate_fusion.yaml), no augmentation."""
    rng = GEOM["cav_lidar_range"]
    hypes = {
        "name": "sim_format_check",
        "root_dir": os.path.join(str(root), "train"),
        "validate_dir": os.path.join(str(root), "test"),
        "train_params": {"batch_size": 1, "epoches": 1, "eval_freq": 1, "save_freq": 1, "max_cav": 5},
        # proj_first: True; OpenCOOD 0.1.19's proj_first=False path reads a params key it never sets (its bug)
        "fusion": {"core_method": "IntermediateFusionDataset", "args": {"proj_first": True}},
        "preprocess": {"core_method": preprocessor,
                       "args": {"voxel_size": GEOM["voxel_size"], "max_points_per_voxel": 32,
                                "max_voxel_train": 8000, "max_voxel_test": 8000},
                       "cav_lidar_range": rng},
        "data_augment": [],
        "postprocess": {"core_method": "VoxelPostprocessor",
                        "anchor_args": {"cav_lidar_range": rng, "l": 3.9, "w": 1.6, "h": 1.56, "r": [0, 90],
                                        "feature_stride": 2, "num": 2},
                        "target_args": {"pos_threshold": 0.6, "neg_threshold": 0.45, "score_threshold": 0.2},
                        "order": "hwl", "max_num": 100, "nms_thresh": 0.15},
        "model": {"core_method": "point_pillar_intermediate", "args": {"point_pillar_scatter": {}}},
    }
    if preprocessor == "VoxelPreprocessor":  # OpenCOOD's VoxelNet-style voxeliser takes its own keys
        vw, vh, vd = GEOM["voxel_size"]
        hypes["preprocess"]["args"] = {"voxel_size": GEOM["voxel_size"], "vw": vw, "vh": vh, "vd": vd, "T": 32}
        from opencood.hypes_yaml.yaml_utils import load_voxel_params

        return load_voxel_params(hypes)
    from opencood.hypes_yaml.yaml_utils import load_point_pillar_params

    return load_point_pillar_params(hypes)


@pytest.mark.parametrize("preprocessor", ["SpVoxelPreprocessor", "VoxelPreprocessor"])
def test_opencood_intermediate_fusion_dataset_reads_simulated_opv2v(host, tiny_opv2v, preprocessor):
    from opencood.data_utils.datasets import build_dataset
    from opencood.data_utils.datasets.intermediate_fusion_dataset import IntermediateFusionDataset

    if preprocessor == "SpVoxelPreprocessor":
        pytest.importorskip("spconv", reason="SpVoxelPreprocessor needs spconv (spconv==2.3.8 in the host venv)")
    hypes = _opencood_lidar_hypes(tiny_opv2v, preprocessor)
    ds = build_dataset(hypes, visualize=True, train=True)
    assert type(ds) is IntermediateFusionDataset
    assert len(ds) == 4  # tiny_opv2v: 1 scenario x 4 frames
    # OpenCOOD's own reader: our PCD's packed rgb comes back as intensity in column 3
    from opencood.utils.pcd_utils import pcd_to_np

    cav_dir = os.path.join(str(tiny_opv2v), "train", "scene_0000")
    cav = sorted(d for d in os.listdir(cav_dir) if os.path.isdir(os.path.join(cav_dir, d)))[0]
    pts = pcd_to_np(os.path.join(cav_dir, cav, "000000.pcd"))
    assert pts.shape[1] == 4 and pts.shape[0] > 100
    assert 0.0 <= pts[:, 3].min() and pts[:, 3].max() <= 1.0 and pts[:, 3].max() > 0.0

    batch = ds.collate_batch_train([ds[0], ds[1]])
    ego = batch["ego"]
    assert int(ego["record_len"].sum()) == 4  # 2 samples x 2 CAVs
    vox = ego["processed_lidar"]
    if preprocessor == "SpVoxelPreprocessor":
        assert vox["voxel_features"].shape[-1] == 4 and vox["voxel_features"].shape[0] > 50
        coords = vox["voxel_coords"]
    else:  # VoxelPreprocessor: {'voxel_features': (M, T, 7), 'voxel_coords': (M, 4)}
        assert vox["voxel_features"].shape[1:] == (32, 7) and vox["voxel_features"].shape[0] > 50
        coords = vox["voxel_coords"]
    coords = coords.numpy() if hasattr(coords, "numpy") else np.asarray(coords)
    assert coords.shape[1] == 4 and set(np.unique(coords[:, 0])) == {0, 1, 2, 3}
    n_obj = int(ego["object_bbx_mask"].sum())
    assert n_obj >= 1, "no GT object in range: the simulator's vehicles/poses were not read as OpenCOOD expects"
    boxes = ego["object_bbx_center"][ego["object_bbx_mask"] == 1]
    h, w, l = boxes[:, 3], boxes[:, 4], boxes[:, 5]
    assert bool(((l > w) & (h > 0.5) & (l < 20)).all()), boxes  # hwl order, vehicle-sized
    assert int(ego["label_dict"]["pos_equal_one"].sum()) >= 1
    assert ego["origin_lidar"].shape[-1] == 4
