"""Frame-yaml validation (poses, extrinsics, intrinsics, speed must be finite and well shaped) and the shared
dataset base class."""
from __future__ import annotations

import math

import numpy as np
import pytest
import yaml

from opencood_radar.data import frame_yaml, layout
from opencood_radar.errors import DataError

POSE = [1.0, 2.0, 1.8, 0.0, 30.0, 0.0]


def _frame(**kw):
    d = {"lidar_pose": list(POSE), "ego_speed": 10.0, "true_ego_pos": list(POSE),
         "radar0": {"extrinsic": np.eye(4).tolist(), "cords": list(POSE)},
         "camera1": {"extrinsic": np.eye(4).tolist(), "intrinsic": np.eye(3).tolist(), "cords": list(POSE)}}
    d.update(kw)
    return d


def test_good_frame_passes_and_reads_back(tmp_path):
    p = tmp_path / "000000.yaml"
    p.write_text(yaml.safe_dump(_frame()))
    assert frame_yaml.read_frame_yaml(str(p))["lidar_pose"] == POSE
    assert layout.read_frame_yaml is frame_yaml.read_frame_yaml  # old import path kept


@pytest.mark.parametrize("key,value,match", [
    ("lidar_pose", [1.0, math.nan, 0, 0, 0, 0], r"lidar_pose: .*entry 1 is nan"),
    ("lidar_pose", [1.0, 2.0, 3.0], r"lidar_pose: expected \[x, y, z, roll, yaw, pitch\]"),
    ("lidar_pose", [1.0, 2.0, 3.0, 0, "a", 0], r"lidar_pose: .*entry 4 is 'a'"),
    ("true_ego_pos", [math.inf, 0, 0, 0, 0, 0], r"true_ego_pos: .*entry 0 is inf"),
    ("radar_pose", [0, 0, 0, 0, math.nan, 0], r"radar_pose: .*entry 4"),
    ("ego_speed", math.nan, r"ego_speed: expected a finite number"),
    ("radar0", {"extrinsic": [[1, 0, 0, 0]] * 3}, r"radar0.extrinsic: expected a 4x4 matrix"),
    ("radar2", {"extrinsic": [[1, 0, 0, math.nan], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]},
     r"radar2.extrinsic: expected finite numbers; entry \[0\]\[3\] is nan"),
    ("camera1", {"intrinsic": [[1, 0, 0], [0, 1, 0], [0, 0, math.inf]]}, r"camera1.intrinsic: .*\[2\]\[2\] is inf"),
    ("camera0", {"cords": [0, 0, 0, 0, 0, math.nan]}, r"camera0.cords"),
])
def test_bad_values_are_data_errors_naming_file_and_key(tmp_path, key, value, match):
    p = tmp_path / "000007.yaml"
    p.write_text(yaml.safe_dump(_frame(**{key: value})))
    with pytest.raises(DataError, match="000007.yaml: " + match):
        frame_yaml.read_frame_yaml(str(p))


def test_missing_lidar_pose_and_unparsable(tmp_path):
    p = tmp_path / "1.yaml"
    p.write_text(yaml.safe_dump({"ego_speed": 1.0}))
    with pytest.raises(DataError, match="at least 'lidar_pose'"):
        frame_yaml.read_frame_yaml(str(p))
    p.write_text("lidar_pose: [1, 2\n")
    with pytest.raises(DataError, match="cannot parse frame yaml"):
        frame_yaml.read_frame_yaml(str(p))
    with pytest.raises(FileNotFoundError):
        frame_yaml.read_frame_yaml(str(tmp_path / "none.yaml"))


def test_datasets_share_one_base_class():
    from opencood_radar.data.base_dataset import RadarDatasetBase
    from opencood_radar.data.radar_fusion_dataset import RadarIntermediateFusionDataset
    from opencood_radar.data.truckscenes_dataset import TruckScenesDataset

    for cls in (RadarIntermediateFusionDataset, TruckScenesDataset):
        assert issubclass(cls, RadarDatasetBase)
        for name in ("collate_batch_train", "collate_batch_test", "post_process", "anchor_box", "pad_boxes",
                     "_augment", "set_epoch"):
            assert name not in cls.__dict__, f"{cls.__name__} redefines {name}"
