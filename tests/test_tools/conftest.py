"""Fixtures of the tools tests; the toy dataset / model / loss live in ``toy_grid.py`` (a uniquely named module:
several test folders have a conftest.py, so ``from conftest import ...`` would pick whichever was imported last)."""
import pytest

from toy_grid import toy_hypes, write_toy_split  # noqa: F401  (also registers the toy dataset, model and loss)


@pytest.fixture(scope="session")
def toy_data(tmp_path_factory):
    root = tmp_path_factory.mktemp("toy_data")
    write_toy_split(root / "train", [("s0", "sparse"), ("s1", "dense")], frames=24, seed=0)
    write_toy_split(root / "validate", [("v0", None)], frames=4, seed=1)
    write_toy_split(root / "test", [("t0", "sparse"), ("t1", "dense"), ("t2", "dense")], frames=5, seed=2)
    return str(root)


@pytest.fixture(scope="session")
def toy_run(toy_data, tmp_path_factory):
    """(hypes, run folder) of a toy model trained 6 epochs (shared by the inference tests)."""
    from opencood_radar import training

    hypes = toy_hypes(toy_data, epochs=6)
    run = training.train(hypes, logs_dir=str(tmp_path_factory.mktemp("toy_runs")), device="cpu", progress=False,
                   log=lambda *_: None)
    return hypes, run
