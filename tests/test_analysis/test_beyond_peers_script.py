"""Smoke test of scripts/beyond_peers.py --quick: the four sweeps, their tables, figures and the JSON, and
that each sweep really changes what it says (fleet, threshold, test-time artefacts)."""
import glob
import importlib.util
import json
import os
import pickle

import numpy as np
import pytest

SCRIPT = os.path.join(os.path.dirname(__file__), "..", "..", "scripts", "beyond_peers.py")


def _load():
    spec = importlib.util.spec_from_file_location("beyond_peers", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _ci_ok(c):
    return c["ap"] is not None and c["lo"] - 1e-9 <= c["ap"] <= c["hi"] + 1e-9


def _scores(rec):
    return np.concatenate([np.asarray(st[0.5]["score"], float) for _, st in sorted(rec["scenario_stats"].items())])


@pytest.mark.slow
def test_quick_run_writes_every_sweep(tmp_path):
    mod = _load()
    out = str(tmp_path / "bp")
    figs = str(tmp_path / "figs")
    assert mod.main(["--out", out, "--quick", "--bootstrap", "20", "--figures_dir", figs]) == 0
    R = json.load(open(os.path.join(out, "results.json")))
    # fleet: one row per share, intervals contain the value
    assert [r["share"] for r in R["fleet"]["rows"]] == [0.0, 0.5, 1.0]
    assert all(_ci_ok(r) for r in R["fleet"]["rows"]) and _ci_ok(R["fleet"]["reference_l"])
    # volume: per model one row per threshold; Mbit/s = bytes x 8 x 10 / 1e6; a higher threshold never sends more
    for key in ("l", "lr", "lra"):
        rows = R["volume"][key]
        assert [r["threshold"] for r in rows] == [0.01, 0.3]
        for r in rows:
            assert r["mbit_per_s"] == pytest.approx(r["bytes_per_frame"] * 8 * 10 / 1e6, rel=1e-6)
            assert 0.0 <= r["comm_rate"] <= 1.0 and _ci_ok(r)
        assert rows[1]["mbit_per_s"] <= rows[0]["mbit_per_s"] + 1e-9
    # weather: 4 models x 3 sets, paired effects
    assert len(R["weather"]["ap"]) == 12 and all(_ci_ok(c) for c in R["weather"]["ap"].values())
    assert set(R["weather"]["effect"]) >= {"l/clear", "lra/fog30", "lra/fogdef", "lra_w/fog30-clear"}
    for e in R["weather"]["effect"].values():
        assert e["lo"] - 1e-9 <= e["diff"] <= e["hi"] + 1e-9
    W = R["weather"]
    # the paired effects are "weather-trained minus plain" and "fog minus clear" (the sign is what one reads)
    assert W["effect"]["lra/fog30"]["diff"] == pytest.approx(W["ap"]["lra_w/fog30"]["ap"] - W["ap"]["lra/fog30"]["ap"])
    assert W["effect"]["l/fog30-clear"]["diff"] == pytest.approx(W["ap"]["l/fog30"]["ap"] - W["ap"]["l/clear"]["ap"])
    # artefacts
    assert [r["strength"] for r in R["artefacts"]["noise"]] == [0.0, 1.0]
    assert [r["strength"] for r in R["artefacts"]["dropout"]] == [0.5]
    # the sweeps change the inputs: the test-time artefacts and the fleet change the LRA scores
    evals = {os.path.basename(p)[:-4]: pickle.load(open(p, "rb")) for p in glob.glob(os.path.join(out, "evals", "*.pkl"))}
    clean = evals["lra_s0__clear"]
    aug = [r for k, r in evals.items() if k.startswith("lra_s0__clear__aug")]
    fleet = [r for k, r in evals.items() if k.startswith("lra_s0__clear__fleet")]
    assert len(aug) == 2 and len(fleet) == 2
    for r in aug + fleet:
        s0, s1 = _scores(clean), _scores(r)
        assert s0.shape != s1.shape or not np.allclose(s0, s1)
    assert any(r["fleet"] == {"random": {"radar": 0.0}, "seed": 0} for r in fleet)
    # tables and figures
    md = open(os.path.join(out, "tables.md")).read()
    for head in ("## Fleet sweep", "## AP vs communication volume", "## Train-time weather", "## Radar artefacts"):
        assert head in md
    for name in mod.FIGURES:
        assert os.path.getsize(os.path.join(out, "figures", name)) > 1000
        assert os.path.getsize(os.path.join(figs, name)) > 1000
    assert R["budget"]["train_cpu_s"] > 0
    # a rerun reuses every cached step (no training, no evaluation)
    before = {p: os.path.getmtime(p) for p in glob.glob(os.path.join(out, "evals", "*.pkl"))}
    assert mod.main(["--out", out, "--quick", "--bootstrap", "20"]) == 0
    assert {p: os.path.getmtime(p) for p in glob.glob(os.path.join(out, "evals", "*.pkl"))} == before
