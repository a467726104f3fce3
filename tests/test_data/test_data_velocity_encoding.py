"""radar.velocity_encoding (auto | mps | flag) and radar_pose, on V2X-R-like fixtures written here.

V2X-R's ``<ts>_radar.pcd`` has ``FIELDS x y z rgb``; its 4th value is a 0/1 dynamic flag stored in the
packed colour (read as R / 255), not a Doppler speed."""
import warnings

import numpy as np
import pytest

from opencood_radar.data.io.issues import DataIssues
from opencood_radar.data.io.radar import RadarScan, build_radar_reader, radar_reader_from_config
from opencood_radar.data.io.pcd import write_pcd
from opencood_radar.errors import CorruptFileError, DataError


def _packed_red(values01):
    r = np.round(np.clip(values01, 0, 1) * 255).astype(np.uint32)
    return (r << np.uint32(16)).view(np.float32)


def _v2xr_frame(d, ts, flags, seed=0):
    """One V2X-R-like radar file: x y z rgb, rgb's red channel = 255 * flag."""
    rng = np.random.default_rng(seed)
    n = len(flags)
    xyz = rng.uniform(-40, 40, (n, 3)).astype(np.float32)
    write_pcd(str(d / f"{ts}_radar.pcd"), [xyz[:, 0], xyz[:, 1], xyz[:, 2], _packed_red(np.asarray(flags, float))],
              ("x", "y", "z", "rgb"), (np.float32,) * 4)
    return xyz


def _speed_pcd(d, ts, speeds, field="doppler"):
    n = len(speeds)
    x = np.linspace(1, 20, n).astype(np.float32)
    write_pcd(str(d / f"{ts}_radar.pcd"), [x, x, x, np.asarray(speeds, np.float32)], ("x", "y", "z", field))


def _flag_warnings(rec):
    return [w for w in rec if "dynamic flag" in str(w.message)]


def test_v2xr_like_colour_flag_is_detected_once_per_dataset(tmp_path):
    flags = [[0, 0, 1, 0, 1], [0, 0, 0], [1, 0]]
    for k, f in enumerate(flags):
        _v2xr_frame(tmp_path, f"{k:06d}", f, seed=k)
    reader = build_radar_reader("pcd")  # velocity_encoding defaults to auto
    issues = DataIssues()
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        scans = [reader(str(tmp_path), f"{k:06d}", {}, issues) for k in range(len(flags))]
    assert len(_flag_warnings(rec)) == 1
    assert "read as a 0/1 dynamic flag" in str(_flag_warnings(rec)[0].message)
    for s, f in zip(scans, flags):
        assert s.velocity_encoding == "flag" and not s.velocity_available
        np.testing.assert_array_equal(s.points[:, 3], np.asarray(f, np.float32))  # exactly 0.0 / 1.0
        np.testing.assert_array_equal(s.dynamic_flag(), np.asarray(f, bool))
    # the all-zero frame in the middle reads as a flag too (the dataset decided on the first frame)
    assert scans[1].velocity_encoding == "flag"


def test_colour_channel_values_between_0_and_1_are_thresholded(tmp_path):
    # users report values in [0, 0.97] read through the colour channel: >= 0.5 is dynamic
    _v2xr_frame(tmp_path, "000000", [0.0, 0.2, 0.49, 0.51, 248 / 255])
    with pytest.warns(UserWarning, match="dynamic flag"):
        s = build_radar_reader("pcd")(str(tmp_path), "000000", {})
    np.testing.assert_array_equal(s.points[:, 3], [0, 0, 0, 1, 1])


def test_binary_values_in_a_speed_named_field_are_a_flag_in_auto(tmp_path):
    _speed_pcd(tmp_path, "000000", [0, 1, 0, 0, 1])
    with pytest.warns(UserWarning, match="all values in \\{0, 1\\}"):
        s = build_radar_reader("pcd")(str(tmp_path), "000000", {})
    assert s.velocity_encoding == "flag"


def test_real_speeds_stay_mps_without_warning(tmp_path):
    _speed_pcd(tmp_path, "000000", [-3.5, 0.0, 12.25, 0.4])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        s = build_radar_reader("pcd")(str(tmp_path), "000000", {}, DataIssues())
    assert s.velocity_encoding == "mps" and s.velocity_available and s.dynamic_flag() is None
    np.testing.assert_allclose(s.points[:, 3], [-3.5, 0.0, 12.25, 0.4])


def test_all_zero_scan_decides_nothing(tmp_path):
    _speed_pcd(tmp_path, "000000", [0.0, 0.0])
    _speed_pcd(tmp_path, "000001", [2.5, -1.0])
    r = build_radar_reader("pcd")
    assert r(str(tmp_path), "000000", {}).velocity_encoding == "mps" and r.detected_encoding is None
    assert r(str(tmp_path), "000001", {}).velocity_encoding == "mps" and r.detected_encoding == "mps"


def test_explicit_mps_on_flag_like_data_warns(tmp_path):
    _v2xr_frame(tmp_path, "000000", [0, 1, 1])
    with pytest.warns(UserWarning, match="looks like a 0/1 dynamic flag.*'mps'"):
        s = build_radar_reader("pcd", velocity_encoding="mps")(str(tmp_path), "000000", {})
    assert s.velocity_encoding == "mps"
    np.testing.assert_allclose(s.points[:, 3], [0, 1, 1])


def test_explicit_flag_on_real_speeds_is_an_error_naming_the_file(tmp_path):
    _speed_pcd(tmp_path, "000003", [-7.0, 0.5, 3.0])
    with pytest.raises(DataError, match=r"000003_radar\.pcd.*'flag'.*outside \[0, 1\]"):
        build_radar_reader("pcd", velocity_encoding="flag")(str(tmp_path), "000003", {})
    np.save(tmp_path / "000003_radar0.npy", np.array([[1, 2, 3, 9.0]], np.float32))
    with pytest.raises(DataError, match=r"000003_radar0\.npy"):
        build_radar_reader("npy_multi", velocity_encoding="flag", num_sensors=1)(str(tmp_path), "000003", {})


def test_auto_flag_decision_then_speeds_is_an_error(tmp_path):
    _speed_pcd(tmp_path, "000000", [0, 1, 1])
    _speed_pcd(tmp_path, "000001", [4.0, -2.0])
    r = build_radar_reader("pcd")
    with pytest.warns(UserWarning):
        r(str(tmp_path), "000000", {})
    with pytest.raises(DataError, match=r"000001_radar\.pcd.*earlier scans"):
        r(str(tmp_path), "000001", {})


def test_npy_multi_flag_encoding(tmp_path):
    for i in range(2):
        np.save(tmp_path / f"000000_radar{i}.npy", np.array([[5, i, 0, 1.0], [6, i, 0, 0.0]], np.float32))
    s = build_radar_reader("npy_multi", velocity_encoding="flag", num_sensors=2)(str(tmp_path), "000000", {})
    assert s.velocity_encoding == "flag"
    np.testing.assert_array_equal(s.dynamic_flag(), [True, False, True, False])


def test_bad_encoding_value_and_config_helper():
    with pytest.raises(ValueError, match="velocity_encoding.*'kmh'"):
        build_radar_reader("pcd", velocity_encoding="kmh")
    r = radar_reader_from_config({"format": "pcd", "velocity_encoding": "flag", "max_abs_doppler": 50})
    assert r.velocity_encoding == "flag" and r.max_abs_doppler == 50.0
    assert RadarScan.empty("flag").velocity_encoding == "flag"


def test_radar_pose_gives_the_radar_origin_in_the_lidar_frame(tmp_path):
    _v2xr_frame(tmp_path, "000000", [0, 1])
    meta = {"lidar_pose": [10.0, 5.0, 1.8, 0.0, 90.0, 0.0], "radar_pose": [10.0, 7.0, 0.8, 0.0, 90.0, 0.0]}
    with pytest.warns(UserWarning):
        s = build_radar_reader("pcd")(str(tmp_path), "000000", meta)
    # radar 2 m ahead along the LiDAR's heading (+y world = LiDAR +x at yaw 90), 1 m lower
    np.testing.assert_allclose(s.origins, [[2.0, 0.0, -1.0]] * 2, atol=1e-5)


@pytest.mark.parametrize("bad", [[1.0, 2.0], [0, 0, float("nan"), 0, 0, 0], "front"])
def test_bad_radar_pose_names_the_key(tmp_path, bad):
    _speed_pcd(tmp_path, "000000", [1.5, 2.5])
    with pytest.raises(CorruptFileError, match=r"000000\.yaml: radar_pose"):
        build_radar_reader("pcd")(str(tmp_path), "000000", {"lidar_pose": [0] * 6, "radar_pose": bad})


def test_graded_colour_values_are_flagged_as_not_a_clean_flag(tmp_path):
    """V2X-R's released colour channel holds graded values (0 .. 0.97), not only 0 / 1: read with the 0.5
    threshold, counted per scan and warned once with the range and what to do; clean 0/1 data do not warn."""
    _v2xr_frame(tmp_path, "000000", [0.0, 0.2, 0.49, 0.51, 248 / 255])
    _v2xr_frame(tmp_path, "000001", [0.0, 0.8, 1.0])
    _v2xr_frame(tmp_path, "000002", [0, 1, 1, 0])
    reader = build_radar_reader("pcd")
    issues = DataIssues()
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        scans = [reader(str(tmp_path), f"{k:06d}", {}, issues) for k in range(3)]
    graded = [w for w in rec if "holds graded values" in str(w.message)]
    assert len(graded) == 1
    msg = str(graded[0].message)
    assert "4 of 5 returns in (0, 1)" in msg and "up to 0.9725" in msg and ">= 0.5" in msg
    assert "velocity_encoding: mps" in msg
    assert issues.get("radar_velocity_graded_flag") == 2  # the two graded scans, not the clean one
    np.testing.assert_array_equal(scans[0].dynamic_flag(), [False, False, False, True, True])
    clean = DataIssues()
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        build_radar_reader("pcd", velocity_encoding="flag")(str(tmp_path), "000002", {}, clean)
    assert not [w for w in rec if "graded" in str(w.message)] and clean.get("radar_velocity_graded_flag") == 0
