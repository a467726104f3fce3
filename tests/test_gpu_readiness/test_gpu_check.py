"""The prepared GPU check (scripts/gpu_check.sh, ``bench --gpu-check``) on its CPU fallback path: the script runs
as it is, writes a JSON that parses and validates and a Markdown table that says "cpu fallback"; the validator
rejects broken reports."""
from __future__ import annotations

import copy
import json
import os
import subprocess
import sys

import pytest
import torch

from opencood_radar.bench.gpu_check import FAMILIES, LATENCY_VARIANTS, PAPER_MS
from opencood_radar.bench.gpu_report import markdown, validate_report

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    if torch.cuda.is_available():
        pytest.skip("a CUDA device is visible: this test covers the CPU fallback (run the script itself on a GPU)")
    out = tmp_path_factory.mktemp("gpu_check")
    env = dict(os.environ, PYTHON=sys.executable)
    p = subprocess.run(["bash", os.path.join(ROOT, "scripts", "gpu_check.sh"), str(out)], capture_output=True,
                       text=True, env=env, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    with open(out / "gpu_check.json") as f:
        res = json.load(f)
    return res, (out / "gpu_check.md").read_text(), p.stdout


def test_fallback_json_is_valid_and_complete(report):
    res, md, stdout = report
    assert res["mode"] == "cpu fallback"
    assert validate_report(res) == []
    assert [r["variant"] for r in res["latency"]] == list(LATENCY_VARIANTS)
    for r in res["latency"]:
        assert r["grid"] == "80x40" and r["cavs"] >= 2 and r["paper_ms"] == PAPER_MS.get(r["variant"])
        assert r["peak_fp32_mb"] is None  # no GPU: no GPU memory figure is invented
    assert {r["family"] for r in res["equality"]} == set(FAMILIES)
    assert all(r["compared"] == "cpu vs cpu" and r["scores_max_abs"] == 0.0 for r in res["equality"])
    assert res["train"]["steps"] == res["settings"]["train_steps"] and res["train"]["finite_losses"]
    assert res["voxelize_on"]["scores_max_abs"] == 0.0  # the device route is bit-identical on the CPU
    assert res["ddp"]["ran"] is False
    assert "cpu fallback" in md and "| where2comm_lra | 80x40 |" in md and "cpu fallback" in stdout


def test_validator_rejects_broken_reports(report):
    res = report[0]
    bad = copy.deepcopy(res)
    bad["latency"][2]["amp_ms"] = float("nan")
    assert any("where2comm_lra.amp_ms" in p for p in validate_report(bad))
    bad = copy.deepcopy(res)
    bad["equality"][0].update(scores_max_abs=0.5, equal_within_tolerance=False)
    assert any("equality where2comm_lra" in p for p in validate_report(bad))
    bad = copy.deepcopy(res)
    del bad["train"]
    assert validate_report(bad) == ["parts missing: ['train']"]
    bad = copy.deepcopy(res)
    bad["mode"] = "gpu"  # a GPU report must carry the peak GPU memory
    assert any("peak_fp32_mb" in p for p in validate_report(bad))
    bad = copy.deepcopy(res)
    bad["latency"][0] = {"variant": "where2comm_l", "error": "RuntimeError: boom"}
    assert any("boom" in p for p in validate_report(bad))
    assert "error: RuntimeError: boom" in markdown(bad)


def test_validator_cli(report, tmp_path):
    good = tmp_path / "good.json"
    good.write_text(json.dumps(report[0]))
    ok = subprocess.run([sys.executable, "-m", "opencood_radar.bench.gpu_report", str(good)], capture_output=True,
                        text=True)
    assert ok.returncode == 0 and "valid" in ok.stdout
    broken = tmp_path / "broken.json"
    broken.write_text("{not json")
    p = subprocess.run([sys.executable, "-m", "opencood_radar.bench.gpu_report", str(broken)], capture_output=True,
                       text=True)
    assert p.returncode == 2 and "broken.json: expected the JSON" in p.stderr


def test_random_on_host_gives_the_same_noise_whatever_the_device():
    """The equality's noise: under the mode ``randn_like`` draws on the CPU generator, so a seeded draw for a
    tensor is the same as torch's CPU draw (on a GPU: moved there, the same numbers)."""
    from opencood_radar.bench.gpu_check import _random_on_host

    x = torch.zeros(5)
    torch.manual_seed(3)
    want = torch.randn(5)
    torch.manual_seed(3)
    with _random_on_host():
        got = torch.randn_like(x)
    assert torch.equal(got, want)
