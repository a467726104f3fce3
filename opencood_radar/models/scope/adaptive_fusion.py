"""Scope's importance-aware adaptive fusion (Yang et al., ICCV 2023; official
``scope_modules/temporal_late_fusion.py``: ``LateFusion``): the temporally enhanced ego map, the ego's own map
and the cross-agent map are summed with per-cell weights from their detection confidences."""
from __future__ import annotations

from typing import Optional, Sequence

import torch
import torch.nn as nn
import torch.nn.functional as F

from opencood_radar.errors import ModelConfigError
from ..fusion.communication import confidence_map, gaussian_kernel
from opencood_radar.config.model_args import check_args

LATE_FUSION_KEYS = ["gaussian_smooth"]


def importance_weights(psms: Sequence[torch.Tensor], kernel: Optional[torch.Tensor]) -> torch.Tensor:
    """Scope, importance-aware adaptive fusion: per-cell weights of S sources (official ``LateFusion``):
    ``w_s = softmax_s(G * max_a sigmoid(psm_s))`` with G the fixed Gaussian smoothing (none when ``kernel``
    is None). ``psms`` S tensors (B, A, H, W) of class logits; returns (B, S, H, W), summing to 1 over S."""
    conf = [confidence_map(p) for p in psms]
    if kernel is not None:
        conf = [F.conv2d(c, kernel.to(c.dtype), padding=kernel.shape[-1] // 2) for c in conf]
    return torch.softmax(torch.cat(conf, dim=1), dim=1)


def adaptive_fusion(features: Sequence[torch.Tensor], weights: torch.Tensor) -> torch.Tensor:
    """Scope, importance-aware adaptive fusion: ``F = sum_s w_s * F_s``; ``features`` S maps (B, C, H, W),
    ``weights`` (B, S, H, W). Returns (B, C, H, W)."""
    return sum(weights[:, s:s + 1] * f for s, f in enumerate(features))


def smoothing_kernel(gaussian_smooth: Optional[dict], where: str) -> Optional[torch.Tensor]:
    """A ``gaussian_smooth: {k_size, c_sigma}`` section -> the fixed (1, 1, k, k) Gaussian of
    :func:`~opencood_radar.models.fusion.communication.gaussian_kernel` (None for None); errors name ``where``."""
    if gaussian_smooth is None:
        return None
    gs = check_args(gaussian_smooth, f"{where}.gaussian_smooth", ["k_size", "c_sigma"], ["k_size", "c_sigma"])
    k = gs["k_size"]
    if isinstance(k, bool) or not isinstance(k, int) or k < 1 or k % 2 == 0:
        raise ModelConfigError(f"{where}.gaussian_smooth.k_size: expected an odd integer >= 1, got {k!r}")
    if float(gs["c_sigma"]) <= 0:
        raise ModelConfigError(f"{where}.gaussian_smooth.c_sigma: expected > 0, got {gs['c_sigma']!r}")
    return gaussian_kernel(k, float(gs["c_sigma"]))[None, None]


class ImportanceAwareFusion(nn.Module):
    """``gaussian_smooth: {k_size, c_sigma}`` (official: 5, 1.0) or null; the Gaussian is fixed (a buffer)."""

    def __init__(self, gaussian_smooth: Optional[dict] = None, where: str = "model.args.fusion_args.late_fusion"):
        super().__init__()
        self.register_buffer("kernel", smoothing_kernel(gaussian_smooth, where), persistent=False)

    @classmethod
    def from_config(cls, cfg, where: str = "model.args.fusion_args.late_fusion") -> "ImportanceAwareFusion":
        c = check_args(cfg or {}, where, LATE_FUSION_KEYS)
        return cls(c.get("gaussian_smooth"), where)

    def forward(self, features: Sequence[torch.Tensor], psms: Sequence[torch.Tensor]):
        """``features`` S maps (B, C, H, W), ``psms`` their S class-logit maps (B, A, H, W). Returns
        ``(fused (B, C, H, W), weights (B, S, H, W))``."""
        w = importance_weights(psms, self.kernel)
        return adaptive_fusion(features, w), w
