import pytest
import torch

from opencood_radar.models.heads import AnchorHead
from opencood_radar.errors import ModelConfigError


def test_anchor_head_shapes():
    head = AnchorHead(12, 2)
    psm, rm = head(torch.randn(3, 12, 5, 7))
    assert psm.shape == (3, 2, 5, 7) and rm.shape == (3, 14, 5, 7)
    with pytest.raises(ModelConfigError):
        AnchorHead(12, 0)
