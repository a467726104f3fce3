"""Shipped hypes are found from any working directory (a pip-installed package has no repo-root hypes_yaml/):
single YAMLs and whole groups, which the reproduce / demo presets name as ``hypes_yaml/<group>``."""
import os

import pytest

from opencood_radar.config.hypes_files import hypes_root, resolve_hypes_path


def test_files_and_groups_resolve_outside_the_repository(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # no hypes_yaml/ here
    assert resolve_hypes_path("tiny/where2comm_lra.yaml") == os.path.join(hypes_root(), "tiny", "where2comm_lra.yaml")
    assert resolve_hypes_path("hypes_yaml/tiny") == os.path.join(hypes_root(), "tiny")
    assert os.path.isdir(resolve_hypes_path("hypes_yaml/opv2v_r/"))
    with pytest.raises(FileNotFoundError, match="shipped groups"):
        resolve_hypes_path("hypes_yaml/no_such_group")
    with pytest.raises(FileNotFoundError):
        resolve_hypes_path("hypes_yaml/")  # the root itself is not a group


@pytest.mark.parametrize("preset", ["tiny", "demo", "paper", "truckscenes"])
def test_every_preset_finds_its_hypes_folder_outside_the_repository(tmp_path, monkeypatch, preset):
    from opencood_radar.paper.presets import PRESETS
    from opencood_radar.paper.variants import default_variants

    monkeypatch.chdir(tmp_path)
    folder = resolve_hypes_path(PRESETS[preset].hypes_dir)
    assert os.path.isdir(folder) and any(f.endswith(".yaml") for f in os.listdir(folder))
    if preset != "truckscenes":
        assert "where2comm_lra" in default_variants(preset)
