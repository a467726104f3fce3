"""Readers and bad-input behaviour."""
import numpy as np
import pytest

from opencood_radar.errors import CorruptFileError, MissingRadar
from opencood_radar.data.io.issues import DataIssues
from opencood_radar.data.io.radar import build_radar_reader
from opencood_radar.data.io.pcd import decode_rgb_intensity as decode_pcl_rgb_intensity, write_lidar_pcd
from opencood_radar.data.io.lidar import read_lidar_pcd
from opencood_radar.registry import RegistryError


@pytest.mark.parametrize("encoding", ["binary", "ascii"])
def test_lidar_pcd_rgb_intensity_roundtrip(tmp_path, encoding):
    pts = np.array([[1.0, 2.0, 3.0, 188 / 255], [-1.0, 0.5, 0.0, 1.0], [0, 0, 0, 0.0]], np.float32)
    p = tmp_path / f"a_{encoding}.pcd"
    write_lidar_pcd(str(p), pts, encoding)
    out = read_lidar_pcd(str(p))
    np.testing.assert_allclose(out, pts, atol=1 / 255 / 2 + 1e-6)


def test_rgb_decode_matches_host_fact():
    # PCL packed colour as OPV2V stores it: 1.7265e-38 is 0xbc0000 -> intensity 188/255
    v = np.array([0xBC0000], np.uint32).view(np.float32)
    assert abs(float(v[0]) - 1.7265e-38) < 1e-41
    np.testing.assert_allclose(decode_pcl_rgb_intensity(v), [188 / 255])


def test_lidar_pcd_intensity_field_and_ascii_handwritten(tmp_path):
    p = tmp_path / "b.pcd"
    p.write_text("# .PCD v0.7\nVERSION 0.7\nFIELDS x y z intensity\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\n"
                 "WIDTH 3\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 3\nDATA ascii\n1 2 3 0.5\nnan 1 1 0.1\n4 5 6 0.25\n")
    iss = DataIssues()
    with pytest.warns(UserWarning, match="NaN"):
        out = read_lidar_pcd(str(p), iss)
    np.testing.assert_allclose(out, [[1, 2, 3, 0.5], [4, 5, 6, 0.25]])
    assert iss.get("lidar_nonfinite_rows") == 1


def test_corrupt_pcd_names_path(tmp_path):
    p = tmp_path / "bad.pcd"
    p.write_bytes(b"this is not a pcd\x00\x01")
    with pytest.raises(CorruptFileError, match="bad.pcd"):
        read_lidar_pcd(str(p))


def _yaml_with_extrinsic(yaw_deg=90.0, pos=(1.0, 0.0, 0.0)):
    from opencood_radar.utils.transforms import x_to_world
    return {"radar0": {"extrinsic": x_to_world([*pos, 0, yaw_deg, 0]).tolist()},
            "radar1": {"extrinsic": x_to_world([-1.0, 0, 0, 0, 180.0, 0]).tolist()}}


def test_npy_multi_sensor_frame_and_origins(tmp_path):
    meta = _yaml_with_extrinsic()
    np.save(tmp_path / "000000_radar0.npy", np.array([[10.0, 0, 0, -3.0]], np.float32))  # 10 m along boresight (+y)
    np.save(tmp_path / "000000_radar1.npy", np.zeros((0, 4), np.float32))  # empty file is fine
    scan = build_radar_reader("npy_multi", points_frame="sensor")(str(tmp_path), "000000", meta)
    np.testing.assert_allclose(scan.points, [[1.0, 10.0, 0.0, -3.0]], atol=1e-5)
    np.testing.assert_allclose(scan.origins, [[1.0, 0.0, 0.0]])
    scan_l = build_radar_reader("npy_multi", points_frame="lidar")(str(tmp_path), "000000", meta)
    np.testing.assert_allclose(scan_l.points, [[10.0, 0, 0, -3.0]])


def test_npy_multi_nan_rows_dropped_and_counted(tmp_path):
    arr = np.array([[1, 2, 3, 4], [np.nan, 0, 0, 0], [1, np.inf, 0, 1], [5, 6, 7, 8]], np.float32)
    np.save(tmp_path / "000002_radar0.npy", arr)
    iss = DataIssues()
    with pytest.warns(UserWarning):
        scan = build_radar_reader("npy_multi")(str(tmp_path), "000002", {}, iss)
    assert len(scan) == 2 and iss.get("radar_nonfinite_rows") == 2


def test_npy_multi_corrupt_and_missing(tmp_path):
    (tmp_path / "000000_radar0.npy").write_bytes(b"garbage")
    with pytest.raises(CorruptFileError, match="000000_radar0.npy"):
        build_radar_reader("npy_multi")(str(tmp_path), "000000", {})
    np.save(tmp_path / "000004_radar0.npy", np.zeros((3, 2), np.float32))
    with pytest.raises(CorruptFileError, match="N x 4"):
        build_radar_reader("npy_multi")(str(tmp_path), "000004", {})
    with pytest.raises(MissingRadar):
        build_radar_reader("npy_multi")(str(tmp_path), "000006", {})


def test_pcd_radar_reader_velocity_field_and_fourth_channel(tmp_path):
    from pypcd4 import PointCloud
    x = np.array([1.0, 2.0], np.float32)
    pc = PointCloud.from_points([x, x, x, np.array([0.0, 0.0], np.float32), np.array([3.0, -2.0], np.float32)],
                                ("x", "y", "z", "rcs", "v_r"), (np.float32,) * 5)
    pc.save(str(tmp_path / "000000_radar.pcd"))
    s = build_radar_reader("pcd", velocity_field="v_r")(str(tmp_path), "000000", {})
    np.testing.assert_allclose(s.points[:, 3], [3.0, -2.0])
    s4 = build_radar_reader("pcd")(str(tmp_path), "000000", {})  # 4th channel = rcs here
    np.testing.assert_allclose(s4.points[:, 3], [0.0, 0.0])
    with pytest.raises(CorruptFileError, match="doppler"):
        build_radar_reader("pcd", velocity_field="doppler")(str(tmp_path), "000000", {})


def test_unknown_format_lists_known():
    with pytest.raises(RegistryError) as ei:
        build_radar_reader("bin")
    assert "npy_multi" in str(ei.value) and "pcd" in str(ei.value)


def test_sensor_frame_without_extrinsic_fails_naming_key(tmp_path):
    np.save(tmp_path / "000000_radar3.npy", np.ones((2, 4), np.float32))
    with pytest.raises(CorruptFileError, match="radar3.extrinsic"):
        build_radar_reader("npy_multi", points_frame="sensor")(str(tmp_path), "000000", {})


def test_radar_module_hook_registers_a_users_reader(tmp_path, monkeypatch):
    """``radar.module``: a user's module (one file) whose ``@RADAR_READERS.register`` adds a format."""
    from opencood_radar.data.io.radar import RadarScan, radar_reader_from_config

    (tmp_path / "my_radar_reader.py").write_text(
        "import numpy as np\n"
        "from opencood_radar.data.io.radar import RadarReader, RadarScan\n"
        "from opencood_radar.registry import RADAR_READERS\n\n"
        "@RADAR_READERS.register('my_fmt')\n"
        "class MyReader(RadarReader):\n"
        "    def exists(self, cav_dir, ts):\n"
        "        return True\n\n"
        "    def __call__(self, cav_dir, ts, frame_yaml, issues=None):\n"
        "        return RadarScan.empty()\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    reader = radar_reader_from_config({"format": "my_fmt", "module": "my_radar_reader"})
    assert type(reader).__name__ == "MyReader"
    assert isinstance(reader("x", "000000", {}), RadarScan)
    with pytest.raises(Exception, match="radar.module"):
        radar_reader_from_config({"format": "my_fmt", "module": "no_such_module_hdata"})
