"""The radar-reading fast paths (one-open ``.npy`` reader, one directory listing per scan, Eq. (1) from the line of
sight already computed) give exactly what the plain definitions give: array by array, and whole dataset samples."""
from __future__ import annotations

import glob
import os

import numpy as np
import pytest
import torch

from opencood_radar.data import doppler
from opencood_radar.data.io import lidar as lidar_io
from opencood_radar.data.io import radar as radar_io
from opencood_radar.data.io.npy import read_npy_points
from opencood_radar.data.sources import opv2v_r
from opencood_radar.errors import CorruptFileError


def plain_read_npy_points(path: str, width: int, what: str) -> np.ndarray:
    """The definition: numpy's reader, exact width, float32."""
    arr = np.load(path, allow_pickle=False)
    if arr.size == 0:
        return np.zeros((0, width), np.float32)
    assert arr.ndim == 2 and arr.shape[1] == width
    return arr.astype(np.float32)


def plain_files(self, cav_dir: str, ts: str):
    """The definition of NpyMultiRadarReader.files: glob ``<ts>_radar*.npy``, exact names, sorted by id."""
    out = []
    for p in glob.glob(os.path.join(glob.escape(cav_dir), f"{ts}_radar*.npy")):
        m = self._pat.search(os.path.basename(p))
        if m and os.path.basename(p) == f"{ts}_radar{m.group(1)}.npy":
            out.append((int(m.group(1)), p))
    out.sort()
    return [(i, p) for i, p in out if self.num_sensors is None or i < self.num_sensors]


def plain_line_of_sight(xyz, origin=(0.0, 0.0, 0.0)):
    xyz = np.asarray(xyz)
    d = xyz[..., :3] - np.asarray(origin, xyz.dtype)
    n = np.linalg.norm(d, axis=-1, keepdims=True)
    return np.where(n > 1e-9, d / np.maximum(n, 1e-9), 0.0).astype(d.dtype)


def plain_compensate_doppler(xyz, v_rel, v_ego, origin=(0.0, 0.0, 0.0), u=None):
    """Eq. (1) with ``u`` always recomputed (the ``u`` argument ignored)."""
    u = plain_line_of_sight(xyz, origin)
    return np.asarray(v_rel, u.dtype).reshape(-1) + (u * np.asarray(v_ego, u.dtype)).sum(-1)


@pytest.mark.parametrize("dtype", ["<f4", "<f8", ">f4", "<f2", "<i4", "|u1", "<i8", "|i1"])
@pytest.mark.parametrize("n", [0, 1, 37])
def test_npy_reader_equals_np_load(tmp_path, dtype, n):
    rng = np.random.default_rng(n)
    a = (rng.normal(size=(n, 4)) * 50).astype(dtype)
    p = str(tmp_path / "a.npy")
    np.save(p, a)
    got, want = read_npy_points(p, 4, "N x 4"), plain_read_npy_points(p, 4, "N x 4")
    assert got.dtype == np.float32 and got.shape == want.shape and got.tobytes() == want.tobytes()


@pytest.mark.parametrize("case", ["fortran", "v2", "wide", "one_d", "truncated", "random", "object"])
def test_npy_reader_other_headers(tmp_path, case):
    p = str(tmp_path / "a.npy")
    a = np.arange(40, dtype=np.float32).reshape(10, 4)
    if case == "fortran":
        np.save(p, np.asfortranarray(a))
        assert read_npy_points(p, 4, "x").tobytes() == a.tobytes()
        return
    if case == "v2":
        with open(p, "wb") as fh:
            np.lib.format.write_array(fh, a, version=(2, 0))
        assert read_npy_points(p, 4, "x").tobytes() == a.tobytes()
        return
    if case == "wide":
        np.save(p, np.zeros((3, 5), np.float32))
        msg = "exactly 4 columns"
    elif case == "one_d":
        np.save(p, np.zeros(8, np.float32))
        msg = "exactly 4 columns"
    elif case == "truncated":
        np.save(p, a)
        with open(p, "r+b") as fh:
            fh.truncate(os.path.getsize(p) - 8)
        msg = "truncated"
    elif case == "random":
        with open(p, "wb") as fh:
            fh.write(os.urandom(200))
        msg = "not a valid .npy"
    else:
        np.save(p, np.array([[{}, 1, 2, 3]], dtype=object), allow_pickle=True)
        msg = "object"
    with pytest.raises(CorruptFileError, match=msg):
        read_npy_points(p, 4, "x")


def test_line_of_sight_equals_where_form():
    rng = np.random.default_rng(3)
    for dt in (np.float64, np.float32):
        x = rng.normal(size=(500, 3)).astype(dt)
        x[:4] = 0.0
        x[4, 2] = np.nan
        for org in ((0.0, 0.0, 0.0), rng.normal(size=(500, 3)).astype(dt)):
            got, want = doppler.line_of_sight(x, org), plain_line_of_sight(x, org)
            assert got.dtype == want.dtype and got.tobytes() == want.tobytes()
            assert not np.all(got == 0)


def _same(a, b, where="sample"):
    if isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for k in a:
            _same(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            _same(x, y, f"{where}[{i}]")
    elif isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes(), where
    elif isinstance(a, torch.Tensor):
        assert torch.equal(a, b), where
    else:
        assert a == b, where


@pytest.mark.parametrize("history", [0, 3])
def test_dataset_samples_equal_plain_radar_reading(tiny_opv2v, monkeypatch, history):
    """Whole ``__getitem__`` dicts (LiDAR + radar with history) with the fast paths == with the plain ones."""
    from opencood_radar.bench.data_getitem import paper_hypes
    from opencood_radar.data.fusion.intermediate import RadarIntermediateFusionDataset

    split = os.path.join(str(tiny_opv2v), "train")
    ds = RadarIntermediateFusionDataset(paper_hypes(split, history, max_cav=2), train=False)
    fast = [ds[i] for i in range(len(ds))]
    n_radar = sum(int(v["voxel_num_points"].sum()) for s in fast for v in s["ego"]["processed_radar"])
    assert n_radar > 0
    monkeypatch.setattr(radar_io, "read_npy_points", plain_read_npy_points)
    monkeypatch.setattr(lidar_io, "read_npy_points", plain_read_npy_points)
    monkeypatch.setattr(radar_io.NpyMultiRadarReader, "files", plain_files)
    monkeypatch.setattr(opv2v_r, "compensate_doppler", plain_compensate_doppler)
    monkeypatch.setattr(opv2v_r, "line_of_sight", plain_line_of_sight)
    ds2 = RadarIntermediateFusionDataset(paper_hypes(split, history, max_cav=2), train=False)
    for i, s in enumerate(fast):
        _same(s, ds2[i], f"sample {i}")
