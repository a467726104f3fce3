"""Fixtures: a tiny MAN TruckScenes-format dataset written once per session by
:func:`opencood_radar.sim.truckscenes_writer.write_tiny_truckscenes` (6 scenes x 3 key frames, seed 0),
and hypes of the tiny PP family pointed at it. Treat the dataset as read-only."""
from __future__ import annotations

import copy
import os

import pytest

import opencood_radar.data.sources.truckscenes  # noqa: F401  (registers TruckScenesDataset)

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
TS_VERSION = "v1.2-mini"
TS_SCENES = 6
TS_SAMPLES = 3


@pytest.fixture(scope="session")
def ts_root(tmp_path_factory):
    from opencood_radar.sim.truckscenes_writer import write_tiny_truckscenes

    root = tmp_path_factory.mktemp("truckscenes_tiny")
    write_tiny_truckscenes(str(root), version=TS_VERSION, scenes=TS_SCENES, samples_per_scene=TS_SAMPLES, seed=0)
    return root


@pytest.fixture(scope="session")
def ts_db(ts_root):
    from opencood_radar.data.sources.truckscenes_split import open_truckscenes

    return open_truckscenes(str(ts_root), TS_VERSION)


@pytest.fixture()
def ts_hypes(ts_root):
    """``ts_hypes(variant, **truckscenes_keys)`` -> hypes of hypes_yaml/tiny/<variant>.yaml read through
    TruckScenesDataset from the tiny set (split folders named train / validate under a scratch folder)."""
    from opencood_radar.config import load_hypes

    def make(variant="pp_lr_a_vel_temp", **ts):
        h = load_hypes(os.path.join(REPO, "hypes_yaml", "tiny", f"{variant}.yaml"))
        h = copy.deepcopy(h)
        h["fusion"]["core_method"] = "TruckScenesDataset"
        sec = {"dataroot": str(ts_root), "version": TS_VERSION}
        sec.update(ts)
        h["truckscenes"] = sec
        h["root_dir"] = os.path.join(str(ts_root), "splits", "train")
        h["validate_dir"] = os.path.join(str(ts_root), "splits", "validate")
        return h

    return make


@pytest.fixture(scope="session")
def ts_meta():
    """(version, scenes, samples per scene) of the tiny set."""
    return TS_VERSION, TS_SCENES, TS_SAMPLES
