import math

import pytest
import torch

from opencood_radar.loss.point_pillar_loss import (
    PointPillarLoss, RadarPointPillarLoss, add_sin_difference, sigmoid_focal_loss, weighted_smooth_l1,
)
from opencood_radar.errors import ModelConfigError
from opencood_radar.registry import LOSSES, create_loss


def _labels(B=2, H=4, W=5, A=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    pos = torch.zeros(B, H, W, A)
    pos[0, 1, 2, 0] = 1
    pos[0, 3, 4, 1] = 1
    pos[1, 0, 0, 1] = 1
    neg = 1 - pos
    targets = torch.randn(B, H, W, 7 * A, generator=g) * 0.5
    return {"pos_equal_one": pos, "neg_equal_one": neg, "targets": targets}


def test_registry_and_config_errors():
    loss = create_loss({"loss": {"core_method": "point_pillar_loss", "args": {"cls_weight": 1.0, "reg": 2.0}}})
    assert isinstance(loss, PointPillarLoss)
    assert LOSSES.get_core_method("radar_point_pillar_loss") is RadarPointPillarLoss
    with pytest.raises(ModelConfigError, match="regs"):
        PointPillarLoss({"cls_weight": 1.0, "regs": 2.0})
    with pytest.raises(ModelConfigError, match="reg"):
        PointPillarLoss({"cls_weight": 1.0})


def test_focal_and_smooth_l1_hand_values():
    x = torch.tensor([0.0, 2.0])
    t = torch.tensor([1.0, 0.0])
    fl = sigmoid_focal_loss(x, t, 0.25, 2.0)
    p = torch.sigmoid(torch.tensor(2.0))
    assert fl[0].item() == pytest.approx(0.25 * 0.25 * math.log(2.0), rel=1e-5)
    assert fl[1].item() == pytest.approx(0.75 * p.item() ** 2 * -math.log(1 - p.item()), rel=1e-5)
    sl = weighted_smooth_l1(torch.tensor([0.05, 1.0]), torch.tensor([0.0, 0.0]), beta=0.1)
    assert sl.tolist() == [pytest.approx(0.5 * 0.0025 / 0.1), pytest.approx(0.95)]


def test_sin_difference_is_periodic_in_yaw():
    a = torch.zeros(1, 7)
    b = torch.zeros(1, 7)
    a[0, 6] = 0.3
    b[0, 6] = 0.3 + math.pi  # flipped box: same sin(a - b) = 0
    p, t = add_sin_difference(a, b)
    assert torch.allclose(p[0, 6] - t[0, 6], torch.tensor(0.0), atol=1e-6)


def test_hand_computed_total():
    B, H, W, A = 1, 1, 2, 1
    labels = {"pos_equal_one": torch.tensor([[[[1.0], [0.0]]]]), "targets": torch.zeros(1, 1, 2, 7)}
    psm = torch.zeros(1, 1, 1, 2)
    rm = torch.zeros(1, 7, 1, 2)
    rm[0, 0, 0, 0] = 1.0  # one positive with dx error 1, negative has a big error that must not count
    rm[0, 1, 0, 1] = 5.0
    loss = PointPillarLoss({"cls_weight": 1.0, "reg": 2.0})
    total = loss({"psm": psm, "rm": rm}, labels)
    cls = 0.25 * 0.25 * math.log(2) + 0.75 * 0.25 * math.log(2)  # p = 0.5 at both anchors, 1 positive
    reg = 2.0 * (1.0 - 0.5 / 9.0)
    assert total.item() == pytest.approx(cls + reg, rel=1e-5)
    assert loss.loss_dict["reg_loss"].item() == pytest.approx(reg, rel=1e-5)


def test_shape_mismatch_errors():
    loss = PointPillarLoss({"cls_weight": 1.0, "reg": 2.0})
    lab = _labels()
    with pytest.raises(ValueError, match="pos_equal_one"):
        loss({"psm": torch.zeros(2, 2, 5, 4), "rm": torch.zeros(2, 14, 5, 4)}, lab)
    with pytest.raises(KeyError, match="rm"):
        loss({"psm": torch.zeros(2, 2, 4, 5)}, lab)


def test_loss_decreases_with_optimiser_and_logging(capsys):
    torch.manual_seed(0)
    lab = _labels()
    net = torch.nn.Conv2d(3, 2 * 8, 1)
    x = torch.randn(2, 3, 4, 5)
    loss_fn = PointPillarLoss({"cls_weight": 1.0, "reg": 2.0})
    opt = torch.optim.Adam(net.parameters(), lr=0.05)
    losses = []
    for _ in range(15):
        out = net(x)
        total = loss_fn({"psm": out[:, :2], "rm": out[:, 2:]}, lab)
        opt.zero_grad()
        total.backward()
        opt.step()
        losses.append(total.item())
    assert losses[-1] < 0.5 * losses[0]

    class Writer:
        def __init__(self):
            self.calls = []

        def add_scalar(self, *a):
            self.calls.append(a)

    class Bar:
        desc = None

        def set_description(self, d):
            self.desc = d

    w, bar = Writer(), Bar()
    loss_fn.logging(1, 2, 10, writer=w, pbar=bar)
    assert "Loss" in bar.desc and [c[0] for c in w.calls] == ["Regression_loss", "Confidence_loss"]
    assert w.calls[0][2] == 12
    loss_fn.logging(0, 0, 1)
    assert "Conf Loss" in capsys.readouterr().out
