"""Shared pytest fixtures.

``tiny_opv2v``: root folder of a tiny synthetic OPV2V-R dataset written once per test session by
:func:`opencood_radar.sim.generate`: splits ``train`` and ``test``, each 1 scenario x 4 frames x 2 CAVs,
sparse traffic, images TINY_IMAGE_SIZE (width, height), seed 0. Treat it as read-only (copy it if a test
must modify files).
"""
from __future__ import annotations

import os

import pytest


def pytest_configure(config):
    """Under pytest-xdist (``make test`` runs one worker per core, at most 4) each worker uses one torch thread:
    several workers with a thread per core each would oversubscribe the CPU and make every test slower."""
    if os.environ.get("PYTEST_XDIST_WORKER"):
        import torch

        torch.set_num_threads(1)

TINY_SPLITS = ("train", "test")
TINY_FRAMES = 4
TINY_CAVS = 2
TINY_IMAGE_SIZE = (96, 64)  # width, height
TINY_SEED = 0


def tiny_generate_kwargs(split: str) -> dict:
    """The exact arguments ``tiny_opv2v`` passes to ``generate`` for ``split`` (for regenerating it)."""
    return dict(split=split, scenarios=1, frames=TINY_FRAMES, cavs=TINY_CAVS, density="sparse",
                seed=TINY_SEED, image_size=TINY_IMAGE_SIZE, cameras=True, progress=False)


@pytest.fixture(scope="session")
def tiny_opv2v(tmp_path_factory):
    """Root of the tiny OPV2V-R dataset (``<root>/train/scene_0000/<cav_id>/000000.pcd`` ...)."""
    from opencood_radar.sim import generate

    root = tmp_path_factory.mktemp("tiny_opv2v")
    for split in TINY_SPLITS:
        generate(root, **tiny_generate_kwargs(split))
    return root


@pytest.fixture(scope="session")
def tiny_opv2v_spec():
    """``{split: generate-kwargs}`` that ``tiny_opv2v`` was written with."""
    return {split: tiny_generate_kwargs(split) for split in TINY_SPLITS}
