"""The test tree must not shadow importable packages.

pytest's default ``prepend`` import mode puts ``tests/`` (and each test folder) on ``sys.path``; a test folder
named like an installed package (``tests/truckscenes`` vs truckscenes-devkit's ``truckscenes``) then becomes an
importable namespace package and an ``importorskip`` of the real package succeeds without it.
"""
from __future__ import annotations

import importlib.metadata
import importlib.util
import os
import sys

TESTS = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _test_names():
    """Every folder name and helper/test module name under tests/ (what prepend mode can make importable)."""
    names = set()
    for root, dirs, files in os.walk(TESTS):
        dirs[:] = [d for d in dirs if d != "__pycache__" and not d.startswith(".")]
        names.update(dirs)
        names.update(f[:-3] for f in files if f.endswith(".py") and f != "conftest.py")
    return names


def _outside_tests_spec(name):
    """find_spec(name) with every tests/ entry removed from sys.path; None when nothing outside tests/ has it."""
    saved = list(sys.path)
    cached = sys.modules.pop(name, None)
    try:
        sys.path[:] = [p for p in saved if not os.path.abspath(p or os.getcwd()).startswith(TESTS)]
        return importlib.util.find_spec(name)
    finally:
        sys.path[:] = saved
        if cached is not None:
            sys.modules[name] = cached


def test_no_test_name_shadows_an_installed_distribution():
    installed = set(importlib.metadata.packages_distributions())
    clash = sorted(_test_names() & installed)
    assert not clash, f"test folders/modules named like installed top-level packages: {clash}"


def test_no_test_name_is_importable_from_outside_tests():
    clash = sorted(n for n in _test_names() if _outside_tests_spec(n) is not None)
    assert not clash, f"test folders/modules that shadow importable modules: {clash}"


def test_known_optional_packages_are_not_test_names():
    # the optional packages this project skips on: their import names must never be test folder names
    optional = {"truckscenes", "pyquaternion", "spconv", "opencood", "cumm", "open3d"}
    assert not (_test_names() & optional)
