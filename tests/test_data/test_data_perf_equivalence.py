"""The fast paths of the data pipeline give exactly the results of the plain definitions (correctness only;
speed is measured by ``python -m opencood_radar.bench.data_getitem``, never asserted)."""
from __future__ import annotations

import glob
import math
import os
import random

import numpy as np
import pytest
import torch
import yaml

from opencood_radar.data.io import frame_yaml as layout  # the frame-yaml parser (moved out of layout.py)
from opencood_radar.data.io.issues import drop_nonfinite
from opencood_radar.ops.point_masks import mask_ego_points, mask_points_by_range
from opencood_radar.data.sources.opv2v_r import project_world_objects
from opencood_radar.data.voxel_preprocessor import RadarVoxelPreprocessor
from opencood_radar.ops.voxelize import voxelize_numpy, voxelize_torch

RANGE = [-4.0, -2.0, -1.0, 4.0, 2.0, 1.0]
VOXEL = [0.5, 0.5, 1.0]


def reference_voxelize(points: np.ndarray, voxel_size, lidar_range, P: int, max_voxels: int):
    """Point-by-point statement of the policy in voxelize.py's docstring."""
    pts = np.asarray(points)
    if pts.dtype not in (np.float32, np.float64):
        pts = pts.astype(np.float32)
    vmin = np.asarray(lidar_range, np.float32)[:3]
    vsz = np.asarray(voxel_size, np.float32)
    grid = np.round((np.asarray(lidar_range[3:], np.float64) - lidar_range[:3]) / np.asarray(voxel_size)).astype(int)
    vox, order = {}, []
    for p in pts:
        with np.errstate(invalid="ignore"):
            f = np.floor((p[:3].astype(np.float32) - vmin) / vsz)
        if not (np.all(f >= 0) and np.all(f < grid)):
            continue
        ijk = tuple(int(v) for v in f)
        if ijk not in vox:
            if len(order) >= max_voxels:
                continue
            vox[ijk] = []
            order.append(ijk)
        if len(vox[ijk]) < P:
            vox[ijk].append(p)
    m = len(order)
    feats = np.zeros((m, P, pts.shape[1]), pts.dtype)
    for i, k in enumerate(order):
        feats[i, : len(vox[k])] = np.stack(vox[k])
    coords = np.array([[k[2], k[1], k[0]] for k in order], np.int32).reshape(m, 3)
    num = np.array([len(vox[k]) for k in order], np.int32)
    return {"voxel_features": feats, "voxel_coords": coords, "voxel_num_points": num}


def _same(a: dict, b: dict) -> bool:
    return all(np.asarray(a[k]).dtype == np.asarray(b[k]).dtype and np.asarray(a[k]).shape == np.asarray(b[k]).shape
               and np.asarray(a[k]).tobytes() == np.asarray(b[k]).tobytes() for k in ("voxel_features", "voxel_coords",
                                                                                       "voxel_num_points"))


def _cases():
    rng = np.random.default_rng(0)
    base = rng.uniform([-5, -3, -1.5, 0], [5, 3, 1.5, 1], (400, 4)).astype(np.float32)
    dup = np.repeat(base[:20], 15, axis=0)[rng.permutation(300)]
    bad = base.copy()
    bad[::9, 0], bad[::13, 1], bad[::17, 2] = np.nan, np.inf, -np.inf
    return [(base, 4, 1000), (base, 2, 7), (dup, 5, 1000), (dup, 100, 3), (bad, 3, 50),
            (rng.uniform(-5, 5, (200, 8)), 3, 40), (rng.integers(-4, 4, (100, 4)), 2, 30),
            (base[:1], 4, 10), (base[:0], 4, 10), (base, 4, 0), (base[:, :3].copy(), 6, 1000)]


@pytest.mark.parametrize("case", range(len(_cases())))
def test_voxelisers_match_reference_policy(case):
    pts, P, M = _cases()[case]
    ref = reference_voxelize(pts, VOXEL, RANGE, P, M)
    assert _same(voxelize_numpy(pts, VOXEL, RANGE, P, M), ref)
    assert _same({k: v.numpy() for k, v in voxelize_torch(torch.as_tensor(pts), VOXEL, RANGE, P, M).items()}, ref)
    assert _same(voxelize_numpy(np.asfortranarray(pts), VOXEL, RANGE, P, M), ref)


def test_preprocess_is_numpy_and_equals_voxelize_torch():
    pts = _cases()[0][0]
    pre = RadarVoxelPreprocessor({"core_method": "RadarVoxelPreprocessor", "cav_lidar_range": RANGE,
                                  "args": {"voxel_size": VOXEL, "max_points_per_voxel": 4, "max_voxel_train": 30}},
                                 train=True)
    out = pre.preprocess(pts)
    assert all(isinstance(v, np.ndarray) for v in out.values())
    assert out["voxel_features"].shape[0] == 30
    assert _same(out, {k: v.numpy() for k, v in pre.voxelize(torch.from_numpy(pts)).items()})


def test_point_masks_equal_boolean_indexing():
    rng = np.random.default_rng(1)
    pts = rng.uniform(-150, 150, (500, 8)).astype(np.float32)
    pts[:50, :2] = rng.uniform(-2, 2, (50, 2))
    for got, want in ((mask_points_by_range(pts, [-140, -40, -4, 140, 40, 4]),
                       pts[(pts[:, 0] > -140) & (pts[:, 0] < 140) & (pts[:, 1] > -40) & (pts[:, 1] < 40)
                           & (pts[:, 2] > -4) & (pts[:, 2] < 4)]),
                      (mask_ego_points(pts), pts[~((np.abs(pts[:, 0]) <= 1.95) & (np.abs(pts[:, 1]) <= 1.1))])):
        assert got.dtype == want.dtype and got.flags.c_contiguous and np.array_equal(got, want)
    assert 0 < mask_points_by_range(pts, [-140, -40, -4, 140, 40, 4]).shape[0] < 500


def test_drop_nonfinite_matches_row_test():
    rng = np.random.default_rng(2)
    a = rng.normal(size=(300, 5))
    a[7, 2], a[8, 0], a[299, 4] = np.nan, np.inf, -np.inf
    got = drop_nonfinite(a, "x.npy", None, "k")
    assert np.array_equal(got, a[np.isfinite(a).all(axis=1)]) and got.shape == (297, 5)
    clean = rng.normal(size=(10, 4))
    assert drop_nonfinite(clean, "x.npy", None, "k") is clean


def _project_one_by_one(vehicles, target_pose, gt_range, min_corners=8):
    """The plain statement of project_world_objects: one object at a time."""
    from opencood_radar.ops.boxes import boxes_to_corners_3d, corners_to_boxes
    from opencood_radar.utils.transforms import x_to_world
    out = {}
    r = np.asarray(gt_range, np.float64)
    T_target = np.linalg.inv(x_to_world(target_pose))
    for oid, o in vehicles.items():
        pose = [o["location"][i] + o["center"][i] for i in range(3)] + list(o["angle"])
        e = o["extent"]
        local = boxes_to_corners_3d(np.array([[0, 0, 0, 2 * e[2], 2 * e[1], 2 * e[0], 0.0]]), "hwl")[0]
        T = T_target @ x_to_world(pose)
        corners = local @ T[:3, :3].T + T[:3, 3]
        if np.all((corners >= r[:3]) & (corners <= r[3:6]), axis=1).sum() >= min_corners:
            out[int(oid)] = corners_to_boxes(corners[None], "hwl")[0]
    return out


def test_project_world_objects_equals_object_by_object():
    rng = np.random.default_rng(5)
    veh = {int(i): {"location": rng.uniform([-80, -50, -1], [80, 50, 1]).tolist(), "center": [0.1, 0.0, 0.8],
                    "angle": rng.uniform([-3, -180, -3], [3, 180, 3]).tolist(),
                    "extent": rng.uniform([1.5, 0.7, 0.6], [3, 1.2, 1.0]).tolist()} for i in rng.permutation(200)}
    pose, rng_ = [3.0, -2.0, 1.9, 0.5, 37.0, -1.0], [-60, -30, -4, 60, 30, 4]
    got, want = project_world_objects(veh, pose, rng_), _project_one_by_one(veh, pose, rng_)
    assert list(got) == list(want) and 20 < len(got) < 200  # some boxes fall outside the range, some inside
    assert all(np.allclose(got[k], want[k], rtol=0, atol=1e-9) for k in got)
    assert project_world_objects({}, pose, rng_) == {} and project_world_objects(veh, pose, rng_, skip=set(veh)) == {}


@pytest.mark.parametrize("bad, msg", [({"location": [0, 0]}, "location: expected 3 numbers"),
                                      ({"extent": [1.0, 0.0, 1.0]}, "every half size must be > 0"),
                                      ({"angle": [0, float("nan"), 0]}, "non-finite"),
                                      ({"center": "abc"}, "center: expected 3 numbers"),
                                      ({"center": None}, "center: expected 3 numbers")])
def test_check_objects_names_the_bad_object(bad, msg):
    from opencood_radar.data.fusion.base import check_objects
    from opencood_radar.errors import DataError
    good = {"location": [1.0, 2.0, 0.0], "center": [0, 0, 0.8], "angle": [0, 10.0, 0], "extent": [2.0, 1.0, 0.8]}
    objs = {i: dict(good) for i in range(5)}
    assert check_objects(objs, "f.yaml") is objs
    objs[3] = dict(good, **bad)
    with pytest.raises(DataError, match=r"f\.yaml: vehicles\.3\." + list(bad)[0]) as e:
        check_objects(objs, "f.yaml")
    assert msg in str(e.value)
    with pytest.raises(DataError, match=r"vehicles\.4: expected a mapping"):
        check_objects({**objs, 3: good, 4: [1, 2]}, "f.yaml")


def test_keyed_frame_read_takes_the_sliced_path(tiny_opv2v, monkeypatch):
    """read_frame_yaml_keys parses only the kept blocks of a simulator frame (no fallback to the full read)."""
    files = [f for f in sorted(glob.glob(os.path.join(str(tiny_opv2v), "*", "*", "*", "*.yaml")))
             if os.path.basename(f)[:1].isdigit()][:10]
    want = {f: {k: v for k, v in layout.read_frame_yaml(f).items() if k in ("lidar_pose",) or k.startswith("radar")}
            for f in files}

    def no_full(path):
        raise AssertionError(f"fell back to the full read of {path}")

    monkeypatch.setattr(layout, "read_frame_yaml", no_full)
    for f in files:
        assert layout.read_frame_yaml_keys(f, ("lidar_pose",)) == want[f]


def test_project_world_objects_skip_only_drops_skipped_ids():
    veh = {i: {"location": [3.0 * i, 1.0, 0.0], "center": [0, 0, 0.8], "angle": [0, 10.0 * i, 0],
               "extent": [2.0, 1.0, 0.8]} for i in range(6)}
    full = project_world_objects(veh, [1.0, 0, 1.9, 0, 5.0, 0], [-140, -40, -4, 140, 40, 4])
    part = project_world_objects(veh, [1.0, 0, 1.9, 0, 5.0, 0], [-140, -40, -4, 140, 40, 4], skip={1, 4})
    assert list(part) == [0, 2, 3, 5] and all(np.array_equal(part[k], full[k]) for k in part)


# ------------------------------------------------------------------------------------------- yaml
def _sig(o):
    if isinstance(o, dict):
        return ("d", tuple((_sig(k), _sig(v)) for k, v in o.items()))
    if isinstance(o, list):
        return ("l", tuple(_sig(v) for v in o))
    return (type(o).__name__, repr(o))


def _load_both(text):
    out = []
    for fn in (lambda t: yaml.load(t, Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader)), layout.load_yaml_text):
        try:
            out.append(_sig(fn(text)))
        except yaml.YAMLError as exc:
            out.append(("error", type(exc).__name__))
    return out


def test_fast_yaml_equals_pyyaml_on_simulator_frames(tiny_opv2v):
    files = sorted(glob.glob(os.path.join(str(tiny_opv2v), "*", "*", "*", "*.yaml")))[:40]
    assert files
    for f in files:
        text = open(f).read()
        a, b = _load_both(text)
        assert a == b, f
        if os.path.basename(f)[:1].isdigit():  # frame yamls take the fast path (else this test is vacuous)
            layout._fast_parse(text)


EDGE = ["a: 1\n- b\n", "a:\n- 1\nb: 2\n", "a:\n  - 1\n  - 2\nb:\n", "a:\n b: 1\n  c: 2\n", "a: [1, 2\n",
        "a: [1,2,3]\n", "a: [ 1 , 2 ]\n", "- [1, 2]\n- [3]\n", "a:\n  b:\n    c: 1\n  d: 2\ne: 3\n", "a: 1\n\nb: 2\n",
        " a: 1\n", "a: 1", "a: b: c\n", "a:b\n", "a: -\n", "-1: x\n-2:\n  - 1\n", "a:\n- - 1\n", "a: 1 \n",
        "a:  1\n", "a : 1\n", "x\n", "1\n", "a: 1\na: 2\n", "a:\nb:\n", "a: [1, [2]]\n", "a: [1, ]\n", "a: []\n",
        "-\n", "a: x y\n", "a: x  y\n", "a: &x [1, 2]\nb: *x\n", "b: &b {x: 1}\nd:\n  <<: *b\n", "a: 2001-12-14\n",
        "a: [1e-05, 1.0e-05, .inf, -.Inf, .nan, 0x1f, 0o17, 1_000, 0b11, 190:20:30, yes, No, ~, 012, +1.5]\n",
        "? [1, 2]\n: 3\n", "a: 'q'\n",
        "a: [1.5, -0.0, 0.0, 1., -1., 00.5, 007, 0, -0, 10, 1.0e-05, 1.0E+05, 1.0e5, 1e+5, 1.5e-3, 9" + "9" * 30 + "]\n",
        "a:\n- 1.25\n- -3\n- 0123\n- 1_0.5\n- 1.2.3\n- -1.0e-07\n", "a: 1\n  \nb: 2\n", "a: 1\n...\n", "a: 1\n---\nb: 2\n",
        "a:\n-  1\n", "a:\n -\n", "a: 1\nb: 2 \n", "a:\n  - 1\n  -   2\n", "a: 1 # c\n", "", "---\na: 1\n", "a: \u00e9\n", "a: [-, 1]\n", "a: [--1]\n"]


@pytest.mark.parametrize("text", EDGE)
def test_fast_yaml_equals_pyyaml_on_edge_cases(text):
    a, b = _load_both(text)
    assert a == b


def test_fast_yaml_equals_pyyaml_on_random_dumps():
    rng = random.Random(0)
    words = ["abc", "camera0", "a b", "x-y", "x:y", "-x", "yes", "1", "", "#", "é", "a, b", "2001-12-14", "~"]

    def obj(d=0):
        r = rng.random()
        if d > 3 or r < 0.45:
            return rng.choice([rng.uniform(-1e3, 1e3), rng.randint(-10 ** 6, 10 ** 6), float("nan"), 1e-7, -0.0,
                               math.inf, True, None, rng.choice(words)])
        if r < 0.75:
            return [obj(d + 1) for _ in range(rng.randint(0, 4))]
        return {rng.choice(words + [rng.randint(-9, 99)]): obj(d + 1) for _ in range(rng.randint(0, 4))}

    fast = 0
    for _ in range(300):
        o = obj()
        for flow in (None, False):
            text = yaml.safe_dump(o, default_flow_style=flow, sort_keys=False)
            a, b = _load_both(text)
            assert a == b, text
            try:
                layout._fast_parse(text)
                fast += 1
            except layout._Fallback:
                pass
    assert fast > 20  # the fast path itself was exercised
