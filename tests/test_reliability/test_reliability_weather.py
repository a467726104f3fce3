"""Reliability of the weather converter (``opencood-radar weather``): folders the dataset reads are converted
(symlinked and dot-prefixed scenario / CAV folders), nothing is left out without a word, bad frames stop the
run by default or are skipped and listed on request, and redone frames leave no hidden links behind."""
import os

import numpy as np
import pytest
import yaml

from opencood_radar.data.layout import index_split
from opencood_radar.errors import ConvertError
from opencood_radar.weather.convert import convert_dataset
from opencood_radar.weather.pcd import write_points


def _cli(*argv):
    from opencood_radar.tools.cli import main
    return main(["weather", *argv, "--no-progress"])


def _cav(folder, frames=("000000", "000001", "000002"), seed=0):
    os.makedirs(folder, exist_ok=True)
    rng = np.random.default_rng(seed)
    for ts in frames:
        d = rng.normal(size=(400, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        pts = np.c_[d * rng.uniform(2, 80, (400, 1)), rng.uniform(0.1, 1, 400)].astype(np.float32)
        write_points(os.path.join(folder, f"{ts}.pcd"), pts)
        with open(os.path.join(folder, f"{ts}.yaml"), "w") as fh:
            yaml.safe_dump({"lidar_pose": [0.0] * 6, "vehicles": {}}, fh)
        np.save(os.path.join(folder, f"{ts}_radar0.npy"), rng.normal(size=(20, 4)).astype(np.float32))


def _tree(tmp_path):
    """src/train/{scene_a, scene_b -> outside/scene_b (symlink), .scene_c}/{cav 1, .7 (dot), 9 -> outside}."""
    src, outside = tmp_path / "src", tmp_path / "outside"
    split = src / "train"
    _cav(str(split / "scene_a" / "1"), seed=1)
    _cav(str(split / "scene_a" / ".7"), seed=2)                 # dot-prefixed CAV folder
    _cav(str(outside / "cav9"), seed=3)
    os.symlink(str(outside / "cav9"), str(split / "scene_a" / "9"))   # symlinked CAV folder
    _cav(str(outside / "scene_b" / "1"), seed=4)
    os.symlink(str(outside / "scene_b"), str(split / "scene_b"))     # symlinked scenario folder
    _cav(str(split / ".scene_c" / "1"), seed=5)                 # dot-prefixed scenario folder
    return str(src)


def _dataset_frames(src):
    keys = set()
    for sc in index_split(os.path.join(src, "train")):
        for cav in sc.cavs:
            keys |= {f"train/{sc.name}/{cav}/{ts}" for ts in sc.cav_ts[cav]}
    return keys


def test_converter_reads_symlinked_and_dot_folders_like_the_dataset(tmp_path, capsys):
    # before: 6 of the 15 frames the dataset reads were converted, exit 0, no word about the rest
    src = _tree(tmp_path)
    expected = _dataset_frames(src)
    assert len(expected) == 15
    dst = str(tmp_path / "dst")
    assert _cli("--src", src, "--dst", dst, "--condition", "heavy_rain") == 0
    man = yaml.safe_load(open(os.path.join(dst, "weather_manifest.yaml")))
    assert set(man["frames"]) == expected
    assert man["counts"]["converted_now"] == 15 and man["complete"]
    for key in expected:                                         # every LiDAR file exists and was degraded
        p = os.path.join(dst, key + ".pcd")
        assert os.path.isfile(p) and open(p, "rb").read() != open(os.path.join(src, key + ".pcd"), "rb").read()
    assert index_split(os.path.join(dst, "train"))               # the copy is itself a readable dataset
    assert {f"train/{sc.name}/{c}/{t}" for sc in index_split(os.path.join(dst, "train"))
            for c in sc.cavs for t in sc.cav_ts[c]} == expected


def test_symlink_loop_is_walked_once_and_reported(tmp_path, capsys):
    src = _tree(tmp_path)
    os.symlink(os.path.join(src, "train"), os.path.join(src, "train", "scene_a", "loop"))
    dst = str(tmp_path / "dst")
    assert _cli("--src", src, "--dst", dst, "--condition", "soft_rain") == 0
    out = capsys.readouterr().out
    assert "left out train/scene_a/loop: symlink to a folder already converted" in out
    man = yaml.safe_load(open(os.path.join(dst, "weather_manifest.yaml")))
    assert len(man["frames"]) == 15
    assert {"path": "train/scene_a/loop", "why": man["left_out"][0]["why"]} in man["left_out"]


def test_dot_files_and_state_folders_are_listed_not_silently_dropped(tmp_path, capsys):
    src = _tree(tmp_path)
    open(os.path.join(src, "train", "scene_a", "1", ".000000.pcd.swp"), "wb").write(b"x")
    dst = str(tmp_path / "dst")
    assert _cli("--src", src, "--dst", dst, "--condition", "clear") == 0
    assert "left out train/scene_a/1/.000000.pcd.swp: dot-prefixed file" in capsys.readouterr().out
    # converting a conversion: its own .weather_state is not data, and is said so
    dst2 = str(tmp_path / "dst2")
    assert _cli("--src", dst, "--dst", dst2, "--condition", "soft_rain") == 0
    assert "left out .weather_state: the converter's own state folder" in capsys.readouterr().out
    assert len(yaml.safe_load(open(os.path.join(dst2, "weather_manifest.yaml")))["frames"]) == 15


def test_a_symlink_into_the_destination_is_refused(tmp_path, capsys):
    src = _tree(tmp_path)
    dst = tmp_path / "dst"
    dst.mkdir()
    os.symlink(str(dst), os.path.join(src, "train", "scene_d"))
    with pytest.raises(ConvertError, match="inside the destination"):
        convert_dataset(src, str(dst), "fog", progress=False)
    assert _cli("--src", src, "--dst", str(dst), "--condition", "fog") == 2


def test_bad_frame_fail_fast_by_default_skip_bad_frames_lists_it(tmp_path, capsys):
    # before: every bad frame was reported and the rest converted (no fail-fast, no opt-in)
    src = _tree(tmp_path)
    bad = os.path.join(src, "train", "scene_a", "1", "000001.pcd")
    open(bad, "wb").write(b"VERSION 0.7\nFIELDS x\nnot a point cloud")
    dst = str(tmp_path / "a")
    assert _cli("--src", src, "--dst", dst, "--condition", "fog") == 1
    out = capsys.readouterr().out
    assert bad in out and "stopped at the first bad frame" in out
    man = yaml.safe_load(open(os.path.join(dst, "weather_manifest.yaml")))
    assert man["stopped_on_error"] and not man["complete"] and man["counts"]["not_attempted"] > 0
    dst = str(tmp_path / "b")
    assert _cli("--src", src, "--dst", dst, "--condition", "fog", "--skip_bad_frames") == 0
    out = capsys.readouterr().out
    assert "1 bad frame(s) skipped" in out and bad in out
    man = yaml.safe_load(open(os.path.join(dst, "weather_manifest.yaml")))
    assert man["bad_frames"] == ["train/scene_a/1/000001"] and man["counts"]["converted_now"] == 14
    assert not man["complete"] and man["on_bad_frame"].startswith("skip")
    assert not any(n.startswith("000001") for n in os.listdir(os.path.join(dst, "train", "scene_a", "1")))


def test_redone_frames_leave_no_hidden_links(tmp_path):
    # before: every re-linked file of a redone frame left a hidden '.<name>.<pid>.<ns>.lnk' hard link
    src = _tree(tmp_path)
    dst = str(tmp_path / "dst")
    convert_dataset(src, dst, "soft_rain", progress=False)
    victim = os.path.join(dst, "train", "scene_a", "1", "000000.pcd")
    with open(victim, "r+b") as fh:
        fh.seek(-4, 2)
        fh.write(b"\0\0\0\0")
    for marker in ("000001.done", "000002.done"):                # and two frames whose markers were lost
        os.remove(os.path.join(dst, ".weather_state", "train", "scene_a", "1", marker))
    s = convert_dataset(src, dst, "soft_rain", progress=False)
    assert s.converted == 3 and s.skipped == 12
    hidden = [os.path.join(b, f) for b, _, fs in os.walk(dst) for f in fs if f.endswith(".lnk") or f.endswith(".tmp")]
    assert hidden == []
    # and the pass-through files are still the source's own bytes
    assert open(os.path.join(dst, "train", "scene_a", "1", "000001_radar0.npy"), "rb").read() == \
        open(os.path.join(src, "train", "scene_a", "1", "000001_radar0.npy"), "rb").read()


@pytest.mark.parametrize("cut", ["point_boundary", "header_only"])
def test_truncated_lidar_is_a_bad_frame_not_rewritten_as_a_well_formed_one(tmp_path, capsys, cut):
    # before: a .pcd cut at a point boundary (or header-only) was read short and written out as a valid PCD
    src = _tree(tmp_path)
    victim = os.path.join(src, "train", "scene_a", "1", "000002.pcd")
    data = open(victim, "rb").read()
    head = data.index(b"DATA binary\n") + len(b"DATA binary\n")
    body = data[head:]
    with open(victim, "wb") as fh:
        fh.write(data[:head] + (body[: 16 * (len(body) // 32)] if cut == "point_boundary" else b""))
    dst = str(tmp_path / "dst")
    assert _cli("--src", src, "--dst", dst, "--condition", "soft_rain", "--skip_bad_frames") == 0
    out = capsys.readouterr().out
    assert victim in out and "1 bad frame(s) skipped" in out
    assert not os.path.exists(os.path.join(dst, "train", "scene_a", "1", "000002.pcd"))
