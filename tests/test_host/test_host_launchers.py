"""`opencood-radar host-train` / `host-inference` run OpenCOOD's own train / inference mains on our parts."""
from __future__ import annotations

import argparse
import os
import subprocess
import sys

import pytest
import yaml

from host_compat import host_compatible_scheduler

pytestmark = pytest.mark.host

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def test_argv_passthrough():
    from opencood_radar.host import inference, train
    from opencood_radar.host._launch import opencood_argv

    p = argparse.ArgumentParser()
    train.add_arguments(p)
    args = p.parse_args(["--hypes_yaml", "a.yaml", "--", "--half", "--x", "1"])
    assert opencood_argv(args, train.FLAGS) == ["--hypes_yaml", "a.yaml", "--half", "--x", "1"]
    p = argparse.ArgumentParser()
    inference.add_arguments(p)
    args = p.parse_args(["--model_dir", "d", "--fusion_method", "intermediate", "--save_npy"])
    assert opencood_argv(args, inference.FLAGS) == ["--model_dir", "d", "--fusion_method", "intermediate",
                                                    "--save_npy"]


def test_opencood_argparse_error_is_a_return_code(host, capsys):
    from opencood_radar.tools.cli import main

    assert main(["host-inference", "--model_dir", "x"]) == 2  # OpenCOOD's parser: --fusion_method required
    assert "fusion_method" in capsys.readouterr().err


@pytest.mark.slow
def test_host_train_then_host_inference_end_to_end(host, tiny_yaml, tiny_opv2v, tmp_path):
    """OpenCOOD's train.main (1 epoch, its own DataLoader workers) -> checkpoint; inference.main -> eval.yaml."""
    with open(tiny_yaml("where2comm_lra.yaml")) as fh:
        raw = yaml.safe_load(fh)
    raw.update(root_dir=os.path.join(str(tiny_opv2v), "train"), validate_dir=os.path.join(str(tiny_opv2v), "test"))
    raw.pop("test_dir", None)
    raw["train_params"].update(epoches=1, eval_freq=1, save_freq=1)
    raw["loss"]["core_method"] = "radar_point_pillar_loss"
    host_compatible_scheduler(raw)
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    # with --model_dir OpenCOOD reads <model_dir>/config.yaml and writes its checkpoints there
    (run_dir / "config.yaml").write_text(yaml.safe_dump(raw, sort_keys=False))
    env = dict(os.environ, PYTHONPATH=REPO + os.pathsep + os.environ.get("PYTHONPATH", ""))
    r = subprocess.run([sys.executable, "-m", "opencood_radar.tools.cli", "host-train", "--hypes_yaml",
                        str(run_dir / "config.yaml"), "--model_dir", str(run_dir)],
                       cwd=REPO, env=env, capture_output=True, text=True, timeout=400)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert "Training Finished" in r.stdout and "validation loss" in r.stdout
    assert (run_dir / "net_epoch1.pth").is_file()
    r = subprocess.run([sys.executable, "-m", "opencood_radar.host.inference", "--model_dir", str(run_dir),
                        "--fusion_method", "intermediate"],
                       cwd=REPO, env=env, capture_output=True, text=True, timeout=400)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    ev = yaml.safe_load((run_dir / "eval.yaml").read_text())
    assert {"ap30", "ap_50", "ap_70"} <= set(ev)
    assert all(0.0 <= float(ev[k]) <= 1.0 for k in ("ap30", "ap_50", "ap_70"))
    assert "The Average Precision at IOU 0.3" in r.stdout
