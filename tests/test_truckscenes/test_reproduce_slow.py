"""End to end (slow): ``reproduce --preset truckscenes`` on prepared split folders of the tiny set.

The preset's YAMLs are replaced by the tiny PP family pointed at TruckScenesDataset (the full-size
hypes_yaml/truckscenes models are too big for a CPU test); two of the five variants, one epoch."""
from __future__ import annotations

import argparse
import os

import pytest

DEVKIT_REASON = ("needs the optional package truckscenes-devkit (module truckscenes.truckscenes): "
                 "pip install 'opencood-radar[truckscenes]'")
import yaml

pytest.importorskip("truckscenes.truckscenes", reason=DEVKIT_REASON)


@pytest.mark.slow
def test_reproduce_truckscenes_table6_on_tiny_set(ts_root, ts_meta, tmp_path, monkeypatch):
    from opencood_radar.config import read_yaml
    from opencood_radar.data.sources.truckscenes_split import prepare_split_folders
    from opencood_radar.paper import truckscenes as R
    from opencood_radar.paper.presets import REPO

    hdir = tmp_path / "hypes"
    hdir.mkdir()
    sec = {"split_by": "sample", "fog_eval": "all"}
    variants = (("pp_l", "PP-L (LiDAR-only)"), ("pp_lr_a_vel_temp", "PP-LR + A + Vel + Temp"))
    for name, _ in variants:
        h = read_yaml(os.path.join(REPO, "hypes_yaml", "tiny", f"{name}.yaml"))
        h["fusion"]["core_method"] = "TruckScenesDataset"
        h["truckscenes"] = dict(sec)
        (hdir / f"{name}.yaml").write_text(yaml.safe_dump(h))
    monkeypatch.setattr(R.PRESETS["truckscenes"], "hypes_dir", str(hdir))
    monkeypatch.setattr(R, "TRUCKSCENES", variants)
    data = tmp_path / "data"
    counts = prepare_split_folders(str(data), str(ts_root), ts_meta[0], sec)
    assert counts["test_fog"] == 6
    out = tmp_path / "out"
    args = argparse.Namespace(data_dir=str(data), out=str(out), epochs=1, seed=0, device="cpu", no_progress=True)
    assert R.run_truckscenes(args) == 0
    md = (out / "tables" / "table6.md").read_text()
    assert "PP-L (LiDAR-only)" in md and "PP-LR + A + Vel + Temp" in md and "Foggy" in md
    for name in ("pp_l", "pp_lr_a_vel_temp"):
        for key in ("clear", "foggy"):
            assert (out / "steps" / f"ts_eval_{name}_{key}" / "done.json").is_file()
