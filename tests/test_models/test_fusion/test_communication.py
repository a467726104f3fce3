"""Where2comm confidence maps, send masks and communication rate (fusion/communication.py)."""
import math

import pytest
import torch

from opencood_radar.models.fusion import Communication, confidence_map, gaussian_kernel
from opencood_radar.errors import ModelConfigError


def _logits(p):
    p = torch.as_tensor(p, dtype=torch.float32)
    return torch.log(p / (1 - p))


def test_confidence_is_max_over_anchors_of_sigmoid():
    psm = torch.stack([_logits([[0.2, 0.9]]), _logits([[0.7, 0.1]])])[None]  # (1, A=2, 1, 2)
    assert torch.allclose(confidence_map(psm), torch.tensor([[[[0.7, 0.9]]]]), atol=1e-6)


def test_mask_rate_hand_computed_and_ego_keeps_everything():
    # sample 0: ego + 2 collaborators on a 2x2 grid; sample 1: ego only
    probs = torch.tensor([[0.9, 0.1, 0.1, 0.1],   # ego (1 cell above 0.5, but the ego keeps all)
                          [0.6, 0.7, 0.2, 0.1],   # 2 cells sent
                          [0.1, 0.1, 0.1, 0.8],   # 1 cell sent
                          [0.1, 0.1, 0.1, 0.1]])  # ego of sample 1
    psm = _logits(probs).reshape(4, 1, 2, 2)
    comm = Communication(thre=0.5, gaussian_smooth=None).eval()
    masks, rate = comm(psm, torch.tensor([3, 1]))
    assert masks.shape == (4, 1, 2, 2)
    assert torch.equal(masks[0], torch.ones(1, 2, 2)) and torch.equal(masks[3], torch.ones(1, 2, 2))
    assert masks[1].flatten().tolist() == [1, 1, 0, 0] and masks[2].flatten().tolist() == [0, 0, 0, 1]
    assert rate.dim() == 0 and float(rate) == pytest.approx(3 / 8)


def test_rate_falls_as_threshold_rises():
    torch.manual_seed(0)
    psm = torch.randn(5, 2, 16, 16) * 2
    rates = []
    for thre in (0.0, 0.2, 0.5, 0.8, 0.95, 1.0):
        _, r = Communication(thre=thre, gaussian_smooth={"k_size": 5, "c_sigma": 1.0}).eval()(psm, torch.tensor([3, 2]))
        assert 0.0 <= float(r) <= 1.0
        rates.append(float(r))
    assert all(a >= b for a, b in zip(rates, rates[1:])) and rates[0] > rates[-1]
    assert rates[0] == pytest.approx(1.0) and rates[-1] == 0.0


def test_no_collaborator_gives_zero_rate():
    _, r = Communication(thre=0.0).eval()(torch.randn(2, 2, 4, 4), torch.tensor([1, 1]))
    assert float(r) == 0.0


def test_gaussian_kernel_formula():
    k = gaussian_kernel(5, 1.0)
    assert k.shape == (5, 5)
    assert float(k[2, 2]) == pytest.approx(1 / (2 * math.pi))
    assert float(k[2, 3]) == pytest.approx(math.exp(-0.5) / (2 * math.pi))


def test_training_thresholds_by_default_as_mediabrain():
    """MediaBrain's released Where2comm thresholds in training as in inference (no random top-K)."""
    torch.manual_seed(1)
    psm = torch.randn(3, 2, 8, 8)
    masks, rate = Communication(thre=0.5).train()(psm, torch.tensor([3]))
    by_hand = (psm.sigmoid().max(dim=1, keepdim=True)[0] > 0.5).float()
    assert torch.equal(masks[1:], by_hand[1:]) and torch.equal(masks[0], torch.ones_like(masks[0]))
    assert float(rate) == pytest.approx(float(by_hand[1:].sum()) / 128)
    assert Communication.from_config({"thre": 0.5}).train_random_k is False


def test_training_sends_the_same_random_top_k_per_agent():
    torch.manual_seed(1)
    comm = Communication(thre=0.5, train_random_k=True).train()  # OpenCOOD's / V2X-R's option
    psm = torch.randn(3, 2, 8, 8)
    masks, rate = comm(psm, torch.tensor([3]))
    k = masks[1].sum()
    assert masks[2].sum() == k and float(rate) == pytest.approx(float(k) / 64)
    conf = confidence_map(psm)[1].flatten()
    sent = masks[1].flatten().bool()
    if 0 < int(k) < 64:  # top-K: every sent cell is at least as confident as every unsent one
        assert float(conf[sent].min()) >= float(conf[~sent].max())


@pytest.mark.parametrize("cfg, key", [({"thre": 1.5}, "thre"), ({"thre": 0.1, "treshold": 1}, "treshold"),
                                       ({"thre": 0.1, "gaussian_smooth": {"k_size": 4, "c_sigma": 1}}, "k_size")])
def test_bad_config_names_the_key(cfg, key):
    with pytest.raises(ModelConfigError, match=key):
        Communication.from_config(cfg)
