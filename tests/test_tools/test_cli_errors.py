"""One error style for every command: one line ``opencood-radar CMD: error: ...`` and exit 2 for user errors,
the traceback only with ``--debug``; OpenCOOD's own entry points (``python -m opencood_radar.tools.train`` and the
file path) run the command instead of exiting 0 silently."""
import os
import subprocess
import sys

import pytest

from opencood_radar.errors import ConfigError, DataError
from opencood_radar.tools import cli

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def _one_error_line(capsys, cmd, *words):
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith(f"opencood-radar {cmd}: error: "), err
    for w in words:
        assert w in err[0], (w, err)
    return err[0]


@pytest.mark.parametrize("argv, cmd, words", [
    (["train", "--model_dir", "/no/such/run"], "train", ["/no/such/run/config.yaml"]),
    (["train"], "train", ["--hypes_yaml"]),
    (["train", "--hypes_yaml", "tiny/where2comm_lra.yaml", "--num_workers", "-1"], "train", ["--num_workers"]),
    (["inference", "--model_dir", "/no/such/run"], "inference", ["--model_dir", "/no/such/run"]),
    (["info", "--model_dir", "/no/such/run"], "info", ["/no/such/run"]),
    (["visualize", "--model_dir", "/no/such/run", "--out", "unused"], "visualize", ["/no/such/run"]),
    (["stats", "--data_dir", "/no/such/data"], "stats", ["/no/such/data"]),
    (["weather", "--src", "/no/such/data", "--dst", "unused", "--condition", "fog"], "weather", ["/no/such/data"]),
    (["simulate", "--out", "unused", "--cavs", "9"], "simulate", ["cavs", "9"]),
    (["hypes", "convert", "--src", "/no/such.yaml", "--variant", "LRA"], "hypes convert", ["/no/such.yaml"]),
    (["demo", "--threads", "-2"], "demo", ["--threads"]),
    (["bench", "--threads", "0"], "bench", ["--threads"]),
])
def test_user_errors_are_one_line_exit_2(argv, cmd, words, capsys):
    assert cli.main(argv) == 2
    _one_error_line(capsys, cmd, *words)


def test_missing_data_folder_of_train_is_one_line(tmp_path, capsys):
    assert cli.main(["train", "--hypes_yaml", "tiny/where2comm_lra.yaml", "--data_dir", str(tmp_path / "nope"),
                     "--logs_dir", str(tmp_path / "logs"), "--no_progress"]) == 2
    _one_error_line(capsys, "train", str(tmp_path / "nope"))


def test_inference_refuses_a_fusion_method_the_models_do_not_have(tmp_path, capsys):
    assert cli.main(["inference", "--model_dir", str(tmp_path), "--fusion_method", "late"]) == 2
    _one_error_line(capsys, "inference", "--fusion_method late", "intermediate")


@pytest.mark.parametrize("exc, code", [(ConfigError("x.yaml: train_params.epoches: expected an int"), 2),
                                       (DataError("/d/train: no scenario folders"), 2),
                                       (FileNotFoundError(2, "No such file or directory", "/d/f.pcd"), 2),
                                       (RuntimeError("boom"), 1)])
def test_run_command_maps_errors_and_debug_reraises(exc, code, capsys):
    def fail(_args):
        raise exc

    assert cli.run_command("train", fail, None) == code
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    if code == 2:
        assert err[0].startswith("opencood-radar train: error: ")
        assert ("/d/f.pcd: no such file or directory" in err[0]) if isinstance(exc, FileNotFoundError) else \
            str(exc) in err[0]
    else:
        assert "internal error: RuntimeError: boom" in err[0] and "--debug" in err[0]
    with pytest.raises(type(exc)):
        cli.run_command("train", fail, None, debug=True)


def test_debug_flag_anywhere_shows_the_traceback():
    with pytest.raises(FileNotFoundError):
        cli.main(["train", "--model_dir", "/no/such/run", "--debug"])
    with pytest.raises(FileNotFoundError):
        cli.main(["--debug", "train", "--model_dir", "/no/such/run"])
    assert cli.split_debug(["host-train", "--", "--debug"]) == (["host-train", "--", "--debug"], False)


@pytest.mark.parametrize("launch", [
    ["-m", "opencood_radar.tools.train", "--hypes_yaml", "/no/such.yaml"],
    [os.path.join("opencood_radar", "tools", "train.py"), "--hypes_yaml", "/no/such.yaml", "--half"],
    ["-m", "opencood_radar.tools.inference", "--model_dir", "/no/such/run", "--fusion_method", "intermediate"],
    [os.path.join("opencood_radar", "tools", "inference.py"), "--model_dir", "/no/such/run",
     "--fusion_method", "intermediate", "--save_npy", "--global_sort_detections"],
])
def test_opencood_entry_points_run_the_command(launch):
    """OpenCOOD's habit (module or file path, its flag names) reaches the command: it fails on the missing
    path (exit 2, one line) instead of exiting 0 having done nothing."""
    r = subprocess.run([sys.executable] + launch, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 2, (r.stdout, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "/no/such" in lines[0] and ": error: " in lines[0], r.stderr
