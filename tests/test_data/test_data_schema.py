"""One radar-feature schema: every column index comes from RADAR_FEATURES (config/radar_schema.py).

The main test changes the schema's column order (monkeypatch) and runs the pipeline features (Eq. 1-4)
-> rigid transform -> voxelise -> RadarPillarVFE forward -> DopplerMask: it must run and give the same
result up to that permutation (the same pillar features and mask, columns permuted in the arrays)."""
import os
import re

import numpy as np
import pytest
import torch

import opencood_radar
from opencood_radar.data import doppler
from opencood_radar.config import radar_schema as schema
from opencood_radar.ops.collate import collate_voxels
from opencood_radar.config.radar_schema import RadarColumns, col, radar_columns
from opencood_radar.data.voxel_preprocessor import RadarVoxelPreprocessor
from opencood_radar.models.doppler.doppler_mask import DopplerMask
from opencood_radar.models.vfe.radar_pillar_vfe import RadarPillarVFE
from opencood_radar.utils.transforms import x_to_world

RANGE = [-32.0, -16.0, -3.0, 32.0, 16.0, 1.0]
VOXEL = [0.8, 0.8, 4.0]
DEFAULT = ("x", "y", "z", "v_rel", "v_r", "v_rx", "v_ry", "dt")


def _scan(seed):
    rng = np.random.default_rng(seed)
    n = 400
    pts = np.zeros((n, 4))
    pts[:, 0] = rng.uniform(-30, 30, n)
    pts[:, 1] = rng.uniform(-15, 15, n)
    pts[:, 2] = rng.uniform(-2, 0.5, n)
    pts[:, 3] = rng.normal(0, 4, n)
    origins = np.tile([[1.5, 0.0, -0.5]], (n, 1))
    return pts, origins


def _pipeline():
    pts0, org0 = _scan(0)
    pts1, org1 = _scan(1)
    v_ego = np.array([8.0, 0.5, 0.0])
    T_hist = np.linalg.inv(x_to_world([0.8, 0.0, 0.0, 0.0, 0.0, 0.0])) @ x_to_world([0.0, 0.1, 0.0, 0.0, 2.0, 0.0])
    f = np.concatenate([doppler.radar_frame_features(pts0, org0, v_ego, 0.0),
                        doppler.radar_frame_features(pts1, org1, v_ego, 0.1, T_to_target=T_hist)], 0)
    f = doppler.rotate_radar_features(f, x_to_world([1.0, -0.5, 0.0, 0.0, 5.0, 0.0]))
    pre = RadarVoxelPreprocessor({"core_method": "RadarVoxelPreprocessor", "cav_lidar_range": RANGE,
                                  "args": {"voxel_size": VOXEL, "max_points_per_voxel": 8,
                                           "max_voxel_train": 4000, "max_voxel_test": 4000}}, train=False)
    vox = pre.preprocess(f)
    batch = collate_voxels([vox])
    torch.manual_seed(0)
    vfe = RadarPillarVFE(radar_columns().dim, VOXEL, RANGE, num_filters=[16], use_time_lag=True).eval()
    mask = DopplerMask(pre.grid_size.tolist(), mode="hard", eps=0.5)
    with torch.no_grad():
        out = vfe(batch["voxel_features"], batch["voxel_num_points"], batch["voxel_coords"])
        m = mask(batch["voxel_features"], batch["voxel_num_points"], batch["voxel_coords"], 1)
    return f, vox, out.numpy(), m.numpy()


def _permutations():
    rest = list(DEFAULT[3:])
    rng = np.random.default_rng(7)
    return [tuple(DEFAULT[:3]) + tuple(rest[::-1]),
            tuple(DEFAULT[:3]) + tuple(rest[2:] + rest[:2]),
            tuple(DEFAULT[:3]) + tuple(rng.permutation(rest).tolist())]


@pytest.mark.parametrize("order", _permutations())
def test_permuted_schema_gives_the_same_pipeline_result(monkeypatch, order):
    assert schema.RADAR_FEATURES == DEFAULT
    f_ref, vox_ref, out_ref, m_ref = _pipeline()
    monkeypatch.setattr(schema, "RADAR_FEATURES", order)
    assert radar_columns().names == order and col("v_r") == order.index("v_r")
    f, vox, out, m = _pipeline()
    perm = [order.index(n) for n in DEFAULT]  # column of each default feature in the permuted arrays
    assert order != DEFAULT and perm != list(range(len(DEFAULT)))
    np.testing.assert_array_equal(f[:, perm], f_ref)
    np.testing.assert_array_equal(vox["voxel_coords"], vox_ref["voxel_coords"])
    np.testing.assert_array_equal(vox["voxel_features"][..., perm], vox_ref["voxel_features"])
    np.testing.assert_allclose(out, out_ref, rtol=0, atol=1e-6)
    np.testing.assert_array_equal(m, m_ref)
    assert m_ref.sum() > 0 and np.abs(out_ref).sum() > 0  # the comparison is not between empty outputs


def test_permuted_schema_without_reading_columns_by_name_would_differ(monkeypatch):
    # guard for the test above: the permuted arrays really do differ column-wise from the default ones
    f_ref = _pipeline()[0]
    monkeypatch.setattr(schema, "RADAR_FEATURES", _permutations()[0])
    f = _pipeline()[0]
    assert not np.array_equal(f, f_ref)


def test_radar_columns_helpers():
    c = radar_columns()
    assert c.dim == 8 and c["v_r"] == 4 and c.xyz == [0, 1, 2] and c.velocity == [3, 4, 5, 6]
    a = c.assemble(2, x=1, y=2, z=3, v_rel=4, v_r=5, v_rx=6, v_ry=7, dt=np.array([8, 9]))
    np.testing.assert_array_equal(a, [[1, 2, 3, 4, 5, 6, 7, 8], [1, 2, 3, 4, 5, 6, 7, 9]])
    with pytest.raises(ValueError, match="missing \\['dt'\\]"):
        c.assemble(1, x=1, y=2, z=3, v_rel=4, v_r=5, v_rx=6, v_ry=7)
    with pytest.raises(KeyError, match="no column 'rcs'"):
        c["rcs"]


@pytest.mark.parametrize("names,msg", [(("y", "x", "z", "v_rel", "v_r", "v_rx", "v_ry", "dt"), "first three"),
                                       (("x", "y", "z", "v_r", "v_r", "v_rx", "v_ry", "dt"), "duplicate"),
                                       (("x", "y", "z", "v_rel", "v_r", "v_rx", "dt"), "missing")])
def test_bad_layouts_are_refused(names, msg):
    with pytest.raises(ValueError, match=msg):
        RadarColumns(names, schema.REQUIRED_FEATURES)


def test_no_radar_layout_literals_outside_the_schema():
    """A copy of the feature tuple, a hard-coded radar width or a literal v_r column live nowhere but schema.py."""
    pkg = os.path.dirname(opencood_radar.__file__)
    pats = [re.compile(r"RADAR_FEATURES\s*=\s*\("),
            re.compile(r"RADAR_POINT_FEATURES\s*=\s*\d"),
            re.compile(r"v_r_index\s*(:\s*int)?\s*=\s*\d")]
    bad = []
    for root, dirs, files in os.walk(pkg):
        dirs[:] = [d for d in dirs if d != "__pycache__"]
        for fn in files:
            path = os.path.join(root, fn)
            if not fn.endswith(".py") or os.path.relpath(path, pkg) == os.path.join("data", "schema.py"):
                continue
            text = open(path, encoding="utf-8").read()
            bad += [f"{os.path.relpath(path, pkg)}: {p.pattern}" for p in pats if p.search(text)]
    assert not bad, bad


class _VoxelSamples(torch.utils.data.Dataset):
    def __init__(self):
        g = np.random.default_rng(1)
        self.items = [[{"voxel_features": g.normal(size=(m, 4, 3)).astype(np.float32),
                        "voxel_coords": g.integers(0, 9, (m, 3)).astype(np.int32),
                        "voxel_num_points": g.integers(1, 5, m).astype(np.int32)} for m in (3, 5)] for _ in range(2)]

    def __len__(self):
        return len(self.items)

    def __getitem__(self, i):
        return self.items[i]


def test_collate_in_a_loader_worker_equals_collate_here():
    """In a DataLoader worker the voxels are concatenated straight into shared memory (nothing copied again on
    the way to the training process); the batch equals the one collated in this process."""
    from opencood_radar.ops.collate import collate_voxels
    ds = _VoxelSamples()
    loader = torch.utils.data.DataLoader(ds, batch_size=None, num_workers=1, collate_fn=collate_voxels)
    for i, got in enumerate(loader):
        want = collate_voxels(ds[i])
        assert set(got) == set(want)
        for k in want:
            assert got[k].dtype == want[k].dtype and torch.equal(got[k], want[k]), k
    assert not collate_voxels(ds[0])["voxel_features"].is_shared()  # in this process: a plain tensor
