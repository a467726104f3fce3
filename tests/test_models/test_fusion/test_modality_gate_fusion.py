"""ModalityGateFusion (the lite BM2CP's modality fusion): the formula, the resize, and the gates' effect."""
import torch

from opencood_radar.models.fusion import ModalityGateFusion


def _hand(m, P, C):
    g = torch.sigmoid(m.gate(torch.cat([P, C], 1)))
    return m.proj(torch.cat([P * g[:, :1], C * g[:, 1:]], 1))


def test_formula_and_shapes():
    torch.manual_seed(0)
    m = ModalityGateFusion(4, 3, 5).eval()
    P, C = torch.randn(2, 4, 6, 8), torch.randn(2, 3, 6, 8)
    out = m(P, C)
    assert out.shape == (2, 5, 6, 8) and m.out_channels == 5
    torch.testing.assert_close(out, _hand(m, P, C))


def test_camera_map_resized_to_the_pillar_grid():
    torch.manual_seed(1)
    m = ModalityGateFusion(2, 2, 3).eval()
    P, C = torch.randn(1, 2, 8, 16), torch.randn(1, 2, 4, 8)
    up = torch.nn.functional.interpolate(C, size=(8, 16), mode="bilinear", align_corners=False)
    torch.testing.assert_close(m(P, C), _hand(m, P, up))


def test_closed_camera_gate_removes_the_camera():
    """With the camera gate driven to 0 the output no longer depends on the camera map."""
    torch.manual_seed(2)
    m = ModalityGateFusion(3, 3, 4).eval()
    with torch.no_grad():
        m.gate.weight.zero_()
        m.gate.bias.copy_(torch.tensor([20.0, -40.0]))  # pillar gate ~1, camera gate ~0
    P = torch.randn(1, 3, 5, 5)
    a, b = m(P, torch.randn(1, 3, 5, 5)), m(P, 100 * torch.randn(1, 3, 5, 5))
    torch.testing.assert_close(a, b, atol=1e-6, rtol=0)
    with torch.no_grad():
        m.gate.bias.copy_(torch.tensor([20.0, 20.0]))  # both open: the camera matters
    assert (m(P, torch.randn(1, 3, 5, 5)) - m(P, 100 * torch.randn(1, 3, 5, 5))).abs().max() > 1e-2
