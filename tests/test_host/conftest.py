"""Fixtures of the host tests: they run against the real OpenCOOD (``opencoodx==0.1.19``) in the host venv
made by ``scripts/install_opencood_host.sh``; without ``opencood`` they are skipped, saying so."""
from __future__ import annotations

import copy
import importlib
import os

import pytest

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
TINY_DIR = os.path.join(REPO, "hypes_yaml", "tiny")


def _opencood_missing():
    try:
        importlib.import_module("opencood.tools.train_utils")
        importlib.import_module("opencood.data_utils.datasets")
    except ImportError as exc:  # ModuleNotFoundError included
        return (f"the real OpenCOOD is not importable here ({type(exc).__name__}: {exc}); run these tests in the "
                f"host venv: bash scripts/install_opencood_host.sh VENV && VENV/bin/python -m pytest tests/test_host")
    return None


OPENCOOD_MISSING = _opencood_missing()


@pytest.fixture(scope="session")
def host():
    """``register_opencood()`` once; returns its :class:`HostNames`."""
    if OPENCOOD_MISSING:
        pytest.skip(OPENCOOD_MISSING)
    from opencood_radar.host import register_opencood

    return register_opencood()


@pytest.fixture(scope="session")
def tiny_yaml():
    """``tiny_yaml(name)`` -> path of ``hypes_yaml/tiny/<name>`` (fails, naming the folder, when missing)."""
    return _tiny_yaml_path


@pytest.fixture(scope="session")
def opencood_hypes(host):
    """``opencood_hypes(path, root=None)``: OpenCOOD's own load_yaml, data folders pointed at ``root``."""
    return _load_with_opencood


def _tiny_yaml_path(name: str) -> str:
    path = os.path.join(TINY_DIR, name)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{path}: tiny hypes YAML missing (expected in hypes_yaml/tiny/; "
                                f"present: {sorted(os.listdir(TINY_DIR)) if os.path.isdir(TINY_DIR) else 'no folder'})")
    return path


def _load_with_opencood(path: str, root=None) -> dict:
    """``opencood.hypes_yaml.yaml_utils.load_yaml(path)`` (runs our yaml_parser by name), with the data
    folders pointed at ``root/train`` and ``root/test`` when ``root`` is given."""
    from opencood.hypes_yaml.yaml_utils import load_yaml

    hypes = load_yaml(path)
    if root is not None:
        hypes["root_dir"] = os.path.join(str(root), "train")
        hypes["validate_dir"] = os.path.join(str(root), "test")
        if "test_dir" in hypes:
            hypes["test_dir"] = os.path.join(str(root), "test")
    return copy.deepcopy(hypes)
