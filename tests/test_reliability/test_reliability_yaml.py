"""A size limit on every YAML read: an alias bomb, a recursive alias, an oversize document or a FIFO is refused
with one line naming the file before anything walks the document (hypes, run-folder files, frame yamls, CLI
values). Each case must finish in well under a second (before: 240 s and 8 GB for a 10^8-leaf ``extras:``)."""
import os
import time

import pytest

from opencood_radar.config import read_yaml
from opencood_radar.data.io.frame_yaml import load_yaml_text, read_frame_yaml, read_frame_yaml_keys
from opencood_radar.errors import CheckpointError, ConfigError, DataError
from opencood_radar.eval import overrides
from opencood_radar.training.run_info import collect_info
from opencood_radar.training.select import read_selected
from opencood_radar.utils import safe_yaml


def bomb(levels: int = 8, width: int = 10, key: str = "extras") -> str:
    """``width ** levels`` leaves in a few hundred bytes."""
    lines = [f"{key}:", "  l0: &l0 [" + ", ".join(["x"] * width) + "]"]
    for i in range(1, levels):
        lines.append(f"  l{i}: &l{i} [" + ", ".join([f"*l{i - 1}"] * width) + "]")
    return "\n".join(lines) + "\n"


FRAME = "lidar_pose: [0.0, 0.0, 1.8, 0.0, 0.0, 0.0]\n"


def test_alias_bomb_in_hypes_is_refused_fast(tmp_path):
    p = tmp_path / "h.yaml"
    p.write_text("name: x\n" + bomb())
    with pytest.raises(ConfigError, match=r"h\.yaml: YAML document expands to more than .* nodes"):
        t0 = time.perf_counter()
        read_yaml(str(p))
    assert time.perf_counter() - t0 < 2.0


def test_recursive_alias_is_refused(tmp_path):
    p = tmp_path / "r.yaml"
    p.write_text("a: &a [1, *a]\n")
    with pytest.raises(ConfigError, match="refers to itself"):
        read_yaml(str(p))


def test_oversize_document_is_refused_before_parsing(tmp_path, monkeypatch):
    monkeypatch.setattr(safe_yaml, "MAX_BYTES", 1000)
    p = tmp_path / "big.yaml"
    p.write_text("name: x\nextras:\n" + "".join(f"  k{i}: {i}\n" for i in range(200)))
    with pytest.raises(ConfigError, match=r"big\.yaml: YAML file of .* bytes is over the 1,000-byte limit"):
        read_yaml(str(p))


def test_fifo_hypes_is_refused_not_blocking(tmp_path):
    p = tmp_path / "fifo.yaml"
    os.mkfifo(p)
    with pytest.raises(ConfigError, match="expected a regular YAML file, found a FIFO"):
        read_yaml(str(p))


def test_ordinary_hypes_still_reads(tmp_path):
    p = tmp_path / "ok.yaml"
    p.write_text("name: x\nlr: 1e-3\ngeo: &g [1, 2]\nuse: *g\n")
    assert read_yaml(str(p)) == {"name": "x", "lr": 0.001, "geo": [1, 2], "use": [1, 2]}


def test_run_folder_config_bomb_is_refused_by_info(tmp_path):
    d = tmp_path / "run"
    d.mkdir()
    (d / "config.yaml").write_text("name: x\n" + bomb())
    with pytest.raises(ConfigError, match=r"config\.yaml: YAML document expands"):
        collect_info(str(d))


def test_selected_yaml_bomb_is_refused(tmp_path):
    (tmp_path / "selected.yaml").write_text("epoch: 1\n" + bomb())
    with pytest.raises(CheckpointError, match=r"selected\.yaml: YAML document expands"):
        read_selected(str(tmp_path))


def test_frame_yaml_bomb_is_a_data_error_naming_the_file(tmp_path):
    p = tmp_path / "000000.yaml"
    p.write_text(FRAME + bomb(key="vehicles"))
    with pytest.raises(DataError, match=r"000000\.yaml: YAML document expands"):
        read_frame_yaml(str(p))
    with pytest.raises(DataError, match=r"000000\.yaml: YAML document expands"):
        read_frame_yaml_keys(str(p), {"lidar_pose"})
    with pytest.raises(DataError, match="expands"):
        load_yaml_text(FRAME + bomb(key="vehicles"), "frame")


def test_frame_yaml_directory_and_fifo_are_data_errors(tmp_path):
    d = tmp_path / "000002.yaml"
    d.mkdir()
    with pytest.raises(DataError, match="found a directory"):
        read_frame_yaml(str(d))
    f = tmp_path / "000004.yaml"
    os.mkfifo(f)
    with pytest.raises(DataError, match="found a FIFO"):
        read_frame_yaml_keys(str(f), {"lidar_pose"})


def test_plain_frame_yaml_still_takes_the_fast_path(tmp_path):
    p = tmp_path / "000000.yaml"
    p.write_text(FRAME + "vehicles:\n  7:\n    extent: [1.0, 2.0, 0.7]\n")
    assert read_frame_yaml(str(p))["vehicles"][7]["extent"] == [1.0, 2.0, 0.7]


def test_cli_value_bomb_is_refused():
    with pytest.raises(ConfigError, match="--wild xyz_std: YAML document expands"):
        overrides.parse_wild(["xyz_std=" + "{a: &a [x,x,x,x,x,x,x,x,x,x], " + ", ".join(
            f"b{i}: &b{i} [" + ", ".join([f"*{'a' if i == 0 else 'b' + str(i - 1)}"] * 10) + "]"
            for i in range(7)) + "}"])
