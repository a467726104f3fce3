"""BM2CP's communication: a cell is sent when its confidence exceeds the adaptive threshold map of that cell."""
from __future__ import annotations

from typing import Optional, Sequence, Tuple

import torch
import torch.nn as nn
import torch.nn.functional as F

from opencood_radar.errors import ModelConfigError
from ..fusion.communication import confidence_map
from ..fusion.fusers import as_lengths
from .modality_fusion import ego_rows

THRESHOLD_GRAD_MODES = ("none", "straight_through")


def adaptive_send_mask(confidence: torch.Tensor, thres_map: torch.Tensor) -> torch.Tensor:
    """BM2CP's selection ``1[c > T]`` per cell: confidence (N, 1, H, W), threshold map (N, 1, H, W) -> {0, 1}."""
    return (confidence > thres_map).to(confidence.dtype)


class AdaptiveCommunication(nn.Module):
    """Send masks from single-agent confidences and a per-cell threshold map (no parameters).

    Unlike Where2comm (one fixed threshold, random top-K while training), BM2CP compares the confidence
    ``max_a sigmoid(psm_single)`` with the threshold map from the modality fusion (bilinearly resized to the
    confidence grid) in training and inference alike; every sample's ego keeps its full map.

    ``threshold_grad``: ``none`` (official): the binary mask carries no gradient, so the learned part of the
    threshold map (``adapt_conv``) is never trained by the detection loss; ``straight_through``: the mask's
    backward is that of ``c - T`` (forward unchanged), so the threshold map and the confidence learn from
    what the collaborators' masked features contribute.
    """

    def __init__(self, threshold_grad: str = "none"):
        super().__init__()
        if threshold_grad not in THRESHOLD_GRAD_MODES:
            raise ModelConfigError(f"collaborative_fusion.communication.threshold_grad: expected one of "
                                   f"{THRESHOLD_GRAD_MODES}, got {threshold_grad!r}")
        self.threshold_grad = threshold_grad

    def forward(self, psm_single: torch.Tensor, thres_map: torch.Tensor, record_len,
                valid_hw: Optional[Sequence[int]] = None) -> Tuple[torch.Tensor, torch.Tensor]:
        """Reads psm_single (N, A, H, W) logits, thres_map (N, 1, h, w) in [0, 1] (any resolution covering the
        same extent), record_len (B,), valid_hw: the real (unpadded) top-left (h', w') of the H x W grid.

        Returns ``(masks (N, 1, H, W) in {0, 1}, comm_rate 0-dim)``: comm_rate = sent non-ego cells / all
        non-ego cells inside ``valid_hw`` (0 without collaborators), detached; the masks are detached unless
        ``threshold_grad`` is ``straight_through``.
        """
        conf = confidence_map(psm_single)
        H, W = conf.shape[-2:]
        thr = thres_map.to(conf.dtype)
        if tuple(thr.shape[-2:]) != (H, W):
            thr = F.interpolate(thr, size=(H, W), mode="bilinear", align_corners=False)
        m = adaptive_send_mask(conf, thr)
        if self.threshold_grad == "straight_through":
            d = conf - thr
            m = m + (d - d.detach())  # exactly m in the forward pass
        vh, vw = (H, W) if valid_hw is None else (int(valid_hw[0]), int(valid_hw[1]))
        inside = torch.zeros(1, 1, H, W, dtype=m.dtype, device=m.device)
        inside[..., :vh, :vw] = 1.0
        m = m * inside
        lens = as_lengths(record_len)
        ego = ego_rows(lens, m.shape[0], m.device)
        n_other = sum(lens) - sum(1 for v in lens if v > 0)
        other = (~ego).to(m.dtype).view(-1, 1, 1, 1)
        rate = ((m * other).sum() / float(n_other * vh * vw)) if n_other else m.new_zeros(())
        m = torch.where(ego.view(-1, 1, 1, 1), torch.ones_like(m), m)
        return (m if self.threshold_grad == "straight_through" else m.detach()), rate.detach()
