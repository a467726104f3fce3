"""Inference plumbing on the toy task: AP from a trained model, S/D/C splits, eval.yaml keys."""
import os

import yaml

from opencood_radar import train_utils as tu
from opencood_radar.eval import protocol as P
from opencood_radar.registry import create_model


def test_toy_model_learns_and_eval_yaml_has_opencood_keys(toy_data, toy_run, tmp_path):
    hypes, run = toy_run
    model = create_model(hypes)
    assert tu.load_model_weights(model, run) == 6
    res = P.evaluate_split(model, hypes, os.path.join(toy_data, "test"), "cpu", progress=False)
    assert set(res["splits"]) == {"S", "D", "C"}
    assert res["splits"]["S"]["frames"] == 5 and res["splits"]["D"]["frames"] == 10 and res["frames"] == 15
    assert res["splits"]["C"]["ap_50"] > 0.5  # the toy task is learnable in 6 epochs
    assert res["comm_rate"] == 0.25
    rec = P.eval_record(res, split="test")
    P.write_eval_yaml(str(tmp_path / "eval.yaml"), rec)
    back = yaml.safe_load((tmp_path / "eval.yaml").read_text())
    for k in ("ap_30", "ap_50", "ap_70", "comm_rate", "latency_ms", "splits", "frames"):
        assert k in back
    assert back["ap_50"] == rec["splits"]["C"]["ap_50"] and back["latency_ms"] > 0
    assert 0.0 <= back["ap_70"] <= back["ap_50"] <= back["ap_30"] <= 1.0


def test_wild_overrides_reach_the_dataset(toy_data, toy_run):
    """--wild overrides reach the dataset (the toy shifts its GT by xyz_std: a 3 m shift kills AP@0.5)."""
    hypes, run = toy_run
    model = create_model(hypes)
    tu.load_model_weights(model, run)
    split = os.path.join(toy_data, "test")
    clean = P.evaluate_split(model, hypes, split, "cpu", progress=False)["splits"]["C"]["ap_50"]
    noisy = P.evaluate_split(model, P.apply_wild(hypes, P.parse_wild(["xyz_std=3.0"])), split, "cpu",
                             progress=False)["splits"]["C"]["ap_50"]
    assert clean > 0.5 and noisy == 0.0


def test_skip_bad_frames_lists_them_and_evaluates_the_rest(toy_data, toy_run, monkeypatch):
    """Default: the first unreadable frame stops the evaluation; --skip_bad_frames leaves it out and lists it."""
    import pytest

    from opencood_radar.errors import CorruptFileError
    from toy_grid import ToyGridDataset

    hypes, run = toy_run
    model = create_model(hypes)
    tu.load_model_weights(model, run)
    split = os.path.join(toy_data, "test")
    clean = P.evaluate_split(model, hypes, split, "cpu", progress=False)
    orig = ToyGridDataset.__getitem__

    def broken(self, i):
        if i == 1:
            raise CorruptFileError("frame 1 is corrupt (planted by the test)")
        return orig(self, i)

    monkeypatch.setattr(ToyGridDataset, "__getitem__", broken)
    with pytest.raises(CorruptFileError, match="planted"):
        P.evaluate_split(model, hypes, split, "cpu", progress=False)
    res = P.evaluate_split(model, hypes, split, "cpu", progress=False, skip_bad_frames=True)
    assert res["frames"] == clean["frames"] - len(res["bad_frames"]) and len(res["bad_frames"]) >= 1
    assert all("planted" in b["error"] for b in res["bad_frames"])
