"""Fixtures of the weather tests."""
import pytest

from weather_helpers import make_source


@pytest.fixture()
def source(tmp_path):
    return make_source(str(tmp_path / "src"))
