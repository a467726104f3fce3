"""Scene filter, weather subsets, fixed-seed 80/10/10 split (by scene or by sample), split folders."""
from __future__ import annotations

import json
import os

import pytest

DEVKIT_REASON = ("needs the optional package truckscenes-devkit (module truckscenes.truckscenes): "
                 "pip install 'opencood-radar[truckscenes]'")

pytest.importorskip("truckscenes.truckscenes", reason=DEVKIT_REASON)

from opencood_radar.errors import TruckScenesError  # noqa: E402
from opencood_radar.data.sources.truckscenes_split import (SPLIT_FILE, TruckScenesConfig,  # noqa: E402
                                                           parse_split_name, prepare_split_folders, scene_tags,
                                                           select_scenes, split_counts, split_samples, split_units)
from opencood_radar.registry import build_dataset  # noqa: E402



def test_split_counts_and_units():
    assert split_counts(10, [0.8, 0.1, 0.1]) == [8, 1, 1]
    assert split_counts(99, [0.8, 0.1, 0.1]) == [79, 10, 10]
    assert split_counts(3, [0.8, 0.1, 0.1]) == [1, 1, 1]  # every part gets one when possible
    assert split_counts(2, [0.8, 0.1, 0.1]) == [2, 0, 0]
    units = [f"s{i:03d}" for i in range(50)]
    a = split_units(units, seed=3, salt="clear")
    b = split_units(list(reversed(units)), seed=3, salt="clear")  # input order does not matter
    assert a == b and [len(p) for p in a] == [40, 5, 5]
    assert sorted(sum(a, [])) == units
    assert split_units(units, seed=4, salt="clear") != a
    with pytest.raises(TruckScenesError, match="split_fractions"):
        split_counts(5, [0.5, -0.1, 0.6])


def test_scene_filter_and_subsets(ts_db):
    cfg = TruckScenesConfig({})
    sel = select_scenes(ts_db, cfg)
    assert set(sel) == {"clear", "fog"}
    for sub, tags in (("clear", {"weather.clear", "weather.overcast"}), ("fog", {"weather.fog"})):
        for sc in sel[sub]:
            t = scene_tags(sc)
            assert t & tags and t & {"area.highway", "area.city", "area.residential", "area.rural"}
    names = {sc["name"] for v in sel.values() for sc in v}
    terminal = [sc["name"] for sc in ts_db.scene if "area.terminal" in scene_tags(sc)]
    assert terminal and not set(terminal) & names  # the terminal scene is filtered out
    assert len(sel["clear"]) == 3 and len(sel["fog"]) == 2
    # numeric weather_annotation conditions (the writer gives foggy scenes visibility 300 m)
    cfg_w = TruckScenesConfig({"weather_conditions": [["visibility", "<", 1000.0]], "subsets": {"any": [
        "weather.clear", "weather.overcast", "weather.fog"]}})
    assert {sc["name"] for sc in select_scenes(ts_db, cfg_w)["any"]} == {sc["name"] for sc in sel["fog"]}
    with pytest.raises(TruckScenesError, match="weather_conditions"):
        select_scenes(ts_db, TruckScenesConfig({"weather_conditions": [["no_such_field", "<", 1.0]]}))


@pytest.mark.parametrize("split_by", ["scene", "sample"])
def test_split_is_deterministic_disjoint_and_complete(ts_db, split_by):
    cfg = TruckScenesConfig({"split_by": split_by, "split_seed": 7})
    a, b = split_samples(ts_db, cfg), split_samples(ts_db, cfg)
    assert a == b
    for sub, parts in a.items():
        toks = parts["train"] + parts["val"] + parts["test"]
        assert sorted(toks) == sorted(parts["all"]) and len(set(toks)) == len(toks)
        if split_by == "scene":
            scenes = [{ts_db.get("sample", t)["scene_token"] for t in parts[p]} for p in ("train", "val", "test")]
            assert not (scenes[0] & scenes[1] or scenes[0] & scenes[2] or scenes[1] & scenes[2])
    if split_by == "sample":
        n = len(a["clear"]["all"])
        assert [len(a["clear"][p]) for p in ("train", "val", "test")] == split_counts(n, [0.8, 0.1, 0.1])
        other = split_samples(ts_db, TruckScenesConfig({"split_by": split_by, "split_seed": 8}))
        assert other["clear"]["train"] != a["clear"]["train"]


def test_split_names():
    subs = ["clear", "fog"]
    assert parse_split_name("train", subs) == ("clear", "train")
    assert parse_split_name("validate", subs) == ("clear", "val")
    assert parse_split_name("test_clear", subs) == ("clear", "test")
    assert parse_split_name("test_fog", subs) == ("fog", "test")
    assert parse_split_name("test_fog", subs, fog_eval="all") == ("fog", "all")
    assert parse_split_name("fog_train", subs) == ("fog", "train")
    with pytest.raises(TruckScenesError, match="split folder name 'rain_test'"):
        parse_split_name("rain_test", subs)


def test_prepared_split_folders_give_the_same_samples(ts_hypes, ts_root, ts_meta, tmp_path):
    version = ts_meta[0]
    counts = prepare_split_folders(str(tmp_path), str(ts_root), version,
                                   {"split_by": "sample", "split_seed": 0})
    assert set(counts) == {"train", "validate", "test", "test_clear", "test_fog"} and counts["train"] > 0
    with open(tmp_path / "test_fog" / SPLIT_FILE) as fh:
        rec = json.load(fh)
    assert rec["subset"] == "fog" and rec["version"] == version and len(rec["sample_tokens"]) == counts["test_fog"]
    h = ts_hypes("pp_l", split_by="sample")
    del h["truckscenes"]["dataroot"]  # comes from the split file
    h["root_dir"] = str(tmp_path / "train")
    ds_file = build_dataset(h, train=True)
    ds_name = build_dataset(ts_hypes("pp_l", split_by="sample"), train=True)  # folder name "train"
    assert ds_file.sample_tokens == ds_name.sample_tokens and len(ds_file) == counts["train"]
    # without dataroot and without a split file the folder's parent must be the TruckScenes root
    h2 = ts_hypes("pp_l", split_by="sample")
    del h2["truckscenes"]["dataroot"]
    h2["root_dir"] = os.path.join(str(ts_root), "train")
    assert build_dataset(h2, train=True).sample_tokens == ds_name.sample_tokens
