"""Frame-yaml validation (poses, extrinsics, intrinsics, speed must be finite and well shaped) and the shared
dataset base class."""
from __future__ import annotations

import math
import os

import numpy as np
import pytest
import yaml

from opencood_radar.data.io import frame_yaml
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
    from opencood_radar.data.fusion.base import RadarDatasetBase
    from opencood_radar.data.fusion.intermediate import RadarIntermediateFusionDataset
    from opencood_radar.data.sources.truckscenes import TruckScenesDataset

    for cls in (RadarIntermediateFusionDataset, TruckScenesDataset):
        assert issubclass(cls, RadarDatasetBase)
        for name in ("collate_batch_train", "collate_batch_test", "post_process", "anchor_box", "pad_boxes",
                     "_augment", "set_epoch"):
            assert name not in cls.__dict__, f"{cls.__name__} redefines {name}"


def test_slim_keys_read_equals_the_full_read(tiny_opv2v, tmp_path):
    """read_frame_yaml_keys parses only the kept top-level blocks and gives exactly the full read's subset,
    on every simulated frame and on hand-made edge cases (aliases, flow style, missing lidar_pose)."""
    import glob

    from opencood_radar.data.io.frame_yaml import read_frame_yaml, read_frame_yaml_keys

    keep = {"lidar_pose", "true_ego_pos", "ego_speed", "true_ego_velocity", "RSU"}
    files = sorted(glob.glob(os.path.join(str(tiny_opv2v), "*", "*", "*", "*.yaml")))
    files = [f for f in files if os.path.basename(f)[:-5].isdigit()]
    assert len(files) >= 8
    for f in files:
        full = {k: v for k, v in read_frame_yaml(f).items() if k in keep or k.startswith("radar")}
        assert read_frame_yaml_keys(f, keep) == full, f
    cases = {
        "alias.yaml": "a: &p [1, 2, 3, 0, 0, 0]\nlidar_pose: [0, 0, 0, 0, 0, 0]\nradar0: {cords: *p}\n",
        "flow.yaml": "{lidar_pose: [0, 0, 0, 0, 0, 0], ego_speed: 3.0, vehicles: {}}\n",
        "doc.yaml": "---\nlidar_pose: [1, 2, 3, 0, 90, 0]\nvehicles:\n  12: {angle: [0, 0, 0]}\nego_speed: 1.5\n",
    }
    for name, text in cases.items():
        p = tmp_path / name
        p.write_text(text)
        full = {k: v for k, v in read_frame_yaml(str(p)).items() if k in keep or k.startswith("radar")}
        assert read_frame_yaml_keys(str(p), keep) == full, name
    bad = tmp_path / "nopose.yaml"
    bad.write_text("ego_speed: 1.0\nvehicles: {}\n")
    with pytest.raises(DataError, match="lidar_pose"):
        read_frame_yaml_keys(str(bad), keep)
