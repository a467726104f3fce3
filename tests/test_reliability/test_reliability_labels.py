"""Every data fault a DataError naming the file, skippable by ``--skip_bad_frames`` and counted.

Labels: a zero-length box, a box without ``extent``, a NaN / inf box; files: a FIFO, a directory in place of
a radar ``.npy`` / frame ``.yaml``, complex radar arrays, an image that is not the size its intrinsics say;
empty ground truth warned once per split with the count; the schema's ``comm_range`` / ``frame_dt``."""
import os
import shutil
import sys
import threading
import warnings

import numpy as np
import pytest
import yaml

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "test_data"))
from data_synth import build_ds, tiny_hypes, write_synthetic_split  # noqa: E402

from opencood_radar.data.io.camera import check_image_intrinsics
from opencood_radar.data.io.npy import read_npy_points
from opencood_radar.errors import ConfigError, CorruptFileError, DataError
from opencood_radar.training.data import read_frames


@pytest.fixture(scope="module")
def split(tmp_path_factory):
    root = tmp_path_factory.mktemp("labels")
    return write_synthetic_split(root, "train", frames=3, n_cavs=1, camera=False)["split_dir"]


def _copy(split, tmp_path):
    dst = str(tmp_path / "train")
    shutil.copytree(split, dst)
    return os.path.join(dst, "scene_0000", "100"), dst


def _edit(path, fn):
    with open(path) as fh:
        meta = yaml.safe_load(fh)
    fn(meta)
    with open(path, "w") as fh:
        yaml.safe_dump(meta, fh)


def _ds(split_dir, **kw):
    return build_ds(tiny_hypes(split_dir, modality=(True, True, False), history=0, **kw), train=False)


def _set_extent(v):
    return lambda m: m["vehicles"][7].__setitem__("extent", v)


@pytest.mark.parametrize("fault,match", [
    (_set_extent([2.2, 0.0, 0.75]), r"vehicles\.7\.extent: .* every half size must be > 0"),
    (lambda m: m["vehicles"][7].pop("extent"), r"vehicles\.7\.extent: expected 3 numbers, got nothing"),
    (_set_extent([2.2, float("nan"), 0.75]), r"vehicles\.7\.extent: non-finite value"),
    (lambda m: m["vehicles"][7].__setitem__("location", [float("inf"), 0.0, 0.0]), r"vehicles\.7\.location: non-finite"),
    (lambda m: m["vehicles"].__setitem__(7, "car"), r"vehicles\.7: expected a mapping"),
])
def test_bad_box_is_a_data_error_naming_the_frame_and_is_skipped(split, tmp_path, fault, match):
    cav, dst = _copy(split, tmp_path)
    _edit(os.path.join(cav, "000002.yaml"), fault)
    ds = _ds(dst)
    with pytest.raises(DataError, match=r"000002\.yaml: " + match):
        ds[1]
    bad = []
    got = [i for i, _ in read_frames(ds, skip_bad_frames=True, bad_frames=bad)]
    assert got == [0, 2] and len(bad) == 1 and "000002.yaml" in bad[0]["error"]


def test_directory_in_place_of_radar_npy_and_frame_yaml_is_skippable(split, tmp_path):
    cav, dst = _copy(split, tmp_path)
    os.remove(os.path.join(cav, "000002_radar0.npy"))
    os.mkdir(os.path.join(cav, "000002_radar0.npy"))
    os.remove(os.path.join(cav, "000004.yaml"))
    os.mkdir(os.path.join(cav, "000004.yaml"))
    ds = _ds(dst)
    bad = []
    got = [i for i, _ in read_frames(ds, skip_bad_frames=True, bad_frames=bad)]
    assert got == [0] and len(bad) == 2
    assert "000002_radar0.npy: expected a regular .npy file, found a directory" in bad[0]["error"]
    assert "000004.yaml" in bad[1]["error"] and "directory" in bad[1]["error"]


def test_fifo_in_place_of_radar_npy_is_refused_without_blocking(tmp_path):
    p = str(tmp_path / "000000_radar0.npy")
    os.mkfifo(p)
    out = {}

    def read():
        try:
            read_npy_points(p, 4, "radar")
        except Exception as exc:  # noqa: BLE001
            out["exc"] = exc

    t = threading.Thread(target=read, daemon=True)
    t.start()
    t.join(10)
    if t.is_alive():  # unblock the reader so the test process can end, then fail
        with open(p, "wb"):
            pass
        pytest.fail("read_npy_points blocked on a FIFO")
    assert isinstance(out.get("exc"), CorruptFileError) and "found a FIFO" in str(out["exc"])


def test_complex_radar_array_is_refused(tmp_path):
    p = str(tmp_path / "c.npy")
    np.save(p, (np.ones((5, 4)) + 1j).astype(np.complex64))
    with pytest.raises(CorruptFileError, match="complex numbers"):
        read_npy_points(p, 4, "radar")


def test_image_size_must_match_the_intrinsics():
    K = [[80.0, 0.0, 80.0], [0.0, 80.0, 48.0], [0.0, 0.0, 1.0]]  # a 160 x 96 camera
    assert check_image_intrinsics("a.png", (160, 96), K, "camera0.intrinsic").shape == (3, 3)
    with pytest.raises(DataError, match=r"a\.png: image is 33x7 but camera0\.intrinsic .* describes a 160x96"):
        check_image_intrinsics("a.png", (33, 7), K, "camera0.intrinsic")


def test_image_size_mismatch_in_the_dataset_names_the_png(tmp_path):
    from PIL import Image

    root = tmp_path / "cam"
    info = write_synthetic_split(root, "train", frames=2, n_cavs=1, camera=True, image_hw=(32, 48))
    cav = os.path.join(info["split_dir"], "scene_0000", "100")
    Image.fromarray(np.zeros((7, 33, 3), np.uint8)).save(os.path.join(cav, "000002_camera1.png"))
    ds = build_ds(tiny_hypes(info["split_dir"], modality=(True, False, True), history=0), train=False)
    ds[0]
    with pytest.raises(DataError, match=r"000002_camera1\.png: image is 33x7"):
        ds[1]


def test_empty_ground_truth_is_warned_once_with_the_count(split, tmp_path, monkeypatch):
    import torch

    import opencood_radar.eval.runner as runner

    cav, dst = _copy(split, tmp_path)
    for ts in ("000000", "000002"):
        _edit(os.path.join(cav, f"{ts}.yaml"), lambda m: m.__setitem__("vehicles", {}))
    h = tiny_hypes(dst, modality=(True, False, False), history=0)

    class Null(torch.nn.Module):  # no detections; the GT comes from the dataset as in a real evaluation
        def forward(self, ego):
            return {}

    monkeypatch.setattr(runner, "_post_process", lambda ds, b, o: (np.zeros((0, 8, 3)), np.zeros(0),
                                                                 ds.post_processor.generate_gt_bbx(b)))
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        res = runner.run_inference(Null(), h, dst, progress=False)
    assert res["frames"] == 3
    msgs = [str(w.message) for w in rec if "no ground-truth box" in str(w.message)]
    assert len(msgs) == 1 and "2 of 3 evaluated frame(s)" in msgs[0], msgs


@pytest.mark.parametrize("key,value,match", [
    ("fusion", {"core_method": "RadarIntermediateFusionDataset", "args": {"comm_range": -5}},
     r"fusion\.args\.comm_range: expected metres > 0"),
    ("radar", {"format": "npy_multi", "history_frames": 0, "frame_dt": 0}, r"radar\.frame_dt: expected seconds"),
])
def test_dataset_schema_comm_range_and_frame_dt(split, key, value, match):
    h = tiny_hypes(split, modality=(True, True, False), history=0)
    h[key] = value
    with pytest.raises(ConfigError, match=match):
        build_ds(h)


@pytest.mark.parametrize("text,match", [
    ("fusion:\n  core_method: RadarIntermediateFusionDataset\n  args: {comm_range: -5}\n", "comm_range"),
    ("radar: {frame_dt: 0}\n", "radar.frame_dt"),
])
def test_hypes_schema_comm_range_and_frame_dt(tmp_path, text, match):
    from opencood_radar.config import load_hypes, read_yaml

    base = read_yaml(os.path.join(os.path.dirname(__file__), "..", "..", "opencood_radar", "hypes_yaml", "tiny",
                                  "pp_l.yaml"))
    base.update(yaml.safe_load(text))
    p = tmp_path / "h.yaml"
    p.write_text(yaml.safe_dump(base))
    with pytest.raises(ConfigError, match=match + ".*positive"):
        load_hypes(str(p))
