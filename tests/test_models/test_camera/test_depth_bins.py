"""LID / UD depth discretisation (camera/depth_bins.py)."""
import pytest
import torch

from opencood_radar.models.camera import depth_bin_edges, depth_to_bin
from opencood_radar.errors import ModelConfigError


def test_lid_edges_span_range_with_linearly_growing_widths():
    e = depth_bin_edges(2.0, 50.0, 48, "LID")
    assert e.shape == (49,) and float(e[0]) == pytest.approx(2.0) and float(e[-1]) == pytest.approx(50.0, abs=1e-4)
    w = e[1:] - e[:-1]
    assert torch.allclose(w[1:] - w[:-1], torch.full((47,), float(w[1] - w[0])), atol=1e-4)
    assert float(w[0]) == pytest.approx(2 * 48 / (48 * 49), rel=1e-4)


@pytest.mark.parametrize("mode", ["LID", "UD"])
def test_bin_of_bin_centres_is_their_index(mode):
    e = depth_bin_edges(2.0, 50.0, 48, mode)
    centres = 0.5 * (e[1:] + e[:-1])
    assert torch.equal(depth_to_bin(centres, 2.0, 50.0, 48, mode), torch.arange(48))


def test_no_depth_and_out_of_range_are_minus_one():
    idx = depth_to_bin(torch.tensor([0.0, 1.0, 50.0, 80.0, 2.0]), 2.0, 50.0, 48, "LID")
    assert idx.tolist() == [-1, -1, -1, -1, 0]


def test_bad_mode_or_range():
    with pytest.raises(ModelConfigError, match="mode"):
        depth_bin_edges(2.0, 50.0, 48, "SID")
    with pytest.raises(ModelConfigError, match="ddiscr"):
        depth_bin_edges(50.0, 2.0, 48, "LID")
