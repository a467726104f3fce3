"""Training engine: selection by validation, early stop, curves, provenance, hypes drift, AMP step, devices."""
import os
import subprocess
import sys
import warnings

import pytest
import torch
import yaml

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import engine_toy as toy  # noqa: E402

from opencood_radar import training  # noqa: E402
from opencood_radar.eval.runner import validation_ap50  # noqa: E402
from opencood_radar.errors import CheckpointError, TrainConfigError  # noqa: E402
from opencood_radar.registry import LOSSES  # noqa: E402
from opencood_radar.training import epoch as epoch_step  # noqa: E402
from opencood_radar.training import validate  # noqa: E402

QUIET = dict(device="cpu", progress=False, log=lambda *_: None)


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return toy.make_data(str(tmp_path_factory.mktemp("engine_data")))


@pytest.fixture(scope="module")
def run2(data, tmp_path_factory):
    return training.train(toy.hypes(data, epochs=2), logs_dir=str(tmp_path_factory.mktemp("runs")), **QUIET)


def test_training_package_serves_every_public_name():
    for name in training.__all__:
        assert getattr(training, name) is not None


# ------------------------------------------------------------------ selection
SCRIPTED = [1.00, 0.80, 0.50, 0.70, 0.55, 0.90]  # best at epoch 3


def test_select_epoch_on_a_scripted_curve():
    hist = [{"epoch": i + 1, "val_loss": v, "val_ap50": 1 - v} for i, v in enumerate(SCRIPTED)]
    assert training.select_epoch(hist, "val_loss") == (3, 0.50)
    assert training.select_epoch(hist, "val_ap50") == (3, pytest.approx(0.50))
    assert training.select_epoch(hist, "last") == (6, 0.90)
    # epochs without validation are ignored; ties go to the earliest epoch
    hist2 = [{"epoch": 1, "val_loss": None}, {"epoch": 2, "val_loss": 0.4}, {"epoch": 3, "val_loss": None},
             {"epoch": 4, "val_loss": 0.4}]
    assert training.select_epoch(hist2, "val_loss") == (2, 0.4)
    assert not training.should_stop(hist[:4], "val_loss", 2)  # one eval epoch after the best
    assert training.should_stop(hist[:5], "val_loss", 2)  # two after the best
    assert not training.should_stop(hist, "val_loss", 0) and not training.should_stop(hist, "last", 1)


def _scripted_validation(monkeypatch, values):
    calls = []

    def fake(model, criterion, loader, device, amp=False, world=1):
        calls.append(1)
        return values[len(calls) - 1]

    monkeypatch.setattr(validate, "validation_loss", fake)
    return calls


def test_training_selects_the_best_validation_epoch_and_inference_loads_it(data, tmp_path, monkeypatch):
    _scripted_validation(monkeypatch, SCRIPTED)
    h = toy.hypes(data, epochs=6, save_freq=100, select_by="val_loss")
    run = training.train(h, logs_dir=str(tmp_path), **QUIET)
    sel = yaml.safe_load(open(os.path.join(run, "selected.yaml")))
    assert sel["epoch"] == 3 and sel["select_by"] == "val_loss" and sel["value"] == 0.5
    # only the best epochs so far and the last one were written (save_freq 100)
    assert training.list_checkpoints(run) == [1, 2, 3, 6]
    assert training.selected_epoch(run) == 3
    from opencood_radar.training.checkpoint import load_trained

    _, _, ep = load_trained(run, "cpu")
    assert ep == 3
    _, _, ep = load_trained(run, "cpu", last=True)
    assert ep == 6
    rows = training.read_learning_curves(run)
    assert [r["epoch"] for r in rows] == [1, 2, 3, 4, 5, 6]
    assert [r["val_loss"] for r in rows] == SCRIPTED and all(r["train_loss"] > 0 for r in rows)
    png = os.path.join(run, "learning_curves.png")
    assert os.path.getsize(png) > 5000
    from PIL import Image

    assert Image.open(png).size == (640, 400)


def test_early_stop(data, tmp_path, monkeypatch):
    _scripted_validation(monkeypatch, SCRIPTED)
    logs = []
    run = training.train(toy.hypes(data, epochs=6, early_stop_patience=2), logs_dir=str(tmp_path),
                         device="cpu", progress=False, log=logs.append)
    sel = yaml.safe_load(open(os.path.join(run, "selected.yaml")))
    assert sel["epoch"] == 3 and sel["early_stopped"] and sel["last_epoch"] == 5
    assert training.find_last_checkpoint(run) == 5
    assert any("early stop after epoch 5" in m for m in logs)
    # resuming a run that stopped early trains nothing more
    logs = []
    training.train(toy.hypes(data, epochs=6, early_stop_patience=2), model_dir=run, device="cpu", progress=False,
                   log=logs.append)
    assert training.find_last_checkpoint(run) == 5 and any("nothing to train" in m for m in logs)


def test_select_by_val_ap50_records_ap_curve(data, tmp_path):
    run = training.train(toy.hypes(data, epochs=2, select_by="val_ap50"), logs_dir=str(tmp_path), **QUIET,
                         val_ap=validation_ap50)
    rows = training.read_learning_curves(run)
    assert all(r["val_ap50"] is not None and 0.0 <= r["val_ap50"] <= 1.0 for r in rows)
    sel = training.read_selected(run)
    best = max(rows, key=lambda r: (r["val_ap50"], -r["epoch"]))
    assert sel["select_by"] == "val_ap50" and sel["epoch"] == best["epoch"]


def test_selection_keys_are_checked(data, tmp_path):
    with pytest.raises(TrainConfigError, match="train_params.select_by: expected one of val_ap50, val_loss, last"):
        training.train(toy.hypes(data, select_by="ap"), logs_dir=str(tmp_path), **QUIET)
    with pytest.raises(TrainConfigError, match="train_params.early_stop_patience"):
        training.train(toy.hypes(data, early_stop_patience="3"), logs_dir=str(tmp_path), **QUIET)
    with pytest.raises(TrainConfigError, match="val_ap50 / eval_ap: the validation AP needs val_ap="):
        training.train(toy.hypes(data, select_by="val_ap50"), logs_dir=str(tmp_path), **QUIET)


# ------------------------------------------------------------------ provenance and hypes drift
def test_checkpoint_records_provenance(run2, data):
    st = training.read_train_state(run2, 2)
    p = st["provenance"]
    import opencood_radar

    assert p["opencood_radar"] == opencood_radar.__version__ and p["torch"] == str(torch.__version__)
    assert p["hypes_sha256"] == training.hypes_hash(yaml.safe_load(st["hypes_yaml"]))
    assert p["train_split"]["scenarios"] == {"a": 8, "b": 8} and p["train_split"]["frames"] == 16
    assert p["seed"] == 3 and "command" in p and "git_commit" in p


def test_loading_under_changed_hypes_warns_naming_the_keys(run2, data):
    h = toy.hypes(data, epochs=2)
    h["train_params"]["seed"] = 3
    h["loss"]["args"]["pos_weight"] = 10.0
    h["optimizer"]["lr"] = 0.5
    model = toy.EngineToyNet(h["model"]["args"])
    with pytest.warns(UserWarning, match=r"changed keys loss\.args\.pos_weight, optimizer\.lr"):
        training.load_model_weights(model, run2, hypes=h)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the same hypes: no warning
        same = yaml.safe_load(training.read_train_state(run2, 2)["hypes_yaml"])
        training.load_model_weights(model, run2, hypes=same)


def test_incompatible_weights_are_refused_with_what_differs(run2, data):
    h = toy.hypes(data)
    h["model"]["args"]["channels"] = 9
    with pytest.raises(CheckpointError, match=r"net_epoch2\.pth: the weights do not fit the model.*shape mismatch: .*"
                                              r"body\.0\.weight: checkpoint \(6, 1, 3, 3\) vs model \(9, 1, 3, 3\)"
                                              r".*model\.args\.channels"), pytest.warns(UserWarning):
        training.load_model_weights(toy.EngineToyNet(h["model"]["args"]), run2, hypes=h)


def test_info_command_prints_provenance(run2, capsys):
    from opencood_radar.tools.cli import main

    assert main(["info", "--model_dir", run2]) == 0
    out = capsys.readouterr().out
    for needle in ("checkpoints  2: 1, 2", "selected     epoch", f"torch        {torch.__version__}",
                   "hypes hash", "train split", "16 frames in 2 scenario(s) [a:8, b:8]", "seed         3",
                   "config.yaml  matches the training hypes"):
        assert needle in out, (needle, out)
    assert main(["info", "--model_dir", run2, "--format", "yaml"]) == 0
    assert yaml.safe_load(capsys.readouterr().out)["provenance"]["seed"] == 3
    assert main(["info", "--model_dir", os.path.join(run2, "nope")]) == 2


# ------------------------------------------------------------------ inference CLI
def test_inference_refuses_zero_frames_and_records_split_dir(run2, data, tmp_path, capsys):
    from opencood_radar.tools.cli import main

    with pytest.raises(SystemExit) as e:
        main(["inference", "--model_dir", run2, "--max_frames", "0"])
    assert e.value.code == 2 and "expected an integer >= 1" in capsys.readouterr().err
    out = tmp_path / "eval.yaml"
    split = os.path.join(data, "validate")
    assert main(["inference", "--model_dir", run2, "--split_dir", split, "--device", "cpu", "--no_progress",
                 "--bootstrap", "0", "--output", str(out)]) == 0
    rec = yaml.safe_load(out.read_text())
    assert rec["split"] is None and rec["split_dir"] == os.path.abspath(split)
    assert rec["checkpoint"]["chosen_by"].startswith("selected.yaml") and rec["epoch"] == rec["checkpoint"]["epoch"]
    assert rec["provenance"]["training"]["hypes_sha256"] and rec["provenance"]["evaluation"]["torch"]


# ------------------------------------------------------------------ AMP, devices, DDP helpers
def test_loss_runs_in_fp32_on_outputs_of_autocast():
    lin = torch.nn.Conv2d(1, 1, 3, padding=1)

    class M(torch.nn.Module):
        def forward(self, ego):
            return {"psm": lin(ego["grid"])}

    crit = toy.EngineToyLoss({})
    batch = {"ego": {"grid": torch.rand(2, 1, 5, 5), "label_dict": {"heat": torch.zeros(2, 5, 5)}}}
    with torch.autocast("cpu", dtype=torch.bfloat16):
        assert lin(batch["ego"]["grid"]).dtype == torch.bfloat16  # autocast does lower the conv
    loss = epoch_step.forward_loss(M(), crit, batch, torch.device("cpu"), amp=False)
    assert crit.dtypes[-1] == torch.float32 and loss.dtype == torch.float32
    out = epoch_step.outputs_to_float({"a": [torch.zeros(1, dtype=torch.float16)], "b": torch.zeros(1, dtype=torch.int64)})
    assert out["a"][0].dtype == torch.float32 and out["b"].dtype == torch.int64


def test_grad_scaler_skips_an_overflowing_step_instead_of_aborting():
    p = torch.nn.Parameter(torch.ones(3))
    opt = torch.optim.SGD([p], lr=0.1)
    scaler = torch.amp.GradScaler("cpu", init_scale=2.0 ** 10)
    loss = (p * torch.tensor([1.0, float("inf"), 1.0])).sum()
    assert epoch_step.optimizer_step(loss, opt, scaler) is False  # skipped, no exception
    assert torch.equal(p.detach(), torch.ones(3)) and scaler.get_scale() < 2.0 ** 10
    opt.zero_grad()
    assert epoch_step.optimizer_step((p * 2).sum(), opt, scaler) is True
    assert not torch.equal(p.detach(), torch.ones(3))


def test_nonfinite_loss_without_amp_names_the_frames(data, tmp_path, monkeypatch):
    monkeypatch.setattr(epoch_step, "forward_loss", lambda *a, **k: torch.tensor(float("nan"), requires_grad=True))
    with pytest.raises(FloatingPointError, match=r"loss is nan .*frames of the batch: [ab]/0000\d\d"):
        training.train(toy.hypes(data, epochs=1), logs_dir=str(tmp_path), **QUIET)


def test_a_run_failing_before_its_first_checkpoint_is_marked_failed(data, tmp_path, monkeypatch):
    """A new run folder whose training stops before the first checkpoint gets failed.yaml with the error, so a
    folder holding only config.yaml is never mistaken for a run (issue 31)."""
    monkeypatch.setattr(epoch_step, "forward_loss", lambda *a, **k: torch.tensor(float("nan"), requires_grad=True))
    with pytest.raises(FloatingPointError):
        training.train(toy.hypes(data, epochs=1), logs_dir=str(tmp_path), **QUIET)
    (run_dir,) = [os.path.join(tmp_path, d) for d in os.listdir(tmp_path)]
    assert not [f for f in os.listdir(run_dir) if f.startswith("net_epoch")]
    failed = yaml.safe_load(open(os.path.join(run_dir, "failed.yaml")))
    assert failed["failed"] is True and failed["error"].startswith("FloatingPointError:") and "loss is nan" in failed["error"]


def test_device_follows_local_rank_under_torchrun(monkeypatch):
    monkeypatch.setenv("WORLD_SIZE", "2")
    monkeypatch.setenv("LOCAL_RANK", "1")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    assert training.resolve_device("cuda") == torch.device("cuda", 1)
    with pytest.warns(UserWarning, match="LOCAL_RANK=1 uses cuda:1"):
        assert training.resolve_device("cuda:0") == torch.device("cuda", 1)
    assert training.resolve_device("cpu") == torch.device("cpu")
    monkeypatch.setenv("WORLD_SIZE", "1")
    assert training.resolve_device("cuda:0") == torch.device("cuda", 0)


def test_unused_parameter_probe():
    m = toy.EngineToyNet({"channels": 2, "unused_branch": True})
    loss = m({"grid": torch.rand(1, 1, 4, 4)})["psm"].sum()
    assert training.ddp.unused_parameters(m, loss) == ["extra.weight", "extra.bias"]
    assert all(p.grad is None for p in m.parameters())  # the probe leaves .grad alone
    m2 = toy.EngineToyNet({"channels": 2})
    assert training.ddp.unused_parameters(m2, m2({"grid": torch.rand(1, 1, 4, 4)})["psm"].sum()) == []


def test_epoch_sampler_order_depends_on_seed_and_epoch_only():
    s = training.EpochSampler(10, seed=5)
    s.set_epoch(3)
    a = list(s)
    s2 = training.EpochSampler(10, seed=5)
    for e in range(3):  # earlier epochs consumed
        s2.set_epoch(e)
        list(s2)
    s2.set_epoch(3)
    assert list(s2) == a and sorted(a) == list(range(10))
    s.set_epoch(4)
    assert list(s) != a
    shards = [training.EpochSampler(7, seed=5, world=2, rank=r) for r in (0, 1)]
    got = [list(x) for x in shards]
    assert len(got[0]) == len(got[1]) == 4 and set(got[0] + got[1]) == set(range(7))


def test_pinned_memory_and_workers_defaults():
    assert 0 <= training.default_num_workers() <= 4
    assert training.default_num_workers(world=64) == 0


def _torchrun(template: str, data: str, tmp_path, name: str):
    """Write ``template`` (a training script with {toy_dir}, {data}, {logs}) and run it on 2 gloo processes;
    asserts a clean exit and returns the finished process (logs go to ``tmp_path / "logs"``)."""
    script = tmp_path / name
    script.write_text(template.format(toy_dir=os.path.dirname(os.path.abspath(__file__)), data=data,
                                      logs=str(tmp_path / "logs")))
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=os.getcwd())
    r = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
                        str(script)], capture_output=True, text=True, timeout=240, env=env)
    assert r.returncode == 0, r.stderr[-3000:]
    return r


DDP_SCRIPT = """
import sys
sys.path.insert(0, {toy_dir!r})
import engine_toy as toy
from opencood_radar import training
h = toy.hypes({data!r}, epochs=2)
h["model"]["args"]["unused_branch"] = True
training.train(h, logs_dir={logs!r}, device="cpu", progress=False)
"""


@pytest.mark.slow
def test_torchrun_finds_unused_parameters_and_shards_validation(data, tmp_path):
    r = _torchrun(DDP_SCRIPT, data, tmp_path, "ddp.py")
    assert "find_unused_parameters on: no gradient for extra.weight, extra.bias" in r.stdout
    run = os.path.join(tmp_path / "logs", os.listdir(tmp_path / "logs")[0])
    rows = training.read_learning_curves(run)
    assert len(rows) == 2 and all(r["val_loss"] is not None for r in rows)
    st = training.read_train_state(run, 2)
    assert len(st["rng_ranks"]) == 2 and st["world_size"] == 2


def test_read_frames_skips_bad_frames_keeping_dataset_indices(tmp_path):
    from opencood_radar.errors import CorruptFileError

    root = toy.make_data(str(tmp_path / "d"), corrupt=[("a", 1)])
    ds = toy.EngineToyDataset(toy.hypes(root), train=True)
    with pytest.raises(CorruptFileError, match="frame 1 is corrupt"):
        list(training.read_frames(ds, limit=3))
    bad = []
    got = [i for i, b in training.read_frames(ds, limit=4, skip_bad_frames=True, bad_frames=bad)]
    assert got == [0, 2, 3] and [b["frame"] for b in bad] == ["a/000001"]


def test_weights_do_not_depend_on_the_number_of_workers(data, tmp_path):
    a = training.train(toy.hypes(data, epochs=1), logs_dir=str(tmp_path / "a"), num_workers=0, **QUIET)
    b = training.train(toy.hypes(data, epochs=1), logs_dir=str(tmp_path / "b"), num_workers=2, **QUIET)
    assert toy.weights_hash(os.path.join(a, "net_epoch1.pth")) == toy.weights_hash(os.path.join(b, "net_epoch1.pth"))


DDP_BAD_FRAMES_SCRIPT = """
import sys
sys.path.insert(0, {toy_dir!r})
import engine_toy as toy
from opencood_radar import training
training.train(toy.hypes({data!r}, epochs=2), logs_dir={logs!r}, device="cpu", progress=False, skip_bad_frames=True)
"""


@pytest.mark.slow
def test_torchrun_bad_frames_of_every_rank_are_listed(tmp_path):
    """``--skip_bad_frames`` under torchrun: ``bad_frames.yaml`` (written by rank 0) lists the frames every
    rank skipped, not rank 0's only."""
    import yaml

    corrupt = [("a", 1), ("a", 4), ("b", 2), ("b", 6)]
    data = toy.make_data(str(tmp_path / "d"), corrupt=corrupt)
    _torchrun(DDP_BAD_FRAMES_SCRIPT, data, tmp_path, "ddp_bad.py")
    run = os.path.join(tmp_path / "logs", os.listdir(tmp_path / "logs")[0])
    rec = yaml.safe_load(open(os.path.join(run, "bad_frames.yaml")))
    frames = {f"{s}/{i:06d}" for s, i in corrupt}
    assert rec["count"] == 2 * len(corrupt)  # each corrupt frame read (and skipped) once per epoch, by one rank
    for epoch in (0, 1):
        assert sorted(f["frame"] for f in rec["frames"] if f["epoch"] == epoch) == sorted(frames)
    assert {f["rank"] for f in rec["frames"]} == {0, 1}
    assert training.read_train_state(run, 2)["bad_frames"] == rec["frames"]


SEEN_EPOCHS = []


@LOSSES.register()
class EpochAwareToyLoss(toy.EngineToyLoss):
    """The toy loss with an epoch-scheduled term's hook (as MDD's feature loss has)."""

    def set_epoch(self, epoch):
        SEEN_EPOCHS.append(int(epoch))


def test_losses_with_set_epoch_are_told_each_epoch_also_on_resume(tmp_path):
    data = toy.make_data(str(tmp_path / "d"))
    h = toy.hypes(data, epochs=2)
    h["loss"] = {"core_method": "EpochAwareToyLoss", "args": {}}
    SEEN_EPOCHS.clear()
    run = training.train(h, logs_dir=str(tmp_path / "logs"), device="cpu", progress=False, log=lambda *a: None)
    assert SEEN_EPOCHS == [0, 1]
    h3 = dict(h, train_params=dict(h["train_params"], epoches=3))
    SEEN_EPOCHS.clear()
    training.train(h3, model_dir=run, device="cpu", progress=False, log=lambda *a: None)
    assert SEEN_EPOCHS == [2]  # resumed at epoch 2: the schedule continues, it does not restart at 0


DDP_ONE_RANK_FAILS_SCRIPT = """
import os, sys
sys.path.insert(0, {toy_dir!r})
import engine_toy as toy
from opencood_radar import training
from opencood_radar.training import epoch as epoch_step
if os.environ["RANK"] == "1":
    def boom(*a, **k):
        raise RuntimeError("rank 1 failed on purpose")
    epoch_step.forward_loss = boom
training.train(toy.hypes({data!r}, epochs=2), logs_dir={logs!r}, device="cpu", progress=False)
"""


@pytest.mark.slow
def test_torchrun_a_failing_rank_ends_the_run_with_its_own_error(data, tmp_path):
    """One rank raising mid-epoch: the run ends (no wait on a collective teardown the peer never reaches), non-zero,
    and the failing rank's own exception is what the user reads."""
    script = tmp_path / "ddp_fail.py"
    script.write_text(DDP_ONE_RANK_FAILS_SCRIPT.format(toy_dir=os.path.dirname(os.path.abspath(__file__)), data=data,
                                                       logs=str(tmp_path / "logs")))
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=os.getcwd(), OPENCOOD_RADAR_DIST_TIMEOUT_MIN="2")
    r = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
                        str(script)], capture_output=True, text=True, timeout=200, env=env)
    assert r.returncode != 0
    assert "RuntimeError: rank 1 failed on purpose" in r.stderr
