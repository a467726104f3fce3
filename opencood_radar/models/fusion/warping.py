"""Warping of BEV feature maps between CAV frames with the dataset's 4x4 pairwise matrices.

Where2comm convention: ``pairwise_t_matrix[b, i, j]`` takes CAV i's LiDAR frame to CAV j's
(docs/design.md).  To resample CAV j's map onto the ego's grid, every output (ego) cell centre p_e is
mapped to p_j = T_{0->j} p_e and CAV j's map is sampled there, so the ego row ``[b, 0, j]`` is used.
"""
from __future__ import annotations

from typing import Sequence, Tuple

import torch
import torch.nn.functional as F


def normalize_pairwise_tfm(
    pairwise_t_matrix: torch.Tensor,
    H: int,
    W: int,
    voxel_size: Sequence[float],
    downsample_rate: float,
    bev_center: Sequence[float] = (0.0, 0.0),
) -> torch.Tensor:
    """Turn metric 4x4 frame transforms into the 2x3 matrices of ``F.affine_grid``.

    Reads: ``pairwise_t_matrix`` (..., 4, 4) metric (metres) rigid transforms, a feature grid of
    ``H`` rows (y) x ``W`` columns (x) whose cells are ``voxel_size[:2] * downsample_rate`` metres,
    centred at ``bev_center`` = (x, y) metres in the CAV's LiDAR frame.
    Returns (..., 2, 3): ``affine_grid`` normalised coordinates (u = x / half-width, v = y / half-height,
    relative to the grid centre, ``align_corners=False``), the same for every resolution of the same
    metric extent (so one normalised matrix serves every backbone level).
    """
    if pairwise_t_matrix.shape[-2:] != (4, 4):
        raise ValueError(f"pairwise_t_matrix: expected (..., 4, 4), got {tuple(pairwise_t_matrix.shape)}")
    sx = W * float(voxel_size[0]) * float(downsample_rate) / 2.0  # half extent along x, metres
    sy = H * float(voxel_size[1]) * float(downsample_rate) / 2.0
    cx, cy = float(bev_center[0]), float(bev_center[1])
    T = pairwise_t_matrix.to(torch.float32)
    r00, r01, t0 = T[..., 0, 0], T[..., 0, 1], T[..., 0, 3]
    r10, r11, t1 = T[..., 1, 0], T[..., 1, 1], T[..., 1, 3]
    out = torch.empty(T.shape[:-2] + (2, 3), dtype=T.dtype, device=T.device)
    out[..., 0, 0] = r00
    out[..., 0, 1] = r01 * sy / sx
    out[..., 0, 2] = (r00 * cx + r01 * cy + t0 - cx) / sx
    out[..., 1, 0] = r10 * sx / sy
    out[..., 1, 1] = r11
    out[..., 1, 2] = (r10 * cx + r11 * cy + t1 - cy) / sy
    return out


def warp_affine(src: torch.Tensor, M: torch.Tensor, dsize: Tuple[int, int], mode: str = "bilinear") -> torch.Tensor:
    """Resample ``src`` (L, C, Hs, Ws) onto an (H, W) = ``dsize`` grid with ``M`` (L, 2, 3).

    ``M`` maps normalised output coordinates to normalised input coordinates (``F.affine_grid``
    semantics, ``align_corners=False``); cells that fall outside the source are zero. The sampling grid is
    built and used in fp32 whatever the feature dtype (an fp16 grid is off by up to a third of a cell on a
    700-cell axis); the result is cast back to ``src``'s dtype. ``mode``: ``bilinear`` or ``nearest``.
    """
    L, C = src.shape[:2]
    H, W = int(dsize[0]), int(dsize[1])
    grid = F.affine_grid(M.to(torch.float32), [L, C, H, W], align_corners=False)
    out = F.grid_sample(src.to(torch.float32), grid, mode=mode, padding_mode="zeros", align_corners=False)
    return out.to(src.dtype)


def is_identity(pairwise_t_matrix: torch.Tensor, atol: float = 1e-6) -> bool:
    """True when every 4x4 matrix is the identity (``proj_first``: features already in the ego frame)."""
    eye = torch.eye(4, dtype=pairwise_t_matrix.dtype, device=pairwise_t_matrix.device)
    return bool(torch.allclose(pairwise_t_matrix, eye.expand_as(pairwise_t_matrix), atol=atol))
