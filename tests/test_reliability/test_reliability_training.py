"""Reliability of the training engine: tampered and corrupt run folders, kill + resume, bad frames."""
import os
import signal
import subprocess
import sys
import time

import pytest
import torch
import yaml

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(os.path.dirname(HERE), "test_training"))

import engine_toy as toy  # noqa: E402

from opencood_radar import training  # noqa: E402
from opencood_radar.errors import CheckpointError, CorruptFileError  # noqa: E402

QUIET = dict(device="cpu", progress=False, log=lambda *_: None)

SCRIPT = """
import os, sys
sys.path.insert(0, {toy_dir!r})
import torch
torch.set_num_threads(1)
import engine_toy as toy
from opencood_radar import training
h = toy.hypes({data!r}, epochs={epochs})
model_dir = {model_dir!r}
os.makedirs(model_dir, exist_ok=True)
training.train(h, model_dir=model_dir, device="cpu", progress=False)
print("DONE", flush=True)
"""


def _script(tmp_path, data, model_dir, epochs):
    p = tmp_path / f"train_{os.path.basename(model_dir)}.py"
    p.write_text(SCRIPT.format(toy_dir=os.path.join(os.path.dirname(HERE), "test_training"), data=data,
                               model_dir=str(model_dir), epochs=epochs))
    return [sys.executable, str(p)]


def _env(sleep="0"):
    return dict(os.environ, OMP_NUM_THREADS="1", ENGINE_TOY_SLEEP=sleep, PYTHONPATH=os.getcwd())


@pytest.fixture(autouse=True)
def one_thread():
    """In-process runs use one thread like the subprocess runs they are compared with."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return toy.make_data(str(tmp_path_factory.mktemp("engine_data")))


@pytest.fixture(scope="module")
def full_run(data, tmp_path_factory):
    """An uninterrupted 4-epoch run in a subprocess (same setting as the killed one)."""
    tmp = tmp_path_factory.mktemp("full")
    run = tmp / "run"
    r = subprocess.run(_script(tmp, data, run, 4), capture_output=True, text=True, timeout=300, env=_env())
    assert r.returncode == 0, r.stderr[-2000:]
    return str(run)


@pytest.mark.slow
def test_kill_by_pid_mid_epoch_then_resume_is_bit_identical(data, full_run, tmp_path):
    run = tmp_path / "killed"
    # slow reading (20 ms per frame, 16 frames per epoch) so that the kill lands inside epoch 3
    proc = subprocess.Popen(_script(tmp_path, data, run, 4), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            env=_env("0.02"))
    deadline = time.time() + 240
    while not (run / "net_epoch2.pth").exists():
        assert proc.poll() is None, proc.stderr.read().decode()[-2000:]
        assert time.time() < deadline, "epoch 2 never finished"
        time.sleep(0.02)
    time.sleep(0.15)  # a few frames into epoch 3
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    assert training.find_last_checkpoint(str(run)) == 2, "the kill was meant to land inside epoch 3"
    r = subprocess.run(_script(tmp_path, data, run, 4), capture_output=True, text=True, timeout=300, env=_env())
    assert r.returncode == 0, r.stderr[-2000:]
    assert "resuming from" in r.stdout and "(epoch 2)" in r.stdout
    a = toy.weights_hash(os.path.join(full_run, "net_epoch4.pth"))
    b = toy.weights_hash(os.path.join(run, "net_epoch4.pth"))
    print(f"weights sha256 uninterrupted {a[:16]} killed+resumed {b[:16]}")
    assert a == b
    # the learning curve of the resumed run equals the uninterrupted one too
    assert training.read_learning_curves(full_run)[-1]["train_loss"] == training.read_learning_curves(str(run))[-1]["train_loss"]
    assert not [f for f in os.listdir(run) if f.endswith(".tmp")]


def _copy_run(src, dst):
    import shutil

    shutil.copytree(src, dst)
    return str(dst)


def _resume_in_process(data, run, epochs=4):
    logs = []
    with pytest.warns(UserWarning) as rec:
        training.train(toy.hypes(data, epochs=epochs), model_dir=run, device="cpu", progress=False, log=logs.append)
    return logs, [str(w.message) for w in rec]


def _cut_back_to(run, epoch):
    """Make a finished 4-epoch run look like one that stopped after ``epoch`` (later files removed)."""
    for ep in range(epoch + 1, 5):
        for f in (f"net_epoch{ep}.pth", f"train_state_epoch{ep}.pth"):
            p = os.path.join(run, f)
            if os.path.exists(p):
                os.remove(p)


@pytest.mark.slow
def test_corrupt_latest_checkpoint_falls_back_with_warning(data, full_run, tmp_path):
    want = toy.weights_hash(os.path.join(full_run, "net_epoch4.pth"))
    run = _copy_run(full_run, tmp_path / "r")
    _cut_back_to(run, 3)
    net3 = os.path.join(run, "net_epoch3.pth")
    with open(net3, "r+b") as fh:  # truncated latest checkpoint
        fh.truncate(os.path.getsize(net3) // 2)
    logs, warns = _resume_in_process(data, run)
    assert any("net_epoch3.pth" in w and "unreadable" in w and "falling back" in w for w in warns), warns
    assert any("(epoch 2)" in m for m in logs)
    assert toy.weights_hash(os.path.join(run, "net_epoch4.pth")) == want


def test_kill_between_the_two_files_never_gives_a_fresh_optimiser(data, full_run, tmp_path):
    """net_epoch3 present without its train state (and the reverse): the previous pair is used."""
    want = toy.weights_hash(os.path.join(full_run, "net_epoch4.pth"))
    run = _copy_run(full_run, tmp_path / "r")
    _cut_back_to(run, 3)
    os.remove(os.path.join(run, "train_state_epoch3.pth"))
    logs, warns = _resume_in_process(data, run)
    assert any("train_state_epoch3.pth: missing" in w for w in warns), warns
    assert not any("fresh optimiser" in w for w in warns)
    assert toy.weights_hash(os.path.join(run, "net_epoch4.pth")) == want
    # the other order (train state written, net file not yet): resumes from epoch 2 silently and exactly
    run2 = _copy_run(full_run, tmp_path / "r2")
    _cut_back_to(run2, 3)
    os.remove(os.path.join(run2, "net_epoch3.pth"))
    logs = []
    training.train(toy.hypes(data, epochs=4), model_dir=run2, device="cpu", progress=False, log=logs.append)
    assert any("(epoch 2)" in m for m in logs)
    assert toy.weights_hash(os.path.join(run2, "net_epoch4.pth")) == want


def test_mixed_pair_is_detected_by_hash(data, full_run, tmp_path):
    run = _copy_run(full_run, tmp_path / "r")
    _cut_back_to(run, 3)
    import shutil

    shutil.copy(os.path.join(run, "net_epoch2.pth"), os.path.join(run, "net_epoch3.pth"))  # wrong weights
    logs, warns = _resume_in_process(data, run)
    assert any("net_epoch3.pth: does not match train_state_epoch3.pth" in w for w in warns), warns


def test_stale_temporaries_are_removed_on_resume(data, full_run, tmp_path):
    run = _copy_run(full_run, tmp_path / "r")
    for name in (".net_epoch5.pth.abc123.tmp", ".train_state_epoch5.pth.x.tmp"):
        open(os.path.join(run, name), "wb").close()  # 0-byte leftovers of a killed atomic write
    logs = []
    training.train(toy.hypes(data, epochs=4), model_dir=run, device="cpu", progress=False, log=logs.append)
    assert not [f for f in os.listdir(run) if f.endswith(".tmp")]
    assert any("removed 2 stale temporary file(s)" in m for m in logs)


class _Payload:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_tampered_train_state_is_refused_and_runs_nothing(data, tmp_path):
    run = training.train(toy.hypes(data, epochs=1), logs_dir=str(tmp_path / "logs"), **QUIET)
    marker = tmp_path / "PWNED"
    state = os.path.join(run, "train_state_epoch1.pth")
    torch.save({"epoch": 1, "optimizer": _Payload(str(marker))}, state)
    with pytest.raises(CheckpointError, match=r"train_state_epoch1\.pth: refused: .*weights_only"):
        training.safe_load(state)
    with pytest.raises(CheckpointError, match=r"train_state_epoch1\.pth: refused"):
        training.train(toy.hypes(data, epochs=2), model_dir=run, **QUIET)
    assert not marker.exists(), "the payload ran"
    # the same payload in a net file (inference / info path)
    net = os.path.join(run, "net_epoch1.pth")
    torch.save({"w": _Payload(str(marker))}, net)
    with pytest.raises(CheckpointError, match=r"net_epoch1\.pth: refused"):
        training.load_model_weights(toy.EngineToyNet({"channels": 6}), run)
    assert not marker.exists()


def test_truncated_train_state_names_the_file(data, tmp_path):
    run = training.train(toy.hypes(data, epochs=1), logs_dir=str(tmp_path / "logs"), **QUIET)
    state = os.path.join(run, "train_state_epoch1.pth")
    with open(state, "r+b") as fh:
        fh.truncate(100)
    with pytest.raises(CheckpointError, match=r"train_state_epoch1\.pth: unreadable checkpoint"):
        training.read_train_state(run, 1)


def test_train_state_holds_only_plain_data(data, tmp_path):
    run = training.train(toy.hypes(data, epochs=1), logs_dir=str(tmp_path / "logs"), **QUIET)
    st = torch.load(os.path.join(run, "train_state_epoch1.pth"), weights_only=True)  # would raise otherwise
    assert torch.is_tensor(st["rng"]["torch"]) and torch.is_tensor(st["rng"]["numpy"]["keys"])
    assert torch.is_tensor(st["rng"]["python"]["state"]) and st["rng"]["python"]["state"].numel() == 625
    assert st["model_sha256"] == training.checkpoint.file_sha256(os.path.join(run, "net_epoch1.pth"))


def test_bad_frames_fail_fast_by_default_and_are_skipped_on_request(tmp_path):
    data = toy.make_data(str(tmp_path / "d"), corrupt=[("a", 3)])
    with pytest.raises(CorruptFileError, match=r"a/frames\.yaml: frame 3 is corrupt"):
        training.train(toy.hypes(data, epochs=1), logs_dir=str(tmp_path / "logs"), **QUIET)
    run = training.train(toy.hypes(data, epochs=2), logs_dir=str(tmp_path / "logs2"), skip_bad_frames=True, **QUIET)
    rec = yaml.safe_load(open(os.path.join(run, "bad_frames.yaml")))
    assert rec["count"] == 2 and len(rec["frames"]) == 2  # read (and skipped) once per epoch
    assert {f["frame"] for f in rec["frames"]} == {"a/000003"}
    assert all("CorruptFileError" in f["error"] for f in rec["frames"])
    assert training.find_last_checkpoint(run) == 2
