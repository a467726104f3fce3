"""``fov: true`` (V2X-R's evaluation setting): points cropped to the ego's camera-0 field of view, boxes kept
only with points inside; the geometry helpers against hand computations."""
import glob
import os
import shutil

import numpy as np
import pytest

from data_synth import build_ds, tiny_hypes

from opencood_radar.ops.point_masks import boxes_with_points, camera_fov_mask
from opencood_radar.data.io.camera import R_OPT_FROM_BODY as _R_OPT_FROM_BODY
from opencood_radar.config.radar_schema import radar_columns
from opencood_radar.errors import ConfigError, DataError
from opencood_radar.ops.boxes import boxes_to_corners_3d
from opencood_radar.utils.transforms import x1_to_x2

W, H = 48, 32
K = np.array([[W / 2.0, 0, W / 2.0], [0, W / 2.0, H / 2.0], [0, 0, 1.0]])  # 90 deg horizontal field of view


def _forward_camera():
    B = np.eye(4)
    B[:3, :3] = _R_OPT_FROM_BODY.T  # optical -> body (x forward, y left, z up), camera at the LiDAR origin
    return B


def test_fov_mask_by_hand():
    pts = np.array([[10, 0, 0], [10, 9.9, 0], [10, 10.1, 0], [10, -9.9, 0], [-10, 0, 0], [0.0, 5, 0],
                    [10, 0, 6.6], [10, 0, 6.7]])
    # u = 24 - 24 y / x, v = 16 - 24 z / x: inside for 0 <= u < 48 and 0 <= v < 32
    want = [True, True, False, True, False, False, True, False]
    np.testing.assert_array_equal(camera_fov_mask(pts, K, _forward_camera(), W, H), want)
    # a camera turned to look left (+y) sees the point on the left, not the one ahead
    T = np.eye(4)
    T[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
    np.testing.assert_array_equal(camera_fov_mask([[10, 0, 0], [0, 10, 0]], K, T @ _forward_camera(), W, H),
                                  [False, True])
    assert camera_fov_mask(np.zeros((0, 3)), K, _forward_camera(), W, H).shape == (0,)


def test_boxes_with_points_rotated_and_orders():
    box = np.array([[5.0, 2.0, 0.0, 1.5, 2.0, 4.0, np.pi / 4]])  # hwl, rotated 45 deg
    corners = boxes_to_corners_3d(box)[0]
    inside = corners.mean(0) * 0.2 + corners[0] * 0.8  # near a corner, inside
    outside = np.array([5.0 + 2.0, 2.0 - 2.0, 0.0])  # inside the axis-aligned hull, outside the rotated box
    assert boxes_with_points(inside[None], box).tolist() == [True]
    assert boxes_with_points(outside[None], box).tolist() == [False]
    lwh = box[:, [0, 1, 2, 5, 4, 3, 6]]
    assert boxes_with_points(inside[None], lwh, "lwh").tolist() == [True]
    assert boxes_with_points(np.zeros((0, 3)), box).tolist() == [False]
    with pytest.raises(ValueError, match="box order"):
        boxes_with_points(inside[None], box, "whl")


def test_dataset_crops_points_and_boxes_to_the_ego_camera(synth_root):
    full = build_ds(tiny_hypes(synth_root["split_dir"], proj_first=True))
    fov = build_ds(tiny_hypes(synth_root["split_dir"], proj_first=True, fov=True))
    K0, E0, W0, H0 = fov.ego_camera0_fov(fov.scenarios[0], fov.scenarios[0].cavs[0], fov.scenarios[0].timestamps[1])
    a, b = full[1]["ego"], fov[1]["ego"]
    assert set(b["object_ids"]) < set(a["object_ids"]) and 7 in b["object_ids"]  # the target ahead is kept
    for key in ("processed_lidar", "processed_radar"):
        n_full = sum(int(v["voxel_num_points"].sum()) for v in a[key])
        n_fov = sum(int(v["voxel_num_points"].sum()) for v in b[key])
        assert 0 < n_fov < n_full
        xyz_cols = [0, 1, 2] if key == "processed_lidar" else radar_columns().xyz
        for v in b[key]:  # proj_first: every remaining point is in the ego frame and seen by its camera 0
            f, n = v["voxel_features"], v["voxel_num_points"]
            pts = f[np.arange(f.shape[1])[None, :] < n[:, None]][:, xyz_cols]
            assert camera_fov_mask(pts, K0, E0, W0, H0).all()
    # every kept box holds a point, every dropped box does not
    pts = []
    for v in b["processed_lidar"] + b["processed_radar"]:
        f, n = v["voxel_features"], v["voxel_num_points"]
        pts.append(f[np.arange(f.shape[1])[None, :] < n[:, None]][:, :3])
    kept = b["object_bbx_center"][b["object_bbx_mask"] > 0]
    assert boxes_with_points(np.concatenate(pts), kept).all()
    assert fov.issues.get("fov_dropped_points") > 0 and fov.issues.get("fov_dropped_boxes") > 0


def test_fov_in_each_agents_frame_uses_the_projection_pose(synth_root):
    """Without proj_first the points stay in each agent's frame; the crop is still the ego camera's view."""
    fov = build_ds(tiny_hypes(synth_root["split_dir"], fov=True))
    s = fov[2]["ego"]
    sc = fov.scenarios[0]
    K0, E0, W0, H0 = fov.ego_camera0_fov(sc, sc.cavs[0], sc.timestamps[2])
    poses = s["lidar_pose"]
    for i, v in enumerate(s["processed_lidar"]):
        f, n = v["voxel_features"], v["voxel_num_points"]
        pts = f[np.arange(f.shape[1])[None, :] < n[:, None]][:, :3].astype(np.float64)
        T = x1_to_x2(poses[i], poses[0])
        assert camera_fov_mask(pts @ T[:3, :3].T + T[:3, 3], K0, E0, W0, H0).all()


def test_fov_errors(synth_root, tmp_path):
    with pytest.raises(ConfigError, match="fov: expected true or false"):
        build_ds(tiny_hypes(synth_root["split_dir"], fov="yes"))
    split = str(tmp_path / "nocam")
    shutil.copytree(synth_root["split_dir"], split)
    for p in glob.glob(os.path.join(split, "*", "*", "*_camera0.png")):
        os.remove(p)
    ds = build_ds(tiny_hypes(split, fov=True))
    with pytest.raises(DataError, match="_camera0.png: not found; fov: true reads the camera-0 image size"):
        ds[0]
