"""Concurrent and careless runs: a lock on a model_dir, output folders checked before the work, CLI values
validated like YAML values (one line, exit code 2)."""
import json
import os
import socket
import subprocess
import sys

import pytest

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(os.path.dirname(HERE), "test_training"))

import engine_toy as toy  # noqa: E402

from opencood_radar import training  # noqa: E402
from opencood_radar.data.wild import WildSetting  # noqa: E402
from opencood_radar.errors import ConfigError, OutputNotWritableError, RunLockedError  # noqa: E402
from opencood_radar.eval.evaluate import evaluate_run  # noqa: E402
from opencood_radar.training.run_folder import LOCK_FILE, acquire_run_lock, lock_state  # noqa: E402
from opencood_radar.utils.writable import require_writable_dir  # noqa: E402


def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def test_second_lock_is_refused_naming_the_owner(tmp_path):
    lock = acquire_run_lock(str(tmp_path), log=lambda *_: None)
    with pytest.raises(RunLockedError, match=rf"in use by another trainer \(pid {os.getpid()} on "
                                             rf"{socket.gethostname()}.*{LOCK_FILE}"):
        acquire_run_lock(str(tmp_path), log=lambda *_: None)
    lock.release()
    assert not (tmp_path / LOCK_FILE).exists()
    acquire_run_lock(str(tmp_path), log=lambda *_: None).release()


def test_stale_lock_is_reported_and_taken_over(tmp_path):
    pid = _dead_pid()
    (tmp_path / LOCK_FILE).write_text(json.dumps({"pid": pid, "host": socket.gethostname(), "started": "then"}))
    assert lock_state(str(tmp_path / LOCK_FILE)) == "stale"
    said = []
    lock = acquire_run_lock(str(tmp_path), log=said.append)
    assert len(said) == 1 and f"stale lock of pid {pid}" in said[0] and "taking it over" in said[0]
    assert json.loads((tmp_path / LOCK_FILE).read_text())["pid"] == os.getpid()
    lock.release()


def test_lock_of_another_host_counts_as_held(tmp_path):
    (tmp_path / LOCK_FILE).write_text(json.dumps({"pid": 1, "host": "elsewhere.invalid", "started": "x"}))
    with pytest.raises(RunLockedError, match="elsewhere.invalid"):
        acquire_run_lock(str(tmp_path), log=lambda *_: None)


def test_second_trainer_on_a_model_dir_refuses_and_writes_nothing(tmp_path):
    data = toy.make_data(str(tmp_path / "data"))
    run = tmp_path / "run"
    run.mkdir()
    owner = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        (run / LOCK_FILE).write_text(json.dumps({"pid": owner.pid, "host": socket.gethostname(), "started": "now"}))
        with pytest.raises(RunLockedError, match=f"pid {owner.pid}"):
            training.train(toy.hypes(data, epochs=1), model_dir=str(run), device="cpu", progress=False,
                           log=lambda *_: None)
        assert sorted(os.listdir(run)) == [LOCK_FILE]  # no checkpoint, curve or config of the second trainer
    finally:
        owner.kill()
        owner.wait()


def test_finished_training_leaves_no_lock(tmp_path):
    data = toy.make_data(str(tmp_path / "data"))
    out = training.train(toy.hypes(data, epochs=1), logs_dir=str(tmp_path / "logs"), device="cpu", progress=False,
                         log=lambda *_: None)
    assert not os.path.exists(os.path.join(out, LOCK_FILE)) and os.path.isfile(os.path.join(out, "config.yaml"))


def test_unwritable_output_is_refused_before_any_work(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    empty = tmp_path / "not_a_run"  # were the output checked after loading, this would fail on config.yaml
    empty.mkdir()
    with pytest.raises(OutputNotWritableError, match=r"--output.*file.*cannot write there"):
        evaluate_run(str(empty), "cpu", output=str(blocker / "eval.yaml"))
    with pytest.raises(OutputNotWritableError, match="--save_predictions"):
        evaluate_run(str(empty), "cpu", output=str(tmp_path / "e.yaml"), save_predictions=str(blocker / "p"))


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_read_only_output_folder_is_refused(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        with pytest.raises(OutputNotWritableError, match="permission denied"):
            require_writable_dir(str(ro), "--output")
    finally:
        ro.chmod(0o700)


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "opencood_radar", *args], capture_output=True, text=True,
                          timeout=300, env=dict(os.environ, PYTHONPATH=os.getcwd()))


@pytest.mark.parametrize("item,match", [
    ("loc_err=maybe", "--wild loc_err='maybe': expected true or false"),
    ("xyz_std=-0.5", "--wild xyz_std=-0.5: expected a number >= 0"),
    ("async_mode=later", "--wild async_mode='later': expected one of sim, real"),
])
def test_cli_wild_values_one_line_exit_2(tmp_path, item, match):
    p = _cli("inference", "--model_dir", str(tmp_path), "--wild", item)
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert p.returncode == 2 and len(lines) == 1 and match in lines[0], p.stderr


def test_cli_train_on_a_locked_folder_is_one_line_exit_2(tmp_path):
    from opencood_radar.tools.cli import run_command

    lock = acquire_run_lock(str(tmp_path), log=lambda *_: None)
    try:
        def fake(args):
            acquire_run_lock(str(tmp_path))

        assert run_command("train", fake, None) == 2
    finally:
        lock.release()


def test_yaml_wild_booleans_are_checked_too():
    with pytest.raises(ConfigError, match="wild_setting.loc_err: expected true or false, got 'maybe'"):
        WildSetting({"loc_err": "maybe"})
    assert WildSetting({"loc_err": True}).loc_err is True


@pytest.mark.parametrize("item,match", [
    ("fov=maybe", "--data fov='maybe': expected true or false"),
    ("radar.max_abs_doppler=-3", "--data radar.max_abs_doppler=-3: expected a number > 0 or null"),
    ("radar.velocity_encoding=kmh", "--data radar.velocity_encoding='kmh': expected one of auto, mps, flag"),
])
def test_data_override_values_are_checked(item, match):
    from opencood_radar.eval import overrides

    with pytest.raises(ConfigError, match=match.replace("(", r"\(").replace(")", r"\)")):
        overrides.parse_data_overrides([item])
    assert overrides.parse_data_overrides(["radar.max_abs_doppler=null", "fov=true"]) == {
        "radar.max_abs_doppler": None, "fov": True}
