"""PLY LiDAR reader (Adver-City ``<ts>_lidar.ply``) and ``read_lidar`` dispatch by extension.

The PLY fixtures are written here by a small independent writer (not the reader's code)."""
import struct

import numpy as np
import pytest

from opencood_radar.data.io.issues import DataIssues
from opencood_radar.data.io.lidar import read_lidar, read_lidar_pcd, read_lidar_ply
from opencood_radar.data.io.pcd import write_lidar_pcd
from opencood_radar.data.io.ply import read_ply
from opencood_radar.errors import CorruptFileError, DataError


def _write_ply(path, cols, names, types, fmt, extra_elements=""):
    """cols: list of 1-D arrays; types: PLY type names; fmt: ascii | binary_little_endian | binary_big_endian."""
    n = len(cols[0])
    head = [f"ply", f"format {fmt} 1.0", "comment written by the test", f"element vertex {n}"]
    head += [f"property {t} {nm}" for nm, t in zip(names, types)]
    head += [extra_elements] if extra_elements else []
    head += ["end_header"]
    text = "\n".join(head) + "\n"
    if fmt == "ascii":
        body = "".join(" ".join(repr(float(c[i])) if t.startswith("float") else str(int(c[i]))
                                for c, t in zip(cols, types)) + "\n" for i in range(n))
        path.write_bytes(text.encode() + body.encode())
        return
    code = {"float": "f", "float32": "f", "double": "d", "uchar": "B", "int": "i", "ushort": "H"}
    e = "<" if fmt == "binary_little_endian" else ">"
    rec = e + "".join(code[t] for t in types)
    body = b"".join(struct.pack(rec, *[c[i].item() for c in cols]) for i in range(n))
    path.write_bytes(text.encode() + body)


def _points(n=50, seed=0):
    rng = np.random.default_rng(seed)
    p = rng.uniform(-60, 60, (n, 4)).astype(np.float32)
    p[:, 3] = np.round(rng.uniform(0, 1, n) * 255) / 255  # representable through the PCD rgb channel
    return p


@pytest.mark.parametrize("fmt", ["binary_little_endian", "binary_big_endian", "ascii"])
def test_ply_frame_equals_same_points_as_pcd(tmp_path, fmt):
    pts = _points()
    write_lidar_pcd(str(tmp_path / "000060.pcd"), pts)
    ring = np.arange(len(pts)) % 32  # an extra field the reader must ignore
    _write_ply(tmp_path / "000060_lidar.ply", [pts[:, 0], pts[:, 1], pts[:, 2], pts[:, 3], ring],
               ["x", "y", "z", "I", "ring"], ["float32", "float32", "float32", "float32", "ushort"], fmt)
    a = read_lidar_ply(str(tmp_path / "000060_lidar.ply"))
    b = read_lidar_pcd(str(tmp_path / "000060.pcd"))
    assert a.dtype == np.float32 and a.shape == (len(pts), 4)
    np.testing.assert_allclose(a, b, atol=1e-6)
    np.testing.assert_array_equal(read_lidar(str(tmp_path / "000060_lidar.ply")), a)


def test_ply_intensity_named_intensity_double_and_absent(tmp_path):
    pts = _points(7)
    _write_ply(tmp_path / "a.ply", [pts[:, 0], pts[:, 1], pts[:, 2], pts[:, 3]], ["x", "y", "z", "intensity"],
               ["double"] * 4, "binary_little_endian")
    np.testing.assert_allclose(read_lidar_ply(str(tmp_path / "a.ply")), pts, atol=1e-6)
    _write_ply(tmp_path / "b.ply", [pts[:, 0], pts[:, 1], pts[:, 2]], ["x", "y", "z"], ["float"] * 3, "ascii")
    out = read_lidar_ply(str(tmp_path / "b.ply"))
    np.testing.assert_allclose(out[:, :3], pts[:, :3], atol=1e-5)
    assert (out[:, 3] == 0).all()


def test_ply_faces_after_vertices_are_skipped(tmp_path):
    pts = _points(4)
    p = tmp_path / "mesh.ply"
    _write_ply(p, [pts[:, 0], pts[:, 1], pts[:, 2]], ["x", "y", "z"], ["float"] * 3, "ascii",
               extra_elements="element face 1\nproperty list uchar int vertex_indices")
    p.write_bytes(p.read_bytes() + b"3 0 1 2\n")
    names, cols = read_ply(str(p))
    assert names == ["x", "y", "z"] and len(cols["x"]) == 4


@pytest.mark.parametrize("fmt", ["binary_little_endian", "ascii"])
def test_ply_truncated_names_file_and_counts(tmp_path, fmt):
    pts = _points(10)
    p = tmp_path / "cut.ply"
    _write_ply(p, [pts[:, 0], pts[:, 1], pts[:, 2], pts[:, 3]], ["x", "y", "z", "I"], ["float"] * 4, fmt)
    raw = p.read_bytes()
    head_end = raw.index(b"end_header\n") + len(b"end_header\n")
    if fmt == "ascii":
        lines = raw[head_end:].splitlines(keepends=True)
        p.write_bytes(raw[:head_end] + b"".join(lines[:4]))
    else:
        p.write_bytes(raw[:head_end + 16 * 4])  # cut at a point boundary: 4 of 10 vertices
    with pytest.raises(CorruptFileError, match=r"cut\.ply.*vertex 10.*\b4\b"):
        read_lidar_ply(str(p))
    p.write_bytes(raw[:head_end])  # header only
    with pytest.raises(CorruptFileError, match=r"cut\.ply.*vertex 10"):
        read_lidar_ply(str(p))


def test_ply_not_a_ply_and_missing_xyz(tmp_path):
    (tmp_path / "x.ply").write_bytes(b"\x00\x01garbage")
    with pytest.raises(CorruptFileError, match="x.ply"):
        read_lidar_ply(str(tmp_path / "x.ply"))
    _write_ply(tmp_path / "y.ply", [np.zeros(2), np.zeros(2)], ["x", "y"], ["float"] * 2, "ascii")
    with pytest.raises(CorruptFileError, match="'z' missing"):
        read_lidar_ply(str(tmp_path / "y.ply"))


def test_read_lidar_dispatch_npy_bin_and_unknown(tmp_path):
    pts = _points(9)
    np.save(tmp_path / "a.npy", pts)
    pts.astype("<f4").tofile(tmp_path / "a.bin")
    np.testing.assert_array_equal(read_lidar(str(tmp_path / "a.npy")), pts)
    np.testing.assert_array_equal(read_lidar(str(tmp_path / "a.bin")), pts)
    (tmp_path / "b.bin").write_bytes(pts.astype("<f4").tobytes()[:-3])
    with pytest.raises(CorruptFileError, match="b.bin.*multiple of 16"):
        read_lidar(str(tmp_path / "b.bin"))
    np.save(tmp_path / "c.npy", np.zeros((3, 5), np.float32))
    with pytest.raises(CorruptFileError, match="exactly 4 columns"):
        read_lidar(str(tmp_path / "c.npy"))
    with pytest.raises(DataError, match="unknown LiDAR file type '.las'"):
        read_lidar(str(tmp_path / "a.las"))


def test_ply_nan_rows_dropped_and_counted(tmp_path):
    pts = _points(5)
    pts[2, 1] = np.nan
    _write_ply(tmp_path / "n.ply", [pts[:, 0], pts[:, 1], pts[:, 2], pts[:, 3]], ["x", "y", "z", "I"], ["float"] * 4,
               "binary_little_endian")
    iss = DataIssues()
    with pytest.warns(UserWarning, match="NaN"):
        out = read_lidar(str(tmp_path / "n.ply"), iss)
    assert out.shape == (4, 4) and iss.get("lidar_nonfinite_rows") == 1


def test_ply_open3d_colour_intensity(tmp_path):
    """open3d keeps intensity in uchar red (Adver-City's dumper): read as red / 255, like OpenCOOD's colors[:, 0]."""
    from opencood_radar.data.io.ply import read_lidar_ply

    xyz = [np.array([1.0, 2.0, 3.0]), np.array([0.5, -1.0, 4.0]), np.array([0.0, 0.1, -1.5])]
    red = np.array([0, 128, 255])
    p = tmp_path / "c.ply"
    _write_ply(p, xyz + [red, red, red], ["x", "y", "z", "red", "green", "blue"],
               ["double", "double", "double", "uchar", "uchar", "uchar"], "binary_little_endian")
    pts = read_lidar_ply(str(p))
    np.testing.assert_allclose(pts[:, 3], red / 255.0, rtol=1e-6)
