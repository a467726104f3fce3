"""``opencood-radar visualize`` on tiny trained models: pictures written headless, GT drawn where it is,
no-prediction frames, side-by-side comparison, animated sequence."""
from __future__ import annotations

import copy
import os

import numpy as np
import pytest
from PIL import Image

from opencood_radar.config import load_hypes
from opencood_radar.config.hypes_files import shipped_hypes
from opencood_radar.tools import cli

pytestmark = pytest.mark.slow


def _train(variant, data_root, logs):
    from opencood_radar import training

    h = copy.deepcopy(load_hypes(shipped_hypes("tiny")[variant]))
    h["root_dir"] = os.path.join(str(data_root), "train")
    h["validate_dir"] = h["test_dir"] = os.path.join(str(data_root), "test")
    h["train_params"]["epoches"] = 1
    return training.train(h, logs_dir=str(logs), device="cpu", progress=False, log=lambda *_: None)


@pytest.fixture(scope="module")
def runs(tiny_opv2v, tmp_path_factory):
    logs = tmp_path_factory.mktemp("vis_runs")
    return _train("where2comm_l", tiny_opv2v, logs), _train("where2comm_lra", tiny_opv2v, logs)


def _greenish(img, x, y):
    px = np.asarray(img.convert("RGB"), dtype=int)
    h, w, _ = px.shape
    win = px[max(0, int(y) - 1): min(h, int(y) + 2), max(0, int(x) - 1): min(w, int(x) + 2)].reshape(-1, 3)
    return int(((win[:, 1] > win[:, 0] + 25) & (win[:, 1] > win[:, 2] + 25)).sum()) >= 5


def test_frames_written_with_gt_where_it_is(runs, tiny_opv2v, tmp_path, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)  # headless
    from opencood_radar.vis.bev import render_views
    from opencood_radar.vis.frames import RunFrames

    split = os.path.join(str(tiny_opv2v), "test")
    with_layers = RunFrames(runs[0], split, layers=["doppler", "confidence"]).view(0)
    assert [m.name for m in with_layers.layers] == ["confidence"]
    rf = RunFrames(runs[0], split, score_threshold=0.99)  # few predictions: boxes and scores do not cover GT
    view = rf.view(0)
    assert len(view.gt_corners) >= 1 and len(view.lidar) > 100
    res = render_views([view], str(tmp_path / "f.png"))
    img = Image.open(res["path"])
    assert img.size == res["size"] and img.size[0] >= 800
    # GT boxes away from the CAVs (a CAV's marker sits on its own box)
    centres = [c[:4, :2].mean(axis=0) for c in view.gt_corners]
    free = [px for px, c in zip(res["gt_pixels"][0], centres)
            if np.min(np.linalg.norm(view.cav_xy - c, axis=1)) > 3.0
            and 0 <= px[0] < img.size[0] and 0 <= px[1] < img.size[1]]
    assert free and all(_greenish(img, x, y) for x, y in free)
    # a point far from every box is not green: the check can fail
    assert not _greenish(img, 5, 5)
    assert "doppler" in with_layers.note  # where2comm_l has no Doppler mask: listed, not an error


def test_cli_frames_compare_and_no_predictions(runs, tiny_opv2v, tmp_path):
    out = tmp_path / "vis"
    rc = cli.main(["visualize", "--model_dir", runs[0], "--compare", runs[1], "--split_dir",
                   os.path.join(str(tiny_opv2v), "test"), "--frames", "0", "1", "--out", str(out)])
    assert rc == 0
    pngs = sorted(p for p in os.listdir(out) if p.endswith("_compare.png"))
    assert len(pngs) == 2
    w, h = Image.open(out / pngs[0]).size
    assert w > 1.6 * h  # two panels side by side
    # no predictions at all: GT only, with a note, still a picture
    from opencood_radar.vis.frames import RunFrames

    rf = RunFrames(runs[0], os.path.join(str(tiny_opv2v), "test"), score_threshold=1.0)
    v = rf.view(0)
    assert len(v.pred_corners) == 0 and "no predictions" in v.note and len(v.gt_corners) >= 1


def test_sequence_gif_opens(runs, tiny_opv2v, tmp_path):
    out = tmp_path / "seq"
    assert cli.main(["visualize", "--model_dir", runs[1], "--split_dir", os.path.join(str(tiny_opv2v), "test"),
                     "--sequence", "--max_frames", "3", "--out", str(out)]) == 0
    gifs = [p for p in os.listdir(out) if p.endswith(".gif")]
    assert len(gifs) == 1
    with Image.open(out / gifs[0]) as im:
        assert im.n_frames == 3


def test_bad_frames_and_layers_fail_clearly(runs, tiny_opv2v, tmp_path, capsys):
    split = os.path.join(str(tiny_opv2v), "test")
    assert cli.main(["visualize", "--model_dir", runs[0], "--split_dir", split, "--frames", "99",
                     "--out", str(tmp_path)]) == 2
    assert "out of range" in capsys.readouterr().err
    assert cli.main(["visualize", "--model_dir", runs[0], "--split_dir", split, "--layers", "nope",
                     "--out", str(tmp_path)]) == 2
    assert "unknown" in capsys.readouterr().err


def test_inference_save_vis_writes_pictures(runs, tiny_opv2v):
    run = runs[0]
    rc = cli.main(["inference", "--model_dir", run, "--split_dir", os.path.join(str(tiny_opv2v), "test"),
                   "--bootstrap", "0", "--no_progress", "--save_vis", "2"])
    assert rc == 0
    pngs = sorted(p for p in os.listdir(os.path.join(run, "vis")) if p.endswith(".png"))
    assert len(pngs) == 2 and all(Image.open(os.path.join(run, "vis", p)).size[0] >= 800 for p in pngs)
