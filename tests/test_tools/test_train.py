"""Engine: run folder, checkpoints, resume, optimiser / scheduler semantics, torchrun (gloo)."""
import os
import subprocess
import sys

import pytest
import torch
import yaml

from toy_grid import toy_hypes
from opencood_radar import training


def test_train_checkpoint_resume_continues_epochs(toy_data, tmp_path):
    hypes = toy_hypes(toy_data, epochs=2)
    run = training.train(hypes, logs_dir=str(tmp_path), device="cpu", progress=False, log=lambda *_: None)
    assert os.path.basename(run).startswith("toy_grid_")
    assert sorted(f for f in os.listdir(run) if f.startswith("net_epoch")) == ["net_epoch1.pth", "net_epoch2.pth"]
    with open(os.path.join(run, "config.yaml")) as fh:
        cfg = yaml.safe_load(fh)
    assert cfg["model"]["core_method"] == "toy_grid_net" and cfg["train_params"]["seed"] == 0
    w2 = torch.load(os.path.join(run, "net_epoch2.pth"), weights_only=True)
    logs = []
    training.train(hypes, model_dir=run, epochs=4, device="cpu", progress=False, log=logs.append)
    assert any("epoch 2" in m and "resuming" in m for m in logs)
    assert [m.split(":")[0] for m in logs if m.startswith("epoch ")] == ["epoch 3/4", "epoch 4/4"]
    assert training.find_last_checkpoint(run) == 4
    # the resumed run started from epoch 2's weights (checkpoint 2 untouched, 3 differs from it)
    assert torch.equal(torch.load(os.path.join(run, "net_epoch2.pth"), weights_only=True)["conv.0.weight"], w2["conv.0.weight"])
    w3 = torch.load(os.path.join(run, "net_epoch3.pth"), weights_only=True)
    assert not torch.equal(w3["conv.0.weight"], w2["conv.0.weight"])
    # no temporary files left behind by the atomic writes
    assert not [f for f in os.listdir(run) if f.endswith(".tmp")]


def test_resume_restores_scheduler_state(toy_data, tmp_path):
    hypes = toy_hypes(toy_data, epochs=2)
    hypes["lr_scheduler"] = {"core_method": "step", "step_size": 1, "gamma": 0.5}
    run = training.train(hypes, logs_dir=str(tmp_path), device="cpu", progress=False, log=lambda *_: None)
    st = torch.load(os.path.join(run, "train_state_epoch2.pth"), weights_only=True)
    assert st["optimizer"]["param_groups"][0]["lr"] == pytest.approx(0.02 * 0.25)


def test_seeded_runs_are_identical(toy_data, tmp_path):
    hypes = toy_hypes(toy_data, epochs=1)
    a = training.train(hypes, logs_dir=str(tmp_path / "a"), device="cpu", progress=False, log=lambda *_: None)
    b = training.train(hypes, logs_dir=str(tmp_path / "b"), device="cpu", progress=False, log=lambda *_: None)
    wa = torch.load(os.path.join(a, "net_epoch1.pth"), weights_only=True)
    wb = torch.load(os.path.join(b, "net_epoch1.pth"), weights_only=True)
    assert all(torch.equal(wa[k], wb[k]) for k in wa)


def test_optimizer_and_scheduler_from_hypes():
    model = torch.nn.Linear(2, 2)
    h = {"optimizer": {"core_method": "SGD", "lr": 0.1, "args": {"momentum": 0.9}}}
    opt = training.setup_optimizer(h, model)
    assert isinstance(opt, torch.optim.SGD) and opt.param_groups[0]["momentum"] == 0.9
    with pytest.raises(training.TrainConfigError, match="optimizer.core_method: unknown optimizer 'Adamm'.*Adam"):
        training.setup_optimizer({"optimizer": {"core_method": "Adamm", "lr": 0.1}}, model)
    with pytest.raises(training.TrainConfigError, match="optimizer.lrr: unknown key"):
        training.setup_optimizer({"optimizer": {"core_method": "Adam", "lr": 0.1, "lrr": 1}}, model)
    with pytest.raises(training.TrainConfigError, match="lr_scheduler.step_sizes: unknown key"):
        training.setup_lr_scheduler({"lr_scheduler": {"core_method": "multistep", "step_sizes": [3]}}, opt, 1)
    with pytest.raises(training.TrainConfigError, match="unknown scheduler 'cosine'"):
        training.setup_lr_scheduler({"lr_scheduler": {"core_method": "cosine"}}, opt, 1)
    s = training.setup_lr_scheduler({"lr_scheduler": {"core_method": "multistep", "step_size": [1, 2], "gamma": 0.1}}, opt, 5)
    lrs = []
    for _ in range(3):
        lrs.append(opt.param_groups[0]["lr"])
        opt.step()
        s.step_epoch()
    assert lrs == pytest.approx([0.1, 0.01, 0.001])


def test_cosine_warmup_shape():
    f = lambda it: training.cosine_warmup_factor(it, total=100, warmup=10, base_lr=1e-3, warmup_lr=1e-4, lr_min=1e-5)  # noqa
    assert f(0) * 1e-3 == pytest.approx(1e-4)
    assert f(10) == pytest.approx(1.0)
    assert f(55) * 1e-3 == pytest.approx(1e-5 + (1e-3 - 1e-5) * 0.5)
    assert f(100) * 1e-3 == pytest.approx(1e-5) and f(500) == f(100)


def test_missing_train_params_key_is_named(toy_data, tmp_path):
    h = toy_hypes(toy_data)
    del h["train_params"]["batch_size"]
    with pytest.raises(training.TrainConfigError, match="train_params.batch_size"):
        training.train(h, logs_dir=str(tmp_path), device="cpu", progress=False)


def test_amp_needs_cuda(toy_data, tmp_path):
    with pytest.raises(ValueError, match="--amp"):
        training.train(toy_hypes(toy_data), logs_dir=str(tmp_path), device="cpu", amp=True, progress=False)


DDP_SCRIPT = """
import sys
sys.path.insert(0, {tests!r})
from toy_grid import toy_hypes
from opencood_radar import training
training.train(toy_hypes({data!r}, epochs=1), logs_dir={logs!r}, device="cpu", progress=False)
"""


@pytest.mark.slow
def test_torchrun_two_processes_gloo(toy_data, tmp_path):
    script = tmp_path / "ddp_train.py"
    script.write_text(DDP_SCRIPT.format(tests=os.path.dirname(__file__), data=toy_data, logs=str(tmp_path / "logs")))
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=os.getcwd())
    r = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
                        str(script)], capture_output=True, text=True, timeout=120, env=env)
    assert r.returncode == 0, r.stderr[-3000:]
    runs = os.listdir(tmp_path / "logs")
    assert len(runs) == 1  # only rank 0 writes
    assert os.path.isfile(tmp_path / "logs" / runs[0] / "net_epoch1.pth")
    assert "2 process(es)" in r.stdout


def test_train_cli_without_hypes_fails_clearly(capsys):
    from opencood_radar.tools.cli import main

    assert main(["train"]) == 2
    assert "give --hypes_yaml" in capsys.readouterr().err


def test_select_rule_that_cannot_apply_is_warned_and_explained(toy_data, tmp_path):
    """eval_freq larger than the epochs: no epoch is validated, so select_by val_loss cannot be applied; training
    says so at its start and selected.yaml says why it names the last epoch (not a silent ``value: null``)."""
    from opencood_radar import training
    from opencood_radar.training.select import read_selected

    said = []
    run = training.train(toy_hypes(toy_data, epochs=2, eval_freq=5, select_by="val_loss"),
                         logs_dir=str(tmp_path), device="cpu", progress=False, log=said.append)
    warn = [m for m in said if "cannot be applied" in str(m)]
    assert warn and "eval_freq 5" in str(warn[0]) and "2 epoch" in str(warn[0]), said
    first_epoch = next(i for i, m in enumerate(said) if "epoch 1" in str(m))
    assert said.index(warn[0]) < first_epoch  # at the start, before the first epoch's line
    sel = read_selected(run)
    assert sel["epoch"] == 2 and sel["value"] is None
    assert "could not be applied" in sel["reason"] and "eval_freq 5" in sel["reason"], sel
    # a rule that applies carries no reason
    run2 = training.train(toy_hypes(toy_data, epochs=1), logs_dir=str(tmp_path / "b"), device="cpu", progress=False,
                          log=lambda *_: None)
    assert read_selected(run2)["reason"] is None
