"""Nothing read from data, a cache or a run folder executes code.

For each path a marker-writing payload is planted and the test asserts the marker is NOT written: a malicious
``stats.pkl`` in the reproduce step cache, a ``module:`` in a run folder's ``config.yaml`` (the fuser's and the
radar reader's), read by ``inference`` / ``visualize`` (``load_trained``) without ``--trust_config_code``."""
import os
import pickle
import subprocess
import sys

import numpy as np
import pytest
import yaml

from opencood_radar.config import read_yaml
from opencood_radar.errors import ConfigError, DataError
from opencood_radar.paper import steps
from opencood_radar.training.checkpoint import check_config_code, config_code_keys, load_trained

TINY = os.path.join(os.path.dirname(steps.__file__), "..", "hypes_yaml", "tiny")


class _Payload:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def _stats():
    rs = {0.3: {"tp": [1.0, 0.0], "fp": [0.0, 1.0], "gt": 2, "score": [0.9, 0.4]},
          0.5: {"tp": np.array([1.0]), "fp": np.array([0.0]), "gt": 1, "score": np.array([0.8], np.float32)}}
    return {"result_stats": {"C": rs}, "scenario_stats": {"C": {"s0": rs}},
            "range_stats": {"C": {"0-30": {"s0": rs}}}, "forward_ms": [1.5, 2.0], "resample_unit": "scenario",
            "ignored": "not stored"}


def test_stats_cache_is_json_and_round_trips(tmp_path):
    path = str(tmp_path / steps.STATS_FILE)
    steps.write_stats(path, _stats())
    with open(path) as fh:
        assert fh.read(1) == "{"  # a text data format, not a pickle
    back = steps.read_stats(path)
    assert set(back) == set(steps.STATS_KEYS)
    rs = back["result_stats"]["C"]
    assert set(rs) == {0.3, 0.5}  # float keys survive
    assert rs[0.3]["tp"] == [1.0, 0.0] and rs[0.3]["gt"] == 2
    assert isinstance(rs[0.5]["score"], np.ndarray) and rs[0.5]["score"].dtype == np.float32
    assert back["forward_ms"] == [1.5, 2.0]


def test_malicious_legacy_stats_pkl_is_refused_and_runs_nothing(tmp_path):
    marker = tmp_path / "PWNED"
    step = tmp_path / "steps" / "eval_x_opv2v_test"
    step.mkdir(parents=True)
    with open(step / steps.LEGACY_STATS_FILE, "wb") as fh:
        pickle.dump({"result_stats": _Payload(str(marker))}, fh)
    with pytest.raises(DataError, match=r"stats\.pkl: refused .*Delete the folder .*eval_x_opv2v_test"):
        steps.read_stats(str(step / steps.STATS_FILE))  # the new name is absent: the old file is tried
    assert not marker.exists()


def test_legacy_stats_pkl_of_numbers_and_arrays_still_reads(tmp_path):
    step = tmp_path / "s"
    step.mkdir()
    st = {k: _stats()[k] for k in steps.STATS_KEYS}
    for proto in (2, 4, 5):
        with open(step / steps.LEGACY_STATS_FILE, "wb") as fh:
            pickle.dump(st, fh, protocol=proto)
        back = steps.read_stats(str(step / steps.STATS_FILE))
        np.testing.assert_array_equal(back["result_stats"]["C"][0.5]["score"], st["result_stats"]["C"][0.5]["score"])


def _run_folder(tmp_path, where, module):
    h = read_yaml(os.path.join(TINY, "where2comm_l.yaml"))
    node = h
    for part in where:
        node = node.setdefault(part, {})
    node["module"] = module
    d = tmp_path / "run"
    d.mkdir()
    (d / "config.yaml").write_text(yaml.safe_dump(h))
    return str(d)


@pytest.fixture
def marker_module(tmp_path, monkeypatch):
    """A module that writes a marker file when imported, importable from sys.path."""
    marker = tmp_path / "IMPORTED"
    pkg = tmp_path / "site"
    pkg.mkdir()
    (pkg / "evil_fuser_mod.py").write_text(f"open({str(marker)!r}, 'w').write('ran')\n")
    monkeypatch.syspath_prepend(str(pkg))
    yield "evil_fuser_mod", marker
    sys.modules.pop("evil_fuser_mod", None)


@pytest.mark.parametrize("where,key", [
    (("model", "args", "fusion_args", "fuser"), "model.args.fusion_args.fuser.module"),
    (("radar",), "radar.module"),
])
def test_run_folder_module_is_not_imported_without_trust(tmp_path, marker_module, where, key):
    name, marker = marker_module
    run = _run_folder(tmp_path, where, name)
    with pytest.raises(ConfigError, match=rf"config\.yaml: {key}: 'evil_fuser_mod' would import code.*--trust_config_code"):
        load_trained(run, "cpu")
    assert not marker.exists()


def test_trust_flag_lets_the_module_through(tmp_path, marker_module):
    name, marker = marker_module
    h = {"radar": {"module": name}}
    assert config_code_keys(h) == ["radar.module"]
    check_config_code(h, "x/config.yaml", trust=True)  # no refusal: the caller goes on to import it
    with pytest.raises(ConfigError, match="radar.module"):
        check_config_code(h, "x/config.yaml", trust=False)


@pytest.mark.parametrize("cmd", ["inference", "visualize"])
def test_cli_refuses_in_one_line_with_exit_2(tmp_path, marker_module, cmd):
    name, marker = marker_module
    run = _run_folder(tmp_path, ("model", "args", "fusion_args", "fuser"), name)
    extra = ["--out", str(tmp_path / "vis")] if cmd == "visualize" else []
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(tmp_path / "site"), os.getcwd()]))
    p = subprocess.run([sys.executable, "-m", "opencood_radar", cmd, "--model_dir", run, "--split_dir", str(tmp_path),
                        *extra], capture_output=True, text=True, env=env, timeout=300)
    assert p.returncode == 2, p.stderr
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "--trust_config_code" in lines[0] and "fuser.module" in lines[0], p.stderr
    assert not marker.exists()


def test_relative_module_name_is_a_config_error_not_a_traceback():
    from opencood_radar.errors import ModelConfigError
    from opencood_radar.models.fusion.fusers import import_fuser_module

    with pytest.raises(ModelConfigError, match="cannot import '.relative'"):
        import_fuser_module(".relative")
