"""A training epoch without a single positive anchor (the "Loc loss is 0" trap of OpenCOOD users: wrong
classes, box order or anchor sizes) is reported with what to check, instead of training silently."""
import copy
import os
import warnings

import pytest

from opencood_radar import training
from opencood_radar.config import load_hypes
from opencood_radar.config.hypes_files import shipped_hypes
from opencood_radar.training.epoch import label_counts, no_positive_anchors_message


def _hypes(root, **over):
    h = copy.deepcopy(load_hypes(shipped_hypes("tiny")["where2comm_l"]))
    h["root_dir"] = os.path.join(str(root), "train")
    h["validate_dir"] = os.path.join(str(root), "test")
    h["train_params"]["epoches"] = 1
    h.update(over)
    return h


def _train(h, tmp_path):
    lines = []
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        training.train(h, logs_dir=str(tmp_path / "logs"), device="cpu", progress=False, log=lines.append)
    return [str(w.message) for w in rec if issubclass(w.category, RuntimeWarning)], lines


def test_no_gt_boxes_names_the_class_and_range_keys(tiny_opv2v, tmp_path):
    warned, lines = _train(_hypes(tiny_opv2v, classes=["truck"]), tmp_path)  # the simulator makes cars only
    msg = [w for w in warned if "no positive anchor" in w]
    assert len(msg) == 1 and "(0 GT boxes seen)" in msg[0] and "`classes`" in msg[0]
    assert any("warning: epoch 1: no positive anchor" in str(x) for x in lines)


def test_a_normal_recipe_does_not_warn(tiny_opv2v, tmp_path):
    warned, _ = _train(_hypes(tiny_opv2v), tmp_path)
    assert not [w for w in warned if "no positive anchor" in w]


def test_label_counts_reads_only_anchor_batches():
    import torch

    b = {"ego": {"label_dict": {"pos_equal_one": torch.ones(1, 2, 2, 2)}, "object_bbx_mask": torch.tensor([[1.0, 0.0]])}}
    assert label_counts(b) == (8.0, 1.0)
    assert label_counts({"ego": {"label_dict": {"heat": torch.zeros(2)}}}) is None
    msg = no_positive_anchors_message(3, 5.0)  # boxes exist but no anchor matched them
    assert msg.startswith("epoch 3: no positive anchor") and "(5 GT boxes seen)" in msg
    assert "anchor_args" in msg and "feature_stride" in msg and "`classes`" not in msg
    with pytest.raises(TypeError):
        no_positive_anchors_message()
