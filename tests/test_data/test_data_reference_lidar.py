"""``reference_lidar``: the clean LiDAR of the same frames (denoising targets, e.g. AttFuse w/MDD) read from a
paired split and handed over as ``processed_de_lidar``, processed exactly as the split's own LiDAR."""
import copy
import glob
import os
import shutil

import numpy as np
import pytest

from data_synth import build_ds, tiny_hypes

from opencood_radar.data.io.lidar import read_lidar
from opencood_radar.data.io.pcd import write_lidar_pcd
from opencood_radar.errors import ConfigError, DataError


@pytest.fixture()
def paired(synth_root, tmp_path):
    """A "degraded" copy of the split (every other LiDAR point dropped, intensities halved), with the original
    split as its clean reference."""
    degraded = str(tmp_path / "degraded")
    shutil.copytree(synth_root["split_dir"], degraded)
    for p in glob.glob(os.path.join(degraded, "*", "*", "*.pcd")):
        pts = read_lidar(p)
        pts = pts[::2].copy()
        pts[:, 3] *= 0.5
        write_lidar_pcd(p, pts)
    return degraded, synth_root["split_dir"]


def _assert_voxels_equal(a, b):
    assert set(a) == set(b)
    for k in a:
        np.testing.assert_array_equal(np.asarray(a[k]), np.asarray(b[k]), err_msg=k)


@pytest.mark.parametrize("proj_first", [False, True])
def test_reference_voxels_are_the_clean_splits_own_lidar_voxels(paired, proj_first):
    degraded, clean = paired
    augs = [{"NAME": "random_world_rotation", "WORLD_ROT_ANGLE": [-0.5, 0.5]}]
    h = tiny_hypes(degraded, proj_first=proj_first, data_augment=augs,
                   reference_lidar={"root_dir": clean, "validate_dir": clean})
    ds = build_ds(h)
    # the clean split read as a split of its own, with the same augmentation draws (same seed, same index)
    ref = build_ds(tiny_hypes(clean, proj_first=proj_first, data_augment=augs))
    for i in (0, 2):
        got = ds[i]["ego"]
        want = ref[i]["ego"]
        assert len(got["processed_de_lidar"]) == len(got["processed_lidar"]) == got["cav_num"]
        for a, b in zip(got["processed_de_lidar"], want["processed_lidar"]):
            _assert_voxels_equal(a, b)
        # and it is not the degraded LiDAR
        n_deg = sum(int(v["voxel_num_points"].sum()) for v in got["processed_lidar"])
        n_ref = sum(int(v["voxel_num_points"].sum()) for v in got["processed_de_lidar"])
        assert n_ref > n_deg
    # the augmentation did move the points (so the equality above covers the reference moving with the LiDAR)
    plain = build_ds(tiny_hypes(degraded, proj_first=proj_first, reference_lidar={"root_dir": clean}))
    a0, p0 = ds[0]["ego"]["processed_de_lidar"][0], plain[0]["ego"]["processed_de_lidar"][0]
    assert a0["voxel_coords"].shape != p0["voxel_coords"].shape or not np.array_equal(a0["voxel_coords"], p0["voxel_coords"])
    b = ds.collate_batch_train([ds[0], ds[1]])["ego"]
    assert b["processed_de_lidar"]["voxel_coords"].shape[1] == 4
    assert set(b["processed_de_lidar"]["voxel_coords"][:, 0].tolist()) == set(range(int(b["record_len"].sum())))


def test_no_reference_no_key_and_validation_split_pairs_with_validate_dir(paired, tmp_path):
    degraded, clean = paired
    assert "processed_de_lidar" not in build_ds(tiny_hypes(degraded))[0]["ego"]
    # training reference only: the validation dataset has none
    h = tiny_hypes(degraded, reference_lidar={"root_dir": clean})
    assert build_ds(h)[0]["ego"]["processed_de_lidar"]
    assert "processed_de_lidar" not in build_ds(h, train=False)[0]["ego"]
    # deferred voxelisation carries the reference points too
    hd = copy.deepcopy(h)
    hd["preprocess"]["args"]["voxelize_on"] = "device"
    ds = build_ds(hd)
    b = ds.collate_batch_train([ds[0]])["ego"]
    from opencood_radar.ops.device_voxelize import is_deferred
    assert is_deferred(b["processed_de_lidar"])


def test_reference_errors_name_the_key_and_the_files(paired, tmp_path):
    degraded, clean = paired
    with pytest.raises(ConfigError, match=r"reference_lidar.root_dir: .* is not a folder"):
        build_ds(tiny_hypes(degraded, reference_lidar={"root_dir": str(tmp_path / "nope")}))
    with pytest.raises(ConfigError, match="is the split itself"):
        build_ds(tiny_hypes(degraded, reference_lidar={"root_dir": degraded}))
    with pytest.raises(ValueError, match="reference_lidar"):
        build_ds(tiny_hypes(degraded, reference_lidar={"train_dir": clean}))
    partial = str(tmp_path / "partial")
    shutil.copytree(clean, partial)
    victim = sorted(glob.glob(os.path.join(partial, "*", "*", "*.pcd")))[0]
    os.remove(victim)
    ds = build_ds(tiny_hypes(degraded, reference_lidar={"root_dir": partial}))
    with pytest.raises(DataError, match=r"reference_lidar: no clean LiDAR for .*" + os.path.basename(victim)):
        for i in range(len(ds)):
            ds[i]


def test_v2xr_style_weather_file_next_to_the_clean_one(synth_root, tmp_path):
    """V2X-R keeps the weather LiDAR next to the clean one (``<ts>_fog.pcd`` beside ``<ts>.pcd``):
    ``lidar.file_name`` reads the fog file, ``reference_lidar.file_name`` the clean one of the same folder."""
    split = str(tmp_path / "v2xr")
    shutil.copytree(synth_root["split_dir"], split)
    for p in glob.glob(os.path.join(split, "*", "*", "*.pcd")):
        pts = read_lidar(p)[::3].copy()
        write_lidar_pcd(p[:-4] + "_fog.pcd", pts)
    fog = build_ds(tiny_hypes(split, lidar={"file_name": "{ts}_fog.pcd"}))
    clean = build_ds(tiny_hypes(split))
    paired = build_ds(tiny_hypes(split, lidar={"file_name": "{ts}_fog.pcd"},
                                 reference_lidar={"file_name": "{ts}.pcd"}))
    assert len(fog) == len(clean) == len(paired)  # the _fog files are not taken for frames of their own
    for i in (0, 3):
        f, c, p = fog[i]["ego"], clean[i]["ego"], paired[i]["ego"]
        for a, b in zip(p["processed_lidar"], f["processed_lidar"]):
            _assert_voxels_equal(a, b)
        for a, b in zip(p["processed_de_lidar"], c["processed_lidar"]):
            _assert_voxels_equal(a, b)
        assert sum(int(v["voxel_num_points"].sum()) for v in f["processed_lidar"]) < \
            sum(int(v["voxel_num_points"].sum()) for v in c["processed_lidar"])
    # the validation dataset pairs the same way (file_name applies to every split)
    assert "processed_de_lidar" in build_ds(tiny_hypes(split, lidar={"file_name": "{ts}_fog.pcd"},
                                                        reference_lidar={"file_name": "{ts}.pcd"}), train=False)[0]["ego"]
    with pytest.raises(ConfigError, match="is the split itself"):
        build_ds(tiny_hypes(split, reference_lidar={"file_name": "{ts}.pcd"}, lidar={"file_name": "{ts}.pcd"}))
    with pytest.raises(ConfigError, match=r"lidar.file_name: expected a file name pattern with \{ts\}"):
        build_ds(tiny_hypes(split, lidar={"file_name": "fog.pcd"}))
    with pytest.raises(ConfigError, match=r"reference_lidar.file_name: .*LiDAR extension"):
        build_ds(tiny_hypes(split, reference_lidar={"file_name": "{ts}_clean.png"}))
    victim = sorted(glob.glob(os.path.join(split, "*", "*", "*_fog.pcd")))[-1]
    os.remove(victim)
    with pytest.raises(DataError, match=os.path.basename(victim)):
        for i in range(len(fog)):
            fog[i]
