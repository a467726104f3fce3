"""Fixtures of the data tests: a hand-written frame folder (data_synth.py)."""
from __future__ import annotations

import os
import sys

import pytest

sys.path.insert(0, os.path.dirname(__file__))
from data_synth import write_synthetic_split  # noqa: E402


@pytest.fixture(scope="session")
def synth_root(tmp_path_factory):
    """Split folder written by :func:`data_synth.write_synthetic_split` (4 frames, 3 CAVs); read-only."""
    root = tmp_path_factory.mktemp("synth_opv2v")
    return write_synthetic_split(root, "train", frames=4, n_cavs=3)
