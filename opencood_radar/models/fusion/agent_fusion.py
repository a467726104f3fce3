"""Per-location aggregation of the agents' (ego-aligned) BEV features (Where2comm's fuse modules)."""
from __future__ import annotations

import math

import torch
import torch.nn as nn

from opencood_radar.errors import ModelConfigError
from ..vfe.args import check_keys


def scaled_dot_product_agent_attention(x: torch.Tensor) -> torch.Tensor:
    """Where2comm's per-location self-attention over agents, softmax(Q K^T / sqrt(C)) V with Q = K = V = x.

    Reads ``x`` (L, C, H, W): L agents' features on the ego grid (ego first). Returns (C, H, W): the ego
    query's output at every cell.
    """
    L, C, H, W = x.shape
    q = x.reshape(L, C, H * W).permute(2, 0, 1)  # (HW, L, C)
    score = torch.bmm(q, q.transpose(1, 2)) / math.sqrt(C)  # (HW, L, L)
    attn = torch.softmax(score, dim=-1)
    out = torch.bmm(attn, q)  # (HW, L, C)
    return out[:, 0, :].permute(1, 0).reshape(C, H, W)


class AttentionFusion(nn.Module):
    """``ATTEN`` operator: :func:`scaled_dot_product_agent_attention` (no learnable parameters)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Reads x (L, C, H, W) ego-aligned agent features, ego first; writes (C, H, W) fused ego features."""
        return scaled_dot_product_agent_attention(x)


class MaxFusion(nn.Module):
    """``MAX`` operator: element-wise maximum over agents."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Reads x (L, C, H, W) ego-aligned agent features; writes (C, H, W) = max over L."""
        return x.max(dim=0)[0]


AGG_OPERATORS = {"ATTEN": AttentionFusion, "MAX": MaxFusion}


def build_agg_operator(cfg: dict, where: str = "fusion_args.agg_operator") -> nn.Module:
    """``{mode: ATTEN|MAX, feature_dim: int (optional, checked by the caller)}`` -> module."""
    c = check_keys(cfg, where, ["mode", "feature_dim"], ["mode"])
    mode = c["mode"]
    if mode not in AGG_OPERATORS:
        raise ModelConfigError(f"{where}.mode: unknown operator {mode!r}; known: {', '.join(AGG_OPERATORS)}")
    return AGG_OPERATORS[mode]()
