"""Scope's multi-scale cross-agent stage (official ``scope_modules/scope_attn.py``: ``SCOPE`` with
``agg_operator.mode: Deform`` and its ``Communication``): confidence-selected messages, warping onto the ego
grid, one :class:`~.deformable.ConfidenceAwareCrossAgent` per backbone level, the backbone's deblocks.

The messages are Where2comm's (the smoothed single-agent confidence above ``communication.thre``; the ego
keeps its whole map), masked at level 0; the higher levels are computed from the masked level 0, as in the
official code. The smoothed confidences (unmasked, as the official ``deform_map``) travel with the features and
choose the queries of every level.
"""
from __future__ import annotations

from typing import List, Optional, Sequence

import torch
import torch.nn as nn
import torch.nn.functional as F

from opencood_radar.errors import ModelConfigError
from ..fusion.communication import confidence_map
from ..fusion.fusers import agent_slots
from ..fusion.warping import is_identity, normalize_pairwise_tfm, warp_affine
from ..fusion.where2comm_fusion import MESSAGE_RATE_HZ, communication_volume, resize_mask
from opencood_radar.config.model_args import check_args
from .adaptive_fusion import smoothing_kernel
from .deformable import ConfidenceAwareCrossAgent

COMMUNICATION_KEYS = ["thre", "gaussian_smooth"]


def smoothed_confidence(psm_single: torch.Tensor, kernel: Optional[torch.Tensor]) -> torch.Tensor:
    """Scope / Where2comm communication: ``G * max_a sigmoid(psm)`` (N, 1, H, W), G the fixed Gaussian."""
    conf = confidence_map(psm_single)
    if kernel is not None:
        conf = F.conv2d(conf, kernel.to(conf.dtype), padding=kernel.shape[-1] // 2)
    return conf


class ScopeCollaboration(nn.Module):
    """Args: ``level_channels`` (the backbone's ``num_filters``), ``max_cav`` (agent slots of the deformable
    attention), ``communication`` ``{thre, gaussian_smooth: {k_size, c_sigma}}`` or None (every cell sent),
    ``cross_agent`` (:meth:`ConfidenceAwareCrossAgent.from_config` keys), ``voxel_size``, ``bev_origin``
    (x_min, y_min) of the grid, ``bytes_per_value`` of the volume count."""

    def __init__(self, level_channels: Sequence[int], max_cav: int, communication: Optional[dict],
                 cross_agent: Optional[dict], voxel_size, bev_origin, bytes_per_value: int = 4,
                 where: str = "model.args.fusion_args"):
        super().__init__()
        self.max_cav = int(max_cav)
        self.fusers = nn.ModuleList([ConfidenceAwareCrossAgent.from_config(cross_agent, c, self.max_cav,
                                                                           f"{where}.cross_agent")
                                     for c in level_channels])
        self.thre = None
        kernel = None
        if communication is not None:
            c = check_args(communication, f"{where}.communication", COMMUNICATION_KEYS, ["thre"])
            self.comm_threshold = c["thre"]
            kernel = smoothing_kernel(c.get("gaussian_smooth"), f"{where}.communication")
        self.register_buffer("kernel", kernel, persistent=False)
        if isinstance(bytes_per_value, bool) or not isinstance(bytes_per_value, int) or bytes_per_value < 1:
            raise ModelConfigError(f"{where}.bytes_per_value: expected a positive integer (4 = fp32), got {bytes_per_value!r}")
        self.bytes_per_value = int(bytes_per_value)
        self.voxel_size = [float(v) for v in voxel_size]
        self.bev_origin = (float(bev_origin[0]), float(bev_origin[1]))
        self.message_modality = "lidar"

    @property
    def comm_threshold(self) -> Optional[float]:
        """The confidence threshold of the messages (None: every cell is sent); settable at run time."""
        return self.thre

    @comm_threshold.setter
    def comm_threshold(self, value) -> None:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0.0 <= float(value) <= 1.0:
            raise ModelConfigError(f"model.args.fusion_args.communication.thre: expected a number in [0, 1], got {value!r}")
        self.thre = float(value)

    def _affine(self, pairwise_t_matrix: torch.Tensor, lens: List[int], H: int, W: int) -> Optional[torch.Tensor]:
        """(N, 2, 3) ego grid -> agent grid (row ``[b, 0, j]``) for an H x W map at voxel resolution (the same
        normalised matrices serve every level of the same extent); None for identity transforms."""
        if is_identity(pairwise_t_matrix):
            return None
        centre = (self.bev_origin[0] + W * self.voxel_size[0] / 2.0, self.bev_origin[1] + H * self.voxel_size[1] / 2.0)
        norm = normalize_pairwise_tfm(pairwise_t_matrix, H, W, self.voxel_size, 1.0, centre)
        b_idx, slot = agent_slots(lens)
        dev = norm.device
        return norm[torch.as_tensor(b_idx, device=dev), 0, torch.as_tensor(slot, device=dev)]

    def _slots(self, x: torch.Tensor, lens: List[int]) -> torch.Tensor:
        """(N, ...) agents -> (B, max_cav, ...) zero-padded slots (slot 0 = each sample's ego)."""
        B, L = len(lens), self.max_cav
        b_idx, slot = agent_slots(lens)
        flat = torch.as_tensor([b * L + s for b, s in zip(b_idx, slot)], dtype=torch.long, device=x.device)
        pad = x.new_zeros((B * L,) + tuple(x.shape[1:])).index_copy(0, flat, x)
        return pad.view(B, L, *x.shape[1:])

    def forward(self, S: torch.Tensor, psm_single: torch.Tensor, lens: List[int], pairwise_t_matrix: torch.Tensor,
                backbone: nn.Module, valid_hw) -> dict:
        """Reads ``S`` (N, C0, H0, W0) every agent's scattered pillar map (padded grid, its own frame),
        ``psm_single`` (N, A, h, w) single-agent logits at level-0 resolution (padded), ``lens`` agents per
        sample, ``pairwise_t_matrix`` (B, L, L, 4, 4), ``backbone`` (its ``blocks`` and deblocks), ``valid_hw``
        the real (unpadded) (h, w) of psm. Writes ``{fused (B, C', h, w) the deblocked concatenation,
        comm_rate 0-dim, comm_volume, send_mask (N, 1, h, w)}``."""
        if max(lens) > self.max_cav:
            raise ValueError(f"record_len {lens}: a sample has more agents than model.args.max_cav {self.max_cav}")
        N = S.shape[0]
        conf = smoothed_confidence(psm_single, self.kernel)
        h, w = conf.shape[-2:]
        vh, vw = int(valid_hw[0]), int(valid_hw[1])
        valid = torch.zeros((1, 1, h, w), dtype=conf.dtype, device=conf.device)
        valid[..., :vh, :vw] = 1.0
        ego = torch.as_tensor([sum(lens[:b]) for b in range(len(lens))], dtype=torch.long, device=conf.device)
        send = valid.expand(N, 1, h, w) if self.thre is None else (conf > self.thre).to(conf.dtype) * valid
        cells = send.sum(dim=(1, 2, 3)).index_fill(0, ego, 0.0)
        n_collab = sum(max(n - 1, 0) for n in lens)
        rate = cells.sum() / float(n_collab * vh * vw) if n_collab else conf.new_zeros(())
        send = send.index_fill(0, ego, 1.0).detach()
        affine = self._affine(pairwise_t_matrix, lens, S.shape[-2], S.shape[-1])
        present = torch.as_tensor([[s < n for s in range(self.max_cav)] for n in lens], device=S.device)
        levels, x, c0 = [], S, None
        for i, block in enumerate(backbone.blocks):
            x = block(x)
            if i == 0:
                x = x * resize_mask(send, x.shape[-2:]).to(x.dtype)
                c0 = int(x.shape[1])
            xw = x if affine is None else warp_affine(x, affine, tuple(x.shape[-2:]))
            ci = F.interpolate(conf, size=tuple(x.shape[-2:]), mode="nearest") if tuple(x.shape[-2:]) != (h, w) else conf
            ci = ci if affine is None else warp_affine(ci, affine, tuple(x.shape[-2:]))
            levels.append(self.fusers[i](self._slots(xw, lens), present, self._slots(ci.detach(), lens), lens))
        fused = backbone.upsample_and_concat(levels)
        vol = communication_volume(cells, c0, self.bytes_per_value, lens)
        vol.update({"sent_cells": cells, "channels": c0, "bytes_per_value": self.bytes_per_value,
                    "modality": self.message_modality, "rate_hz": MESSAGE_RATE_HZ})
        return {"fused": fused, "comm_rate": rate.detach(), "comm_volume": vol, "send_mask": send}
