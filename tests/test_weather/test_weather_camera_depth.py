"""Camera weather without the simulator's depth maps: depth from the LiDAR projected into the image."""
import os
import shutil

import numpy as np
import pytest
import yaml

from opencood_radar.weather.convert import convert_dataset
from opencood_radar.weather.depth import densify_depth, lidar_depth_map, project_lidar_depth


def test_projection_of_a_point_ahead_lands_on_the_principal_point():
    K = np.array([[50.0, 0, 20.0], [0, 50.0, 15.0], [0, 0, 1]])
    E = np.eye(4)                                       # camera body = LiDAR frame (x forward)
    pts = np.array([[10.0, 0.0, 0.0, 1.0], [5.0, 0.0, 0.0, 1.0], [-3.0, 0.0, 0.0, 1.0]])
    d = project_lidar_depth(pts, E, K, 30, 40)
    assert d[15, 20] == 5.0                             # nearest of the two on the axis wins; the one behind is dropped
    assert np.count_nonzero(d) == 1
    # a point left of the axis (y > 0) projects left of the principal point, above it when z > 0
    d2 = project_lidar_depth(np.array([[10.0, 2.0, 1.0, 0.0]]), E, K, 30, 40)
    v, u = np.argwhere(d2)[0]
    assert u == int(np.floor(20 - 50 * 2 / 10)) and v == int(np.floor(15 - 50 * 1 / 10))


def test_densify_fills_small_holes_keeps_returns_and_gives_the_sky_max_depth():
    sparse = np.zeros((20, 20))
    sparse[10, 5], sparse[10, 7] = 8.0, 12.0
    dense = densify_depth(sparse, fill_px=1, sky_depth=150.0)
    assert dense[10, 5] == 8.0 and dense[10, 7] == 12.0          # measured pixels never change
    assert dense[10, 6] == 8.0                                   # hole between them: the nearer neighbour
    assert dense[0, 0] == 150.0 and dense[10, 15] == 150.0       # far from any return: max-depth sky
    with pytest.raises(ValueError):
        densify_depth(sparse, fill_px=-1)
    with pytest.raises(KeyError, match="camera3"):
        lidar_depth_map(np.zeros((1, 4)), {"camera0": {}}, 3, 4, 4)


def _copy_without_depth(root, dst):
    shutil.copytree(root, dst)
    removed = 0
    for base, _, files in os.walk(dst):
        for f in files:
            if f.endswith("_depth.npy"):
                os.remove(os.path.join(base, f))
                removed += 1
    return removed


def test_converter_on_simulated_data_without_depth_maps_uses_the_lidar_route(tiny_opv2v, tmp_path):
    src = str(tmp_path / "nodepth")
    assert _copy_without_depth(str(tiny_opv2v), src) > 0
    dst = str(tmp_path / "fog")
    s = convert_dataset(src, dst, "fog", progress=False)
    assert not s.failed and s.converted == s.total > 0
    man = yaml.safe_load(open(os.path.join(dst, "weather_manifest.yaml")))
    assert man["complete"] and man["camera_weather"] == "on"
    n_img = sum(f.endswith(".png") and "_camera" in f for _, _, fs in os.walk(src) for f in fs)
    assert man["camera_routes"] == {"lidar_projection": n_img}
    # the same data with its depth maps takes the depth-map route; camera weather off copies the images
    s2 = convert_dataset(str(tiny_opv2v), str(tmp_path / "fog_depth"), "fog", progress=False)
    assert s2.camera_routes == {"depth_map": n_img}
    s3 = convert_dataset(src, str(tmp_path / "off"), "fog", camera_weather="off", progress=False)
    assert s3.camera_routes == {"off": n_img} and not s3.failed
    some = next(os.path.join(b, f) for b, _, fs in os.walk(src) for f in sorted(fs) if f.endswith("_camera0.png"))
    rel = os.path.relpath(some, src)
    assert open(os.path.join(tmp_path / "off", rel), "rb").read() == open(some, "rb").read()
    assert open(os.path.join(dst, rel), "rb").read() != open(some, "rb").read()


def test_lidar_depth_agrees_with_the_simulator_depth_where_both_exist(tiny_opv2v):
    """Sanity of the calibration convention: on measured pixels the LiDAR depth is the rendered depth."""
    from PIL import Image
    from opencood_radar.weather.pcd import read_points
    root = str(tiny_opv2v)
    cav_dir = next(b for b, _, fs in sorted(os.walk(root)) if "000000.pcd" in fs and "000000_camera0_depth.npy" in fs)
    meta = yaml.safe_load(open(os.path.join(cav_dir, "000000.yaml")))
    pts = read_points(os.path.join(cav_dir, "000000.pcd"))
    errs = []
    for cam in range(4):
        true = np.load(os.path.join(cav_dir, f"000000_camera{cam}_depth.npy")).astype(np.float64)
        h, w = np.asarray(Image.open(os.path.join(cav_dir, f"000000_camera{cam}.png"))).shape[:2]
        calib = meta[f"camera{cam}"]
        sparse = project_lidar_depth(pts, calib["extrinsic"], calib["intrinsic"], h, w)
        both = (sparse > 0) & (true > 0)
        if both.sum() >= 20:
            errs.append(np.median(np.abs(sparse[both] - true[both]) / true[both]))
    assert errs, "no camera saw LiDAR returns"
    assert float(np.median(errs)) < 0.05
