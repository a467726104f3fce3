"""BM2CP's voxel-level multi-modal fusion with modality masks and the adaptive communication threshold map.

Per voxel of the shared (C, Z, Y, X) grid, with ``pc`` the point-cloud (LiDAR or radar pillar) voxels and
``img`` the lifted camera voxels, and the modality masks ``m_pc = [pc != 0]``, ``m_img = [img != 0]`` (any
channel):

* both modalities: ``multifuse([ReLU(multigate(pc)) * img, pc])`` (1x1x1 convolutions);
* point cloud only: ``pc``;
* camera only: ``img * m_att``, where ``m_att`` is a binary per-channel mask from the camera-to-point-cloud
  cross-attention :class:`ImgModalFusion` (each sample's ego keeps all its camera voxels);
* neither: 0.

The communication threshold map is BM2CP's released one (``point_pillar_bm2cp.py``, ``MultiModalFusion``):
0 where both modalities saw the voxel and 0.5 elsewhere, minimum over Z (:func:`fixed_threshold_map`).
``learned_threshold: true`` (off by default; not in the released code) averages it with a learned map
``sigmoid(adapt_conv(fused))`` (:func:`adaptive_threshold_map`, one 3x3 conv of ``C*Z*9+1`` parameters).
"""
from __future__ import annotations

import math
from typing import Sequence

import torch
import torch.nn as nn
import torch.nn.functional as F

from opencood_radar.errors import ModelConfigError

MASK_GRAD_MODES = ("none", "straight_through")


def channel_cross_attention(query: torch.Tensor, key: torch.Tensor, value: torch.Tensor, dim: int) -> torch.Tensor:
    """BM2CP's voxel cross-attention ``softmax(Q K^T / sqrt(dim)) V`` over the channel axis.

    Reads query, key, value (N, C, V) (C channels, V voxels; Q = point-cloud voxels, K = V = camera voxels);
    the (N, C, C) channel affinity sums over all voxels. Computed in fp32 (the scores reach ~V * |x|^2).
    Returns (N, C, V).
    """
    q, k, v = query.float(), key.float(), value.float()
    score = torch.bmm(q, k.transpose(1, 2)) / math.sqrt(float(dim))
    return torch.bmm(torch.softmax(score, dim=-1), v)


def fixed_threshold_map(both: torch.Tensor) -> torch.Tensor:
    """BM2CP's released threshold map: 0.5 * (1 - [both modalities present]) per voxel, minimum over Z.

    Reads both (N, 1, Z, Y, X) in {0, 1}; returns (N, 1, Y, X) in {0, 0.5}: 0 where some height slice holds
    both modalities (every confident cell is sent), 0.5 elsewhere."""
    return (0.5 * (1 - both)).amin(dim=2)


def adaptive_threshold_map(static_thres: torch.Tensor, learned: torch.Tensor) -> torch.Tensor:
    """BM2CP's communication threshold: ``0.5 * sigmoid(adapt_conv(F)) + 0.5 * T_static`` (both (N, 1, Y, X))."""
    return 0.5 * learned + 0.5 * static_thres


def pointwise_conv3d(conv: nn.Conv3d, x: torch.Tensor) -> torch.Tensor:
    """A 1x1x1 ``nn.Conv3d`` applied as the equivalent 1x1 2D convolution on (N, C, Z*Y, X) (same parameters and
    result; CPU 3D convolutions are several times slower)."""
    N, C, Z, Y, X = x.shape
    w = conv.weight.view(conv.out_channels, C, 1, 1)
    return F.conv2d(x.reshape(N, C, Z * Y, X), w, conv.bias).view(N, conv.out_channels, Z, Y, X)


def modality_masks(pc: torch.Tensor, img: torch.Tensor):
    """Occupancy masks (N, 1, Z, Y, X) in {0, 1}: a voxel holds a modality when any channel is non-zero."""
    return (pc != 0).any(dim=1, keepdim=True).to(pc.dtype), (img != 0).any(dim=1, keepdim=True).to(img.dtype)


def ego_rows(record_len: Sequence[int], n: int, device) -> torch.Tensor:
    """(n,) bool: True at the first CAV (the ego) of every sample (``record_len`` a list of ints; built on the
    host and copied once, no device read)."""
    lens = [int(v) for v in record_len]
    if sum(lens) != n:
        raise ValueError(f"record_len sums to {sum(lens)} but the features hold {n} CAVs")
    flags = [False] * n
    start = 0
    for length in lens:
        if length > 0:
            flags[start] = True
        start += length
    return torch.tensor(flags, dtype=torch.bool, device="cpu").to(device, non_blocking=True)


class ImgModalFusion(nn.Module):
    """Binary per-channel keep-mask for camera-only voxels: ``[sigmoid(proj(CrossAtt(pc, img, img))) > threshold]``.

    ``mask_grad``: ``none`` (default) is the released code's hard threshold (``proj`` then gets no gradient
    from the detection loss); ``straight_through`` (our option) passes the sigmoid's gradient through the
    binarisation so ``proj`` learns.
    """

    def __init__(self, dim: int, threshold: float = 0.5, mask_grad: str = "none"):
        super().__init__()
        if mask_grad not in MASK_GRAD_MODES:
            raise ModelConfigError(f"model.args.modality_fusion.mask_grad: expected one of {MASK_GRAD_MODES}, got {mask_grad!r}")
        if not 0.0 <= float(threshold) <= 1.0:
            raise ModelConfigError(f"model.args.modality_fusion.img_mask_threshold: expected in [0, 1], got {threshold!r}")
        self.dim = int(dim)
        self.proj = nn.Linear(self.dim, self.dim)
        self.threshold = float(threshold)
        self.mask_grad = mask_grad

    def forward(self, img_voxel: torch.Tensor, pc_voxel: torch.Tensor, record_len) -> torch.Tensor:
        """Reads img_voxel, pc_voxel (N, C, Z, Y, X), record_len (B,); writes the mask (N, C, Z, Y, X) in {0, 1}
        (all ones for every sample's ego)."""
        N, C = pc_voxel.shape[:2]
        ctx = channel_cross_attention(pc_voxel.reshape(N, C, -1), img_voxel.reshape(N, C, -1),
                                      img_voxel.reshape(N, C, -1), self.dim)  # (N, C, V)
        soft = torch.sigmoid(self.proj(ctx.transpose(1, 2).to(self.proj.weight.dtype))).transpose(1, 2)
        hard = (soft > self.threshold).to(soft.dtype)
        mask = hard + (soft - soft.detach()) if self.mask_grad == "straight_through" else hard
        ego = ego_rows(record_len, N, mask.device).view(N, 1, 1)
        mask = torch.where(ego, torch.ones_like(mask), mask)
        return mask.reshape(img_voxel.shape).to(img_voxel.dtype)


class MultiModalFusion(nn.Module):
    """Voxel-level point-cloud x camera fusion (see the module docstring).

    Args:
        dim: C, channels of both voxel grids (``bev_dim`` = ``point_pillar_scatter.num_features``).
        nz: Z, height slices of the shared voxel grid.
        img_mask_threshold, mask_grad: of :class:`ImgModalFusion`.
        learned_threshold: add the learned ``adapt_conv`` map to the released fixed threshold map (off by
            default: the released code has no such conv).
    """

    def __init__(self, dim: int, nz: int, img_mask_threshold: float = 0.5, mask_grad: str = "none",
                 learned_threshold: bool = False):
        super().__init__()
        if not isinstance(learned_threshold, bool):
            raise ModelConfigError(f"model.args.modality_fusion.learned_threshold: expected true or false, "
                                   f"got {learned_threshold!r}")
        self.dim, self.nz = int(dim), int(nz)
        self.img_fusion = ImgModalFusion(self.dim, img_mask_threshold, mask_grad)
        self.multigate = nn.Conv3d(self.dim, self.dim, 1)
        self.act = nn.ReLU(inplace=False)
        self.multifuse = nn.Conv3d(2 * self.dim, self.dim, 1)
        self.learned_threshold = learned_threshold
        self.adapt_conv = nn.Conv2d(self.dim * self.nz, 1, 3, padding=1) if learned_threshold else None
        self.out_channels = self.dim * self.nz

    def forward(self, img_voxel: torch.Tensor, pc_voxel: torch.Tensor, record_len) -> dict:
        """Reads img_voxel, pc_voxel (N, C, Z, Y, X) in each CAV's LiDAR frame, record_len (B,).

        Writes ``{fused: (N, C * Z, Y, X)`` BEV map (channel ``c * Z + z``, the pillar scatter's layout),
        ``thres_map: (N, 1, Y, X)`` communication threshold in [0, 1], ``modality_mask: (N, 1, Y, X)`` 1 both,
        2 point cloud only, 3 camera only, 4 none (minimum over Z), ``each_mask: (2, N, 1, Y, X)`` point-cloud
        and camera occupancy (maximum over Z)}``.
        """
        if pc_voxel.shape != img_voxel.shape or pc_voxel.dim() != 5 or pc_voxel.shape[1] != self.dim \
                or pc_voxel.shape[2] != self.nz:
            raise ValueError(f"MultiModalFusion: expected pc and img voxels (N, {self.dim}, {self.nz}, Y, X) of one shape, "
                             f"got {tuple(pc_voxel.shape)} and {tuple(img_voxel.shape)}")
        N, C, Z, Y, X = pc_voxel.shape
        img_voxel = img_voxel.to(pc_voxel.dtype)
        m_pc, m_img = modality_masks(pc_voxel, img_voxel)
        both = m_pc * m_img
        gate = self.act(pointwise_conv3d(self.multigate, pc_voxel))
        fused = both * pointwise_conv3d(self.multifuse, torch.cat([gate * img_voxel, pc_voxel], dim=1))
        fused = fused + pc_voxel * m_pc * (1 - m_img)
        cam_only = (1 - m_pc) * m_img
        fused = fused + img_voxel * self.img_fusion(img_voxel, pc_voxel, record_len) * cam_only
        thres = fixed_threshold_map(both)  # 0 where both saw the voxel, else 0.5; min over Z
        code = (both + m_pc * (1 - m_img) * 2 + cam_only * 3 + (1 - m_pc) * (1 - m_img) * 4).amin(dim=2)
        bev = fused.reshape(N, C * Z, Y, X)
        if self.adapt_conv is not None:  # our option: not in the released code
            thres = adaptive_threshold_map(thres, torch.sigmoid(self.adapt_conv(bev)))
        return {"fused": bev, "thres_map": thres, "modality_mask": code,
                "each_mask": torch.stack([m_pc.amax(dim=2), m_img.amax(dim=2)])}
