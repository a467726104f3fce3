"""Smoke test of scripts/lra_fog_analysis.py --quick: every output file, every table row."""
import csv
import importlib.util
import json
import os

import pytest

SCRIPT = os.path.join(os.path.dirname(__file__), "..", "..", "scripts", "lra_fog_analysis.py")


def _load():
    spec = importlib.util.spec_from_file_location("lra_fog_analysis", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _rows(path):
    with open(path, newline="") as fh:
        return list(csv.reader(fh))


@pytest.mark.slow
def test_quick_run_writes_every_table(tmp_path):
    mod = _load()
    out = str(tmp_path / "lra")
    assert mod.main(["--out", out, "--quick", "--variants", "lr", "lra", "--bootstrap", "20"]) == 0
    t = os.path.join(out, "tables")
    for name in ("ladder", "per_seed", "vs_lr", "relative_drop", "ranges", "modality", "gates_off", "norm",
                 "attention", "gains", "retention"):
        assert os.path.isfile(os.path.join(t, f"{name}.csv")), name
    for fig in ("attention_clear_vs_fog.png", "ladder_clear_vs_fog.png"):
        assert os.path.getsize(os.path.join(out, "figures", fig)) > 1000, fig
    ladder = _rows(os.path.join(t, "ladder.csv"))
    assert [r[0] for r in ladder[1:]] == ["LR", "LRA"]
    assert ladder[0][2:4] == ["clear", "fog 30 m"]
    # 2 modality variants x 3 sets; columns: both / LiDAR zeroed / radar zeroed
    mod_rows = _rows(os.path.join(t, "modality.csv"))
    assert len(mod_rows) == 1 + 2 * 3 and len(mod_rows[0]) == 5
    # per range: 2 variants x 3 sets, three bands
    rng = _rows(os.path.join(t, "ranges.csv"))
    assert len(rng) == 1 + 6 and rng[0][2:] == ["0-15", "15-25", "25-40"]
    # the AdaBN control: LRA and LR in both fogs; LRA has an Eq. (7)-only cell, LR (no attention) does not
    norm = _rows(os.path.join(t, "norm.csv"))
    lra = [r for r in norm[1:] if r[0] == "LRA"]
    assert len(lra) == 2 and all(r[3] != "n/a" for r in lra)
    assert all(r[3] == "n/a" for r in norm[1:] if r[0] == "LR")
    off = _rows(os.path.join(t, "gates_off.csv"))
    assert [r[0] for r in off[1:]] == ["LRA"] * 3 and all(r[3] != "n/a" for r in off[1:])
    att = _rows(os.path.join(t, "attention.csv"))
    assert [r[0] for r in att[1:]] == ["LRA"] * 3
    js = json.load(open(os.path.join(t, "tables.json")))
    assert set(js["ladder"]) == {"lr", "lra"}
    assert js["data"]["fogs"]["fog30/test"]["visibility_m"] == 30.0
    # the default fog is the converter's, not a chosen visibility
    assert js["data"]["fogs"]["fogdef/test"]["fog_model"] == "moderate_advection"
    # a rerun is served from the cache (no training, no evaluation)
    before = sorted(os.listdir(os.path.join(out, "evals")))
    assert mod.main(["--out", out, "--quick", "--variants", "lr", "lra", "--bootstrap", "20"]) == 0
    assert sorted(os.listdir(os.path.join(out, "evals"))) == before


def test_single_gate_edits_leave_one_gate():
    mod = _load()
    from opencood_radar.config import load_hypes
    from opencood_radar.config.hypes_files import resolve_hypes_path

    base = load_hypes(resolve_hypes_path("hypes_yaml/tiny/where2comm_lr_a.yaml"))
    for v, keep in (("lr_pre", "pre_fusion_gate"), ("lr_ch", "channel_gate"), ("lr_sp", "spatial_attention")):
        h = mod.variant_hypes(v, "/nonexistent", 3, 1)
        assert set(h["model"]["args"]["attention"]) == {keep}
        # nothing but the attention section, the name, the data dirs and train_params differ from LR+A
        for k in base:
            if k not in ("model", "name", "root_dir", "validate_dir", "test_dir", "train_params"):
                assert h[k] == base[k], k
        assert h["train_params"]["select_by"] == "val_ap50"
    with pytest.raises(KeyError, match="spatial_attention"):
        mod.edit_hypes({"model": {"args": {}}}, {"model.args.spatial_attention": mod._DELETE}, "x.yaml")
