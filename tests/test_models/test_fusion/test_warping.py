"""Warping of BEV maps with the 4x4 pairwise matrices (fusion/warping.py)."""

import pytest
import torch

from opencood_radar.models.fusion import is_identity, normalize_pairwise_tfm, warp_affine
from opencood_radar.testing.synthetic_batch import pose_matrix

VOXEL = [1.0, 1.0, 4.0]


def _hot(H, W, x_m, y_m, x_min, y_min, res=1.0):
    m = torch.zeros(1, 1, H, W)
    m[0, 0, int((y_m - y_min) // res), int((x_m - x_min) // res)] = 1.0
    return m


def _warp_to_ego(src, T_ego_to_src, H, W, center, ds=1.0):
    M = normalize_pairwise_tfm(T_ego_to_src[None], H, W, VOXEL, ds, center)
    return warp_affine(src, M, (H, W))


def test_identity_is_exact():
    # exact up to fp32 rounding of the sampling coordinates (1e-7 of a cell x the value gradient)
    src = torch.randn(2, 3, 8, 16, generator=torch.Generator().manual_seed(0))
    M = normalize_pairwise_tfm(torch.eye(4).repeat(2, 1, 1), 8, 16, VOXEL, 1.0)
    assert torch.allclose(warp_affine(src, M, (8, 16)), src, atol=1e-5)
    half = warp_affine(src.half(), M, (8, 16))  # fp16 features: the grid stays fp32, result cast back
    assert half.dtype == torch.float16 and torch.allclose(half.float(), src.half().float(), atol=1e-3)
    assert is_identity(torch.eye(4).repeat(1, 2, 2, 1, 1))
    assert not is_identity(pose_matrix(1.0, 0, 0)[None])


@pytest.mark.parametrize("center", [(0.0, 0.0), (3.0, -2.0)])
def test_translation_and_rotation_land_on_the_right_cell(center):
    H, W = 8, 16  # non-square: exercises the H/W terms
    x_min, y_min = center[0] - W / 2, center[1] - H / 2
    # CAV j is rotated by +90 deg w.r.t. the ego; p_ego = T_j_to_ego p_j. A cell centre of j's grid is
    # chosen to land on another cell centre inside the ego grid.
    p_j = torch.tensor([center[0] + 1.5, center[1] - 0.5, 0.0, 1.0])
    want = torch.tensor([center[0] - 2.5, center[1] + 1.5])
    R = pose_matrix(0.0, 0.0, 90.0)
    t = want - (R @ p_j)[:2]
    T_j_to_ego = pose_matrix(float(t[0]), float(t[1]), 90.0)
    T_ego_to_j = torch.linalg.inv(T_j_to_ego)
    p_e = T_j_to_ego @ p_j
    assert torch.allclose(p_e[:2], want, atol=1e-5)
    src = _hot(H, W, float(p_j[0]), float(p_j[1]), x_min, y_min)
    out = _warp_to_ego(src, T_ego_to_j, H, W, center)
    iy, ix = divmod(int(out[0, 0].argmax()), W)
    assert (ix, iy) == (int((float(p_e[0]) - x_min) // 1), int((float(p_e[1]) - y_min) // 1))
    assert float(out.max()) == pytest.approx(1.0, abs=1e-5)


def test_one_normalised_matrix_serves_every_resolution():
    """The normalised matrix depends on the metric extent only: a half-resolution map warps consistently."""
    T = pose_matrix(4.0, 0.0, 0.0)
    Mf = normalize_pairwise_tfm(T[None], 8, 16, VOXEL, 1.0)
    Mh = normalize_pairwise_tfm(T[None], 4, 8, VOXEL, 2.0)
    assert torch.allclose(Mf, Mh)


def test_bad_matrix_shape():
    with pytest.raises(ValueError, match="4, 4"):
        normalize_pairwise_tfm(torch.eye(3)[None], 8, 8, VOXEL, 1.0)
