import os

import pytest
import yaml

from opencood_radar.errors import ConvertError
from opencood_radar.weather.convert import convert_dataset
from opencood_radar.weather.frames import frame_seed, scan
from opencood_radar.weather.pcd import read_points

from weather_helpers import make_source, tree_digest

CAV = os.path.join("train", "scene_0000", "101")


def _cli(*argv):
    from opencood_radar.tools.cli import main
    return main(["weather", *argv, "--no-progress"])


def test_fog_copy_layout_radar_identical_source_untouched(source, tmp_path):
    before = tree_digest(source)
    dst = str(tmp_path / "dst")
    assert _cli("--src", source, "--dst", dst, "--condition", "fog", "--seed", "7") == 0
    assert tree_digest(source) == before                           # source never written
    src_files, dst_files = tree_digest(source), tree_digest(dst)
    for rel, data in src_files.items():
        assert rel in dst_files, rel
        name = os.path.basename(rel)
        if name.endswith(".pcd") or (name.endswith(".png")):
            assert dst_files[rel] != data, rel                     # degraded
        else:                                                      # radar, yaml, depth: byte-identical
            assert dst_files[rel] == data, rel
    for ts in ("000000", "000002"):
        a, b = read_points(os.path.join(source, CAV, f"{ts}.pcd")), read_points(os.path.join(dst, CAV, f"{ts}.pcd"))
        assert 0 < len(b) < len(a)
    man = yaml.safe_load(open(os.path.join(dst, "weather_manifest.yaml")))
    frames, _ = scan(source)
    assert man["complete"] and man["counts"]["converted_now"] == 4 and man["counts"]["failed"] == 0
    assert man["frames"] == {f.key: frame_seed(7, f.key) for f in frames}
    assert man["parameters"]["condition"] == "fog" and man["parameters"]["fog_model"] == "moderate_advection"
    assert man["lidar_labels"]["lost"] > 0


def test_clear_is_a_byte_copy(source, tmp_path):
    dst = str(tmp_path / "clear")
    assert _cli("--src", source, "--dst", dst, "--condition", "clear", "--copy") == 0
    d = tree_digest(dst)
    assert all(d[k] == v for k, v in tree_digest(source).items())


def test_refuses_destination_inside_or_equal_or_containing_source(source, tmp_path):
    for dst in (source, os.path.join(source, "train", "out"), str(tmp_path)):
        with pytest.raises(ConvertError, match="--dst"):
            convert_dataset(source, dst, "fog", progress=False)
    assert _cli("--src", source, "--dst", source, "--condition", "fog") == 2


def test_refuses_foreign_or_differently_parametrised_destination(source, tmp_path):
    dst = tmp_path / "d"
    dst.mkdir()
    (dst / "keep.txt").write_text("x")
    with pytest.raises(ConvertError, match="not empty"):
        convert_dataset(source, str(dst), "fog", progress=False)
    dst2 = str(tmp_path / "d2")
    convert_dataset(source, dst2, "fog", progress=False, max_frames=1)
    with pytest.raises(ConvertError, match="other parameters"):
        convert_dataset(source, dst2, "fog", seed=1, progress=False)


def test_corrupt_frame_stops_by_default_and_is_skipped_on_request(source, tmp_path, capsys):
    bad = os.path.join(source, CAV, "000002.pcd")
    with open(bad, "wb") as fh:
        fh.write(b"VERSION 0.7\nFIELDS x y\nthis is not a pcd")
    key = f"{CAV}/000002".replace(os.sep, "/")
    # default fail-fast: stops at the bad frame (frames are converted in key order), exit 1
    dst0 = str(tmp_path / "dst0")
    rc = _cli("--src", source, "--dst", dst0, "--condition", "heavy_rain")
    out = capsys.readouterr()
    assert rc == 1 and "stopped at the first bad frame" in out.out and bad in out.out
    man = yaml.safe_load(open(os.path.join(dst0, "weather_manifest.yaml")))
    assert man["counts"] == {"frames": 4, "converted_now": 1, "already_done": 0, "failed": 1, "not_attempted": 2}
    assert man["stopped_on_error"] and not man["complete"] and man["bad_frames"] == []
    # --skip_bad_frames: the rest converts, the bad frame is counted and listed, exit 0 with a printed note
    dst = str(tmp_path / "dst")
    rc = _cli("--src", source, "--dst", dst, "--condition", "heavy_rain", "--skip_bad_frames")
    out = capsys.readouterr()
    assert rc == 0
    assert "1 failed" in out.out and bad in out.out and "1 bad frame(s) skipped" in out.out
    man = yaml.safe_load(open(os.path.join(dst, "weather_manifest.yaml")))
    assert man["counts"]["failed"] == 1 and man["counts"]["converted_now"] == 3 and not man["complete"]
    assert man["bad_frames"] == [key] and bad in man["failed"][key]
    assert not any(n.startswith("000002") for n in os.listdir(os.path.join(dst, CAV)))   # no half frame
    assert os.path.isfile(os.path.join(dst, CAV, "000000.pcd"))


def test_interrupted_run_resumes_without_redoing(source, tmp_path):
    dst = str(tmp_path / "dst")
    s1 = convert_dataset(source, dst, "soft_rain", seed=3, progress=False, max_frames=2)
    assert s1.converted == 2 and s1.stopped_early
    done = {}
    for base, _, files in os.walk(dst):
        for f in files:
            if f.endswith(".pcd"):
                st = os.stat(os.path.join(base, f))
                done[os.path.join(base, f)] = (st.st_ino, st.st_mtime_ns)
    assert len(done) == 2
    s2 = convert_dataset(source, dst, "soft_rain", seed=3, progress=False)
    assert s2.skipped == 2 and s2.converted == 2 and not s2.failed
    for p, st in done.items():                                     # finished frames not rewritten
        s = os.stat(p)
        assert (s.st_ino, s.st_mtime_ns) == st
    # the resumed result equals an uninterrupted run, byte for byte
    ref = str(tmp_path / "ref")
    convert_dataset(source, ref, "soft_rain", seed=3, progress=False)
    a = {k: v for k, v in tree_digest(dst).items() if not k.startswith(".weather_state") and "manifest" not in k}
    b = {k: v for k, v in tree_digest(ref).items() if not k.startswith(".weather_state") and "manifest" not in k}
    assert a == b
    # a damaged output of a finished frame is detected and only that frame is redone
    victim = os.path.join(dst, CAV, "000000.pcd")
    with open(victim, "r+b") as fh:
        fh.seek(-4, 2)
        fh.write(b"\x00\x01\x02\x03")
    s3 = convert_dataset(source, dst, "soft_rain", seed=3, progress=False)
    assert s3.converted == 1 and s3.skipped == 3
    rel = os.path.relpath(victim, dst)
    assert tree_digest(dst)[rel] == b[rel]


def test_parallel_equals_serial(source, tmp_path):
    a, b = str(tmp_path / "a"), str(tmp_path / "b")
    assert _cli("--src", source, "--dst", a, "--condition", "fog_rain", "--workers", "1") == 0
    assert _cli("--src", source, "--dst", b, "--condition", "fog_rain", "--workers", "2") == 0
    strip = lambda d: {k: v for k, v in d.items() if not k.startswith(".weather_state") and "manifest" not in k}
    assert strip(tree_digest(a)) == strip(tree_digest(b))


def test_camera_fog_without_depth_or_calibration_fails_clearly(tmp_path):
    """The hand-made source has no camera calibration in its YAML: no LiDAR route, so fog names the missing
    depth and the two ways out (a scalar depth, or camera weather off)."""
    src = make_source(str(tmp_path / "s"), frames=("000000",), cavs=("1",))
    os.remove(os.path.join(src, "train", "scene_0000", "1", "000000_camera1_depth.npy"))
    s = convert_dataset(src, str(tmp_path / "d"), "fog", progress=False)
    msg = next(iter(s.failed.values()))
    assert len(s.failed) == 1 and "camera1_depth.npy" in msg and "camera1" in msg and "--camera_weather off" in msg
    s = convert_dataset(src, str(tmp_path / "d2"), "fog", camera_depth=50.0, progress=False)
    assert not s.failed and s.converted == 1 and s.camera_routes == {"depth_map": 1, "scalar_depth": 1}
    s = convert_dataset(src, str(tmp_path / "d3"), "fog", camera_weather="off", progress=False)
    assert not s.failed and s.camera_routes == {"off": 2}


@pytest.mark.slow
def test_on_simulated_dataset(request, tmp_path):
    root = request.getfixturevalue("tiny_opv2v")
    dst = str(tmp_path / "fog")
    s = convert_dataset(root, dst, "fog_rain", progress=False, workers=2)
    assert not s.failed and s.converted == s.total > 0
    src_d, dst_d = tree_digest(root), tree_digest(dst)
    radar = [k for k in src_d if "_radar" in k]
    assert radar and all(src_d[k] == dst_d[k] for k in radar)


def test_cli_options_reach_manifest_and_bad_combinations_exit_2(source, tmp_path, capsys):
    dst = str(tmp_path / "v")
    assert _cli("--src", source, "--dst", dst, "--condition", "fog", "--visibility", "60") == 0
    man = yaml.safe_load(open(os.path.join(dst, "weather_manifest.yaml")))
    assert man["parameters"]["visibility_m"] == 60.0 and man["parameters"]["fog_model"] is None
    assert _cli("--src", source, "--dst", str(tmp_path / "x"), "--condition", "fog", "--rain-rate", "5") == 2
    assert "rain_rate" in capsys.readouterr().err
    assert not os.path.exists(str(tmp_path / "x"))
    assert _cli("--src", source, "--dst", str(tmp_path / "y"), "--condition", "rain", "--rain-rate", "25") == 0


def test_stale_temporaries_of_a_killed_run_are_removed(source, tmp_path):
    dst = str(tmp_path / "dst")
    convert_dataset(source, dst, "fog", progress=False, max_frames=1)
    stale = os.path.join(dst, CAV, ".000002.pcd.k1ll3d.tmp")
    os.makedirs(os.path.dirname(stale), exist_ok=True)
    open(stale, "wb").write(b"half")
    s = convert_dataset(source, dst, "fog", progress=False)
    assert s.converted == 3 and not os.path.exists(stale)


def test_written_files_get_umask_permissions(source, tmp_path):
    dst = str(tmp_path / "p")
    convert_dataset(source, dst, "heavy_rain", progress=False)
    umask = os.umask(0)
    os.umask(umask)
    for rel in (os.path.join(CAV, "000000.pcd"), os.path.join(CAV, "000000_camera0.png"), "weather_manifest.yaml"):
        assert os.stat(os.path.join(dst, rel)).st_mode & 0o777 == 0o666 & ~umask, rel
