"""Reliability, config: top-level typos and quoted booleans on the shipped YAMLs.

Before: a top-level ``modalty:`` or ``wild_settings:`` was ignored (the pipeline then ran with the defaults
of the missing section, e.g. a LiDAR-only model reading radar), and ``modality.radar: "false"`` /
``proj_first: "false"`` were read as True. Now each is a ConfigError naming the file and the key."""
import os

import pytest
import yaml

from opencood_radar.config import dump_hypes, load_hypes, read_yaml
from opencood_radar.errors import ConfigError
from opencood_radar.config.hypes_files import shipped_hypes


def _shipped(group, stem):
    return shipped_hypes(group)[stem]


def _write(tmp_path, h):
    p = tmp_path / "user.yaml"
    p.write_text(yaml.safe_dump(h, sort_keys=False))
    return str(p)


@pytest.mark.parametrize("good, typo", [("modality", "modalty"), ("wild_setting", "wild_settings")])
def test_top_level_typo_is_refused_with_suggestion(tmp_path, good, typo):
    h = read_yaml(_shipped("tiny", "where2comm_l"))
    h[typo] = h.pop(good)
    p = _write(tmp_path, h)
    with pytest.raises(ConfigError) as exc:
        load_hypes(p)
    assert str(exc.value).startswith(f"{p}: {typo}: unknown top-level key; did you mean {good!r}?")


@pytest.mark.parametrize("stem, path", [
    ("where2comm_l", ("modality", "radar")),
    ("where2comm_lr", ("fusion", "args", "proj_first")),
    ("bm2cp_rc", ("modality", "camera")),
    ("where2comm_lr", ("radar", "history_compensation")),
])
def test_string_false_is_refused(tmp_path, stem, path):
    h = read_yaml(_shipped("tiny", stem))
    node = h
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = "false"
    p = _write(tmp_path, h)
    with pytest.raises(ConfigError) as exc:
        load_hypes(p)
    assert f"{p}: {'.'.join(path)}: expected a boolean true / false (write it without quotes)" in str(exc.value)


def test_user_keys_under_extras_pass(tmp_path):
    h = read_yaml(_shipped("tiny", "where2comm_lra"))
    h["extras"] = {"owner": "me", "note": "false", "ablation": {"k": 3}}
    out = load_hypes(_write(tmp_path, h))
    assert out["extras"]["owner"] == "me"


def test_run_folder_config_round_trip_still_loads(tmp_path):
    """A run folder's config.yaml (the parsed hypes as dumped at train time) must load again for resume."""
    for group in ("tiny", "opv2v_r", "truckscenes"):
        for stem, path in shipped_hypes(group).items():
            p = tmp_path / f"{group}_{stem}.yaml"
            p.write_text(dump_hypes(load_hypes(path)))
            again = load_hypes(str(p))
            assert again["name"] == read_yaml(path)["name"]
            assert not any(str(k).startswith("__") for k in yaml.safe_load(p.read_text()))


def test_train_command_stops_on_typo_before_any_work(tmp_path, capsys):
    """The command-line path: `train` exits non-zero with the message (no traceback, no run folder)."""
    from opencood_radar.tools.cli import main
    h = read_yaml(_shipped("tiny", "where2comm_l"))
    h["modalty"] = h.pop("modality")
    p = _write(tmp_path, h)
    rc = main(["train", "--hypes_yaml", p, "--logs_dir", str(tmp_path / "logs"), "--device", "cpu"])
    err = capsys.readouterr().err
    assert rc != 0 and "modalty: unknown top-level key; did you mean 'modality'?" in err
    assert not (tmp_path / "logs").exists() or not os.listdir(tmp_path / "logs")
