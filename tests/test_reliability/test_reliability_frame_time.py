"""Reliability of frame time: the ego velocity of Eq. (1) from the timestamps, not the list position.

The issue's three cases on a CAV driving straight at 8.51 m/s: a dropped frame (8.51 must come out, not 17.01),
timestamps ``8, 9, 10`` (numeric order, not ``10, 8, 9``), a repeated frame (not 0 then 17.01); plus a duplicate
timestamp value, an implausible pose jump (refused, naming the frame), and the time steps of the layout."""
import glob
import os
import shutil
import sys
import warnings

import numpy as np
import pytest
import yaml

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "test_data"))
from data_synth import build_ds, tiny_hypes, write_synthetic_split  # noqa: E402

from opencood_radar.data.layout import index_split, seconds_between, sorted_timestamps, timestamp_step
from opencood_radar.errors import DataError

SPEED = 8.51


@pytest.fixture(scope="module")
def split(tmp_path_factory):
    root = tmp_path_factory.mktemp("frame_time")
    return write_synthetic_split(root, "train", frames=5, n_cavs=1, cav_speed=SPEED, camera=False)["split_dir"]


def _copy(split, tmp_path):
    dst = str(tmp_path / "train")
    shutil.copytree(split, dst)
    return os.path.join(dst, "scene_0000", "100"), dst


def _ds(split_dir, mode="backward"):
    h = tiny_hypes(split_dir, modality=(False, True, False), history=0)
    h["radar"]["ego_velocity"] = mode
    return build_ds(h)


def _speeds(split_dir, mode="backward"):
    ds = _ds(split_dir, mode)
    scen = ds.scenarios[0]
    return scen.timestamps, [float(np.linalg.norm(ds.ego_motion(scen, "100", i)[0])) for i in range(len(scen.timestamps))], ds


def test_clean_sequence_gives_the_speed(split):
    ts, v, _ = _speeds(split)
    assert ts == ["000000", "000002", "000004", "000006", "000008"]
    np.testing.assert_allclose(v, SPEED, atol=1e-3)  # frame 0 from ego_speed, the rest from the poses


@pytest.mark.parametrize("mode", ["backward", "central"])
def test_dropped_frame_gives_the_true_speed_not_twice_it(split, tmp_path, mode):
    cav, dst = _copy(split, tmp_path)
    for f in glob.glob(os.path.join(cav, "000004*")):
        os.remove(f)
    ts, v, _ = _speeds(dst, mode)
    assert ts == ["000000", "000002", "000006", "000008"]
    np.testing.assert_allclose(v, SPEED, atol=1e-3)  # before the fix: 17.01 at 000006


def test_timestamps_8_9_10_sort_numerically(split, tmp_path):
    cav, dst = _copy(split, tmp_path)
    for f in glob.glob(os.path.join(cav, "*")):  # 000000..000008 -> 6, 7, 8, 9, 10 (step 1 per frame)
        base = os.path.basename(f)
        new = str(int(base[:6]) // 2 + 6) + base[6:]
        os.rename(f, os.path.join(cav, new))
    ts, v, _ = _speeds(dst)
    assert ts == ["6", "7", "8", "9", "10"]  # before the fix: '10' sorted first and gave -17.01
    np.testing.assert_allclose(v, SPEED, atol=1e-3)


def test_repeated_frame_is_counted_and_carries_the_previous_motion(split, tmp_path):
    cav, dst = _copy(split, tmp_path)
    for ext in (".yaml", "_radar0.npy", "_radar1.npy", "_radar2.npy", "_radar3.npy", "_radar4.npy", "_radar5.npy"):
        shutil.copyfile(os.path.join(cav, "000002" + ext), os.path.join(cav, "000004" + ext))  # 4 repeats 2
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ts, v, ds = _speeds(dst)
    np.testing.assert_allclose(v, SPEED, atol=1e-3)  # before the fix: 0 at 000004, then 17.01 at 000006
    assert ds.issues.get("repeated_frame") == 1


def test_standing_vehicle_is_zero_not_a_repeat(split, tmp_path):
    cav, dst = _copy(split, tmp_path)
    for f in sorted(glob.glob(os.path.join(cav, "*.yaml"))):
        with open(f) as fh:
            meta = yaml.safe_load(fh)
        meta["lidar_pose"][:2] = [5.0, -3.0]
        meta["ego_speed"] = 0.0
        with open(f, "w") as fh:
            yaml.safe_dump(meta, fh)
    ts, v, ds = _speeds(dst)
    np.testing.assert_allclose(v, 0.0, atol=1e-9)
    assert ds.issues.get("repeated_frame") == 0


def test_duplicate_timestamp_value_is_skipped_and_warned(split, tmp_path):
    cav, dst = _copy(split, tmp_path)
    shutil.copyfile(os.path.join(cav, "000004.yaml"), os.path.join(cav, "4.yaml"))
    with pytest.warns(UserWarning, match="duplicate timestamp"):
        scen = index_split(dst)[0]
    assert scen.timestamps == ["000000", "000002", "000004", "000006", "000008"]
    assert scen.duplicate_timestamps == ["4"]


def test_implausible_pose_jump_is_refused_naming_the_frame(split, tmp_path):
    cav, dst = _copy(split, tmp_path)
    path = os.path.join(cav, "000006.yaml")
    with open(path) as fh:
        meta = yaml.safe_load(fh)
    meta["lidar_pose"][0] += 50.0  # 500 m/s
    with open(path, "w") as fh:
        yaml.safe_dump(meta, fh)
    ds = _ds(dst)
    with pytest.raises(DataError, match=r"000006\.yaml: ego velocity .* beyond the plausible"):
        ds.ego_motion(ds.scenarios[0], "100", 3)


def test_layout_time_helpers():
    assert sorted_timestamps({"10", "8", "9"}) == (["8", "9", "10"], [])
    assert timestamp_step(["000000", "000002", "000006", "000008"]) == 2
    assert timestamp_step(["8", "9", "10"]) == 1
    assert timestamp_step(["000000"]) == 2
    assert seconds_between("000002", "000006", 0.1, 2) == pytest.approx(0.2)


def test_history_age_counts_a_dropped_frame(split, tmp_path):
    from opencood_radar.config.radar_schema import radar_columns

    cav, dst = _copy(split, tmp_path)
    for f in glob.glob(os.path.join(cav, "000004*")):
        os.remove(f)
    h = tiny_hypes(dst, modality=(False, True, False), history=1)
    ds = build_ds(h)
    feats = ds.radar_features(ds.scenarios[0], "100", 2)  # 000006 with its history frame 000002
    ages = np.unique(np.round(feats[:, radar_columns()["dt"]], 6))
    np.testing.assert_allclose(ages, [0.0, 0.2], atol=1e-6)  # before: 0.1 for a scan 0.2 s old
