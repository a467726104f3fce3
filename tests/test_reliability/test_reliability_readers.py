"""Reliability of the data readers: each file checked against its own header and physics.

One test per case: truncated (at a point boundary, header-only, compressed, ascii), corrupt, empty, NaN,
wrong width, random bytes, huge Doppler, one radar missing of six, a V2X-R flag field; the fixtures are
written here."""
import warnings

import numpy as np
import pytest

from opencood_radar.data.io.issues import DataIssues
from opencood_radar.data.io.radar import build_radar_reader
from opencood_radar.data.io.lidar import read_lidar, read_lidar_pcd, read_lidar_ply
from opencood_radar.data.io.pcd import lidar_pcd_bytes, pcd_bytes
from opencood_radar.errors import CorruptFileError, CorruptFrameError


def _lidar(n=100, seed=0):
    rng = np.random.default_rng(seed)
    p = rng.uniform(-50, 50, (n, 4)).astype(np.float32)
    p[:, 3] = rng.uniform(0, 1, n)
    return p


def _binary_pcd(tmp_path, name="a.pcd", n=100):
    raw = lidar_pcd_bytes(_lidar(n))
    head = raw.index(b"DATA binary\n") + len(b"DATA binary\n")
    return tmp_path / name, raw, head


# ---------------------------------------------------------------- truncated LiDAR
def test_pcd_cut_at_a_point_boundary_is_refused(tmp_path):
    p, raw, head = _binary_pcd(tmp_path)
    p.write_bytes(raw[:head + 16 * 50])  # 50 of 100 points, cut exactly between two points
    with pytest.raises(CorruptFileError, match=r"a\.pcd: truncated PCD: header POINTS 100 .* 50 whole points"):
        read_lidar_pcd(str(p))


def test_pcd_header_only_is_refused(tmp_path):
    p, raw, head = _binary_pcd(tmp_path)
    p.write_bytes(raw[:head])
    with pytest.raises(CorruptFileError, match=r"a\.pcd: truncated PCD: header POINTS 100 .* 0 whole points"):
        read_lidar_pcd(str(p))


def test_pcd_with_more_points_than_its_header_is_refused(tmp_path):
    p, raw, head = _binary_pcd(tmp_path)
    p.write_bytes(raw + raw[head:head + 16 * 3])
    with pytest.raises(CorruptFileError, match=r"more data than its header says: POINTS 100 but 103"):
        read_lidar_pcd(str(p))


def test_ascii_pcd_missing_rows_is_refused(tmp_path):
    raw = lidar_pcd_bytes(_lidar(10), "ascii")
    lines = raw.splitlines(keepends=True)
    p = tmp_path / "asc.pcd"
    p.write_bytes(b"".join(lines[:-4]))  # 6 of 10 rows
    with pytest.raises(CorruptFileError, match=r"asc\.pcd: PCD header says POINTS 10 but the ascii data holds 6"):
        read_lidar_pcd(str(p))


def test_compressed_pcd_truncated_is_refused(tmp_path):
    from pypcd4 import Encoding, PointCloud

    pts = np.zeros((64, 4), np.float32)  # compressible (pypcd4 writes plain binary when LZF does not pay)
    pts[:, 0] = np.arange(64)
    pc = PointCloud.from_points([pts[:, i] for i in range(4)], ("x", "y", "z", "intensity"), (np.float32,) * 4)
    p = tmp_path / "c.pcd"
    pc.save(str(p), encoding=Encoding.BINARY_COMPRESSED)
    assert b"DATA binary_compressed" in p.read_bytes()[:300]
    np.testing.assert_allclose(read_lidar_pcd(str(p)), pts)  # the intact file reads
    p.write_bytes(p.read_bytes()[:-40])
    with pytest.raises(CorruptFileError, match=r"c\.pcd"):
        read_lidar_pcd(str(p))


def test_width_height_disagreeing_with_points_is_refused(tmp_path):
    raw = lidar_pcd_bytes(_lidar(10)).replace(b"WIDTH 10", b"WIDTH 12")
    p = tmp_path / "w.pcd"
    p.write_bytes(raw)
    with pytest.raises(CorruptFileError, match=r"WIDTH 12 x HEIGHT 1 != POINTS 10"):
        read_lidar_pcd(str(p))


def test_weather_converter_reader_refuses_a_truncated_scan(tmp_path):
    # so the converter cannot rewrite a damaged scan as a well-formed PCD
    from opencood_radar.weather.pcd import read_points

    p, raw, head = _binary_pcd(tmp_path, "000000.pcd")
    p.write_bytes(raw[:head + 16 * 20])
    with pytest.raises(CorruptFrameError, match=r"000000\.pcd.*POINTS 100"):
        read_points(str(p))


def test_ply_truncated_is_refused(tmp_path):
    n = 30
    pts = _lidar(n)
    head = (f"ply\nformat binary_little_endian 1.0\nelement vertex {n}\nproperty float x\nproperty float y\n"
            f"property float z\nproperty float I\nend_header\n").encode()
    p = tmp_path / "000060_lidar.ply"
    p.write_bytes(head + pts.astype("<f4").tobytes())
    np.testing.assert_allclose(read_lidar_ply(str(p)), pts)
    p.write_bytes(head + pts.astype("<f4").tobytes()[:16 * 12])
    with pytest.raises(CorruptFileError, match=r"000060_lidar\.ply: truncated PLY: header 'element vertex 30'.* 12 whole"):
        read_lidar(str(p))


# ---------------------------------------------------------------- corrupt / empty / NaN (kept good)
def test_garbage_and_empty_pcd_name_the_file(tmp_path):
    (tmp_path / "g.pcd").write_bytes(b"\x89PNG not a point cloud at all\x00\x01\x02")
    with pytest.raises(CorruptFileError, match=r"g\.pcd: not a PCD file"):
        read_lidar_pcd(str(tmp_path / "g.pcd"))
    (tmp_path / "e.pcd").write_bytes(b"")
    with pytest.raises(CorruptFileError, match=r"e\.pcd: empty file"):
        read_lidar_pcd(str(tmp_path / "e.pcd"))


def test_nan_lidar_and_radar_rows_are_dropped_and_counted(tmp_path):
    pts = _lidar(8)
    pts[[1, 5], 0] = np.nan
    (tmp_path / "n.pcd").write_bytes(lidar_pcd_bytes(pts))
    np.save(tmp_path / "000000_radar0.npy", np.array([[1, 2, 3, 1.5], [np.inf, 0, 0, 0]], np.float32))
    iss = DataIssues()
    with pytest.warns(UserWarning):
        assert len(read_lidar_pcd(str(tmp_path / "n.pcd"), iss)) == 6
        scan = build_radar_reader("npy_multi", num_sensors=1)(str(tmp_path), "000000", {}, iss)
    assert iss.get("lidar_nonfinite_rows") == 2 and iss.get("radar_nonfinite_rows") == 1 and len(scan) == 1


def test_empty_radar_file_is_zero_points(tmp_path):
    np.save(tmp_path / "000000_radar0.npy", np.zeros((0, 4), np.float32))
    assert len(build_radar_reader("npy_multi", num_sensors=1)(str(tmp_path), "000000", {})) == 0


def test_nan_radar_extrinsic_names_the_key(tmp_path):
    np.save(tmp_path / "000000_radar0.npy", np.ones((2, 4), np.float32) * 2)
    T = np.eye(4)
    T[0, 3] = np.nan
    with pytest.raises(CorruptFileError, match=r"radar0\.extrinsic: expected a finite 4x4"):
        build_radar_reader("npy_multi", num_sensors=1)(str(tmp_path), "000000", {"radar0": {"extrinsic": T.tolist()}})


# ---------------------------------------------------------------- radar width / bytes / physics / missing
def test_radar_npy_of_width_5_is_an_error_not_its_first_4_columns(tmp_path):
    np.save(tmp_path / "000000_radar0.npy", np.ones((6, 5), np.float32))
    with pytest.raises(CorruptFileError, match=r"000000_radar0\.npy: array has shape \(6, 5\).*exactly 4 columns"):
        build_radar_reader("npy_multi", num_sensors=1)(str(tmp_path), "000000", {})


def test_random_bytes_npy_is_not_a_valid_npy(tmp_path):
    (tmp_path / "000000_radar0.npy").write_bytes(np.random.default_rng(0).bytes(300))
    with pytest.raises(CorruptFileError, match=r"000000_radar0\.npy: not a valid \.npy file") as ei:
        build_radar_reader("npy_multi", num_sensors=1)(str(tmp_path), "000000", {})
    assert "pickle" not in str(ei.value)


def test_truncated_npy_names_header_and_size(tmp_path):
    p = tmp_path / "000000_radar0.npy"
    np.save(p, np.ones((50, 4), np.float32))
    p.write_bytes(p.read_bytes()[:-100])
    with pytest.raises(CorruptFileError, match=r"truncated \.npy: header says shape \(50, 4\)"):
        build_radar_reader("npy_multi", num_sensors=1)(str(tmp_path), "000000", {})


def test_object_npy_is_refused_without_unpickling(tmp_path):
    np.save(tmp_path / "000000_radar0.npy", np.array([{"a": 1}, None], dtype=object), allow_pickle=True)
    with pytest.raises(CorruptFileError, match="object \\(pickled\\) data"):
        build_radar_reader("npy_multi", num_sensors=1)(str(tmp_path), "000000", {})


@pytest.mark.parametrize("fmt", ["npy_multi", "pcd"])
def test_huge_doppler_is_a_counted_drop(tmp_path, fmt):
    rows = np.array([[10, 0, 0, -4.0], [12, 1, 0, 1e6], [14, 2, 0, 99.0], [16, 3, 0, -150.0]], np.float32)
    if fmt == "npy_multi":
        np.save(tmp_path / "000000_radar0.npy", rows)
    else:
        (tmp_path / "000000_radar.pcd").write_bytes(pcd_bytes([rows[:, i] for i in range(4)], ("x", "y", "z", "doppler")))
    iss = DataIssues()
    with pytest.warns(UserWarning, match=r"\|Doppler\| > 100 m/s"):
        scan = build_radar_reader(fmt, num_sensors=1)(str(tmp_path), "000000", {}, iss)
    np.testing.assert_allclose(scan.points[:, 3], [-4.0, 99.0])
    assert iss.get("radar_doppler_out_of_bound") == 2
    loose = build_radar_reader(fmt, num_sensors=1, max_abs_doppler=2e6)(str(tmp_path), "000000", {})
    assert len(loose) == 4  # the bound is configurable (radar.max_abs_doppler)


def test_one_radar_of_six_missing_is_counted_and_warned_once(tmp_path):
    meta = {f"radar{i}": {"cords": [0] * 6} for i in range(6)}
    for ts in ("000000", "000001", "000002"):
        for i in range(6):
            if i != 3:
                np.save(tmp_path / f"{ts}_radar{i}.npy", np.array([[5.0 + i, 0, 0, 1.5]], np.float32))
    reader = build_radar_reader("npy_multi")
    iss = DataIssues()
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        for ts in ("000000", "000001", "000002"):
            assert len(reader(str(tmp_path), ts, meta, iss)) == 5
    msgs = [str(w.message) for w in rec if "missing" in str(w.message)]
    assert len(msgs) == 1 and "000000_radar3.npy" in msgs[0]
    assert iss.get("missing_radar_sensor") == 3


def test_v2xr_flag_field_is_not_read_as_a_speed(tmp_path):
    flags = np.array([0, 0, 1, 0], np.float32)
    rgb = ((flags * 255).astype(np.uint32) << np.uint32(16)).view(np.float32)
    x = np.arange(4, dtype=np.float32) + 5
    (tmp_path / "000000_radar.pcd").write_bytes(pcd_bytes([x, x, x, rgb], ("x", "y", "z", "rgb")))
    with pytest.warns(UserWarning, match="dynamic flag"):
        scan = build_radar_reader("pcd")(str(tmp_path), "000000", {})
    assert scan.velocity_encoding == "flag" and not scan.velocity_available
    np.testing.assert_array_equal(scan.dynamic_flag(), flags.astype(bool))


def test_dataset_passes_max_abs_doppler_from_the_yaml(tiny_opv2v):
    """``radar.max_abs_doppler`` is a dataset key (not 'unknown key'); a tight bound drops and counts returns."""
    import copy
    import os
    import warnings

    from opencood_radar.config import load_hypes
    from opencood_radar.config.hypes_files import shipped_hypes
    from opencood_radar.registry import build_dataset

    h = copy.deepcopy(load_hypes(shipped_hypes("tiny")["where2comm_lra"]))
    h["root_dir"] = h["validate_dir"] = os.path.join(str(tiny_opv2v), "train")
    h["radar"]["max_abs_doppler"] = 0.5  # m/s: most moving-platform returns exceed it
    ds = build_dataset(h, train=False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ds[0]
    assert ds.issues.get("radar_doppler_out_of_bound") > 10
