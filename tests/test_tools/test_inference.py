"""Inference plumbing on the toy task: AP from a trained model, S/D/C splits, eval.yaml keys."""
import os
import re

import yaml

from opencood_radar import training
from opencood_radar.eval import overrides, record, runner
from opencood_radar.registry import create_model


def test_toy_model_learns_and_eval_yaml_has_opencood_keys(toy_data, toy_run, tmp_path):
    hypes, run = toy_run
    model = create_model(hypes)
    assert training.load_model_weights(model, run) == 6
    res = runner.evaluate_split(model, hypes, os.path.join(toy_data, "test"), "cpu", progress=False)
    assert set(res["splits"]) == {"S", "D", "C"}
    assert res["splits"]["S"]["frames"] == 5 and res["splits"]["D"]["frames"] == 10 and res["frames"] == 15
    assert res["splits"]["C"]["ap_50"] > 0.5  # the toy task is learnable in 6 epochs
    assert res["comm_rate"] == 0.25
    rec = record.eval_record(res, split="test")
    record.write_eval_yaml(str(tmp_path / "eval.yaml"), rec)
    back = yaml.safe_load((tmp_path / "eval.yaml").read_text())
    for k in ("ap_30", "ap_50", "ap_70", "comm_rate", "latency_ms", "splits", "frames"):
        assert k in back
    assert back["ap_50"] == rec["splits"]["C"]["ap_50"] and back["latency_ms"] > 0
    assert 0.0 <= back["ap_70"] <= back["ap_50"] <= back["ap_30"] <= 1.0


def test_wild_overrides_reach_the_dataset(toy_data, toy_run):
    """--wild overrides reach the dataset (the toy shifts its GT by xyz_std: a 3 m shift kills AP@0.5)."""
    hypes, run = toy_run
    model = create_model(hypes)
    training.load_model_weights(model, run)
    split = os.path.join(toy_data, "test")
    clean = runner.evaluate_split(model, hypes, split, "cpu", progress=False)["splits"]["C"]["ap_50"]
    noisy = runner.evaluate_split(model, overrides.apply_wild(hypes, overrides.parse_wild(["xyz_std=3.0"])), split, "cpu",
                             progress=False)["splits"]["C"]["ap_50"]
    assert clean > 0.5 and noisy == 0.0


def test_skip_bad_frames_lists_them_and_evaluates_the_rest(toy_data, toy_run, monkeypatch):
    """Default: the first unreadable frame stops the evaluation; --skip_bad_frames leaves it out and lists it."""
    import pytest

    from opencood_radar.errors import CorruptFileError
    from toy_grid import ToyGridDataset

    hypes, run = toy_run
    model = create_model(hypes)
    training.load_model_weights(model, run)
    split = os.path.join(toy_data, "test")
    clean = runner.evaluate_split(model, hypes, split, "cpu", progress=False)
    orig = ToyGridDataset.__getitem__

    def broken(self, i):
        if i == 1:
            raise CorruptFileError("frame 1 is corrupt (planted by the test)")
        return orig(self, i)

    monkeypatch.setattr(ToyGridDataset, "__getitem__", broken)
    with pytest.raises(CorruptFileError, match="planted"):
        runner.evaluate_split(model, hypes, split, "cpu", progress=False)
    res = runner.evaluate_split(model, hypes, split, "cpu", progress=False, skip_bad_frames=True)
    assert res["frames"] == clean["frames"] - len(res["bad_frames"]) and len(res["bad_frames"]) >= 1
    assert all("planted" in b["error"] for b in res["bad_frames"])


def test_data_overrides_parse_apply_and_refuse_model_keys():
    import pytest

    over = overrides.parse_data_overrides(["lidar.file_name={ts}_fog.pcd", "fov=true", "radar.velocity_encoding=flag"])
    assert over == {"lidar.file_name": "{ts}_fog.pcd", "fov": True, "radar.velocity_encoding": "flag"}
    h = {"radar": {"format": "pcd"}, "model": {"core_method": "x"}}
    out = overrides.apply_data_overrides(h, over)
    assert out["lidar"] == {"file_name": "{ts}_fog.pcd"} and out["fov"] is True
    assert out["radar"] == {"format": "pcd", "velocity_encoding": "flag"} and "lidar" not in h  # a copy
    with pytest.raises(ValueError, match=r"'preprocess.args.voxel_size' cannot be overridden at evaluation"):
        overrides.parse_data_overrides(["preprocess.args.voxel_size=[1, 1, 1]"])
    with pytest.raises(ValueError, match="expected key=value"):
        overrides.parse_data_overrides(["fov"])


def test_inference_cli_data_overrides_reach_the_dataset_and_eval_yaml(tiny_opv2v, tmp_path, capsys):
    """``inference --data``: on a real tiny run, ``lidar.file_name`` makes the dataset read the V2X-R-style fog
    file (a split without it fails naming the file; with it the evaluation runs) and eval.yaml records it."""
    import copy
    import glob
    import shutil

    import pytest

    from opencood_radar.config import load_hypes
    from opencood_radar.data.io.lidar import read_lidar
    from opencood_radar.data.io.pcd import write_lidar_pcd
    from opencood_radar.errors import DataError
    from opencood_radar.config.hypes_files import shipped_hypes
    from opencood_radar.tools.cli import main

    h = copy.deepcopy(load_hypes(shipped_hypes("tiny")["where2comm_l"]))
    h["root_dir"] = os.path.join(str(tiny_opv2v), "train")
    h["validate_dir"] = h["test_dir"] = os.path.join(str(tiny_opv2v), "test")
    h["train_params"]["epoches"] = 1
    run = training.train(h, logs_dir=str(tmp_path / "logs"), device="cpu", progress=False, log=lambda *_: None)
    test = os.path.join(str(tiny_opv2v), "test")
    args = ["inference", "--model_dir", run, "--no_progress", "--bootstrap", "0", "--data",
            "lidar.file_name={ts}_fog.pcd", "fov=false"]
    assert main(args + ["--split_dir", test, "--output", str(tmp_path / "e0.yaml")]) == 2  # one line, exit 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and re.search(r"inference: error: .*_fog\.pcd: not found \(lidar.file_name", err[0]), err
    with pytest.raises(DataError, match=r"_fog\.pcd: not found \(lidar.file_name"):  # --debug: the exception
        main(args + ["--split_dir", test, "--output", str(tmp_path / "e0.yaml"), "--debug"])
    fog = str(tmp_path / "fog_test")
    shutil.copytree(test, fog)
    for p in glob.glob(os.path.join(fog, "*", "*", "*.pcd")):
        write_lidar_pcd(p[:-4] + "_fog.pcd", read_lidar(p)[::4].copy())
    out = tmp_path / "eval.yaml"
    assert main(args + ["--split_dir", fog, "--output", str(out), "--save_predictions"]) == 0
    rec = yaml.safe_load(out.read_text())
    assert rec["data_overrides"] == {"lidar.file_name": "{ts}_fog.pcd", "fov": False}
    assert rec["frames"] > 0
    # --save_predictions without a folder: <model_dir>/predictions, named by scenario and timestamp
    from opencood_radar.eval.predictions import read_predictions

    saved = list(read_predictions(os.path.join(run, "predictions")))
    assert rec["predictions"] == os.path.join(run, "predictions") and len(saved) == rec["frames"]
    scen = sorted(os.listdir(fog))
    assert all(f["scenario"] in scen and f["file"].endswith(f"{f['timestamp']}.npz") for f in saved)


def test_save_predictions_writes_every_frame_and_reproduces_the_ap(toy_data, toy_run, tmp_path):
    """The prediction writer: one .npz per evaluated frame (S / D tagged, none twice), index.yaml last; the AP
    recomputed from the saved boxes equals the evaluation's; a folder already holding predictions is refused."""
    import numpy as np
    import pytest

    from opencood_radar.eval.predictions import PredictionWriter, ap_from_predictions, read_predictions

    hypes, run = toy_run
    model = create_model(hypes)
    training.load_model_weights(model, run)
    pred = str(tmp_path / "pred")
    writer = PredictionWriter(pred)
    res = runner.evaluate_split(model, hypes, os.path.join(toy_data, "test"), "cpu", progress=False, frame_sink=writer)
    writer.finish({"note": "test"})
    frames = list(read_predictions(pred))
    assert len(frames) == res["frames"] == 15
    assert sorted({f["split"] for f in frames}) == ["D", "S"] and len({f["file"] for f in frames}) == 15
    assert all(f["pred_corners"].shape[1:] == (8, 3) and len(f["pred_scores"]) == len(f["pred_corners"])
               for f in frames)
    assert sum(len(f["gt_corners"]) for f in frames) > 0 and sum(len(f["pred_corners"]) for f in frames) > 0
    for tag, splits in (("C", None), ("S", ["S"]), ("D", ["D"])):
        again = ap_from_predictions(pred, splits)
        for k in ("ap_30", "ap_50", "ap_70"):
            assert np.isclose(again[k], res["splits"][tag][k], atol=1e-6), (tag, k)
    with pytest.raises(FileExistsError, match="already holds saved predictions"):
        PredictionWriter(pred)
