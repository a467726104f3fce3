import copy

import pytest

BASE = {
    "core_method": "VoxelPostprocessor",
    "anchor_args": {
        "cav_lidar_range": [-20.0, -8.0, -3.0, 20.0, 8.0, 1.0],
        "l": 3.9, "w": 1.6, "h": 1.56, "r": [0, 90], "feature_stride": 2, "num": 2,
        "W": 50, "H": 20, "D": 1,
    },
    "target_args": {"pos_threshold": 0.6, "neg_threshold": 0.45, "score_threshold": 0.2},
    "order": "hwl",
    "max_num": 20,
    "nms_thresh": 0.15,
}


@pytest.fixture
def params():
    return copy.deepcopy(BASE)


@pytest.fixture
def pp(params):
    from opencood_radar.postprocess import VoxelPostprocessor

    return VoxelPostprocessor(params, train=True)
