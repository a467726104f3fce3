"""The compiled (numba) voxeliser path gives exactly the arrays of the vectorised numpy path."""
from __future__ import annotations

import numpy as np
import pytest

from opencood_radar.ops import voxelize as vx

if vx._numba_kernel() is None:  # pragma: no cover
    pytest.skip("numba not importable: only the numpy path exists here", allow_module_level=True)

R = (-32.0, -16.0, -3.0, 32.0, 16.0, 1.0)
V = (0.4, 0.4, 4.0)


def _clouds():
    rng = np.random.default_rng(3)
    uni = np.concatenate([rng.uniform([-40, -20, -4], [40, 20, 2], (20000, 3)), rng.uniform(0, 1, (20000, 5))], 1)
    clus = np.concatenate([rng.normal(0, 0.3, (5000, 3)), rng.uniform(0, 1, (5000, 1))], 1)  # > P per voxel
    bad = uni[:500].copy()
    bad[::7, 0] = np.nan
    bad[::11, 1] = np.inf
    return {"uniform_f32": uni.astype(np.float32), "uniform_f64": uni, "clustered": clus.astype(np.float32),
            "nan_inf": bad.astype(np.float32), "all_outside": np.full((50, 4), 1e4, np.float32)}


@pytest.mark.parametrize("name", list(_clouds()))
@pytest.mark.parametrize("P,max_voxels", [(32, 100000), (5, 300), (1, 10)])
def test_compiled_equals_numpy(name, P, max_voxels):
    pts = _clouds()[name]
    a = vx.voxelize_numpy(pts, V, R, P, max_voxels, compiled=False)
    b = vx.voxelize_numpy(pts, V, R, P, max_voxels, compiled=True)
    for k in a:
        assert a[k].dtype == b[k].dtype, k
        np.testing.assert_array_equal(a[k], b[k], err_msg=f"{name} {k}")
    if name == "clustered":
        assert a["voxel_num_points"].max() == P  # the per-voxel cap was exercised


def test_env_switch_disables_compiled(monkeypatch):
    monkeypatch.setenv("OPENCOOD_RADAR_VOXELIZER", "numpy")
    assert vx._numba_kernel() is None
