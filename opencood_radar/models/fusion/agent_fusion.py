"""Per-location aggregation of the agents' (ego-aligned) BEV features: the old operator API.

The fusers themselves live in :mod:`.fusers` and are registered in :data:`opencood_radar.registry.FUSERS`
(``fusion_args.fuser: {core_method: NAME}``). This module keeps the older single-sample helpers and the
``agg_operator: {mode: ATTEN|MAX}`` schema, which maps onto the registered ``where2comm`` / ``fcooper`` fusers.
"""
from __future__ import annotations

import torch
import torch.nn as nn

from .fusers import LEGACY_AGG_MODES, fuser_spec_from_config, masked_agent_attention


def scaled_dot_product_agent_attention(x: torch.Tensor) -> torch.Tensor:
    """Where2comm's per-location self-attention over agents, softmax((Q / sqrt(C)) K^T) V with Q = K = V = x
    (scores in fp32, see :func:`.fusers.ego_attention_scores`).

    Reads ``x`` (L, C, H, W): L agents' features on the ego grid (ego first). Returns (C, H, W): the ego
    query's output at every cell.
    """
    valid = torch.ones((1, x.shape[0], 1) + tuple(x.shape[-2:]), dtype=torch.bool, device=x.device)
    return masked_agent_attention(x.unsqueeze(0), valid)[0]


class AttentionFusion(nn.Module):
    """``ATTEN`` on one sample: :func:`scaled_dot_product_agent_attention` (no learnable parameters)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Reads x (L, C, H, W) ego-aligned agent features, ego first; writes (C, H, W) fused ego features."""
        return scaled_dot_product_agent_attention(x)


class MaxFusion(nn.Module):
    """``MAX`` on one sample: element-wise maximum over agents."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Reads x (L, C, H, W) ego-aligned agent features; writes (C, H, W) = max over L."""
        return x.max(dim=0)[0]


#: the single-sample modules of the old ``agg_operator.mode`` values (kept for callers of build_agg_operator)
SINGLE_SAMPLE_OPERATORS = {"ATTEN": AttentionFusion, "MAX": MaxFusion}


def build_agg_operator(cfg: dict, where: str = "fusion_args.agg_operator") -> nn.Module:
    """Old schema ``{mode: ATTEN|MAX, feature_dim}`` -> a single-sample module (L, C, H, W) -> (C, H, W).

    New code selects a registered fuser instead (``fusion_args.fuser``; ATTEN = ``where2comm``, MAX =
    ``fcooper``), see :mod:`.fusers`.
    """
    parent = where.rsplit(".", 1)[0] if "." in where else where
    fuser_spec_from_config({"agg_operator": cfg}, parent)  # validates, lists the known modes
    return SINGLE_SAMPLE_OPERATORS[dict(cfg)["mode"]]()


__all__ = ["AttentionFusion", "MaxFusion", "build_agg_operator", "scaled_dot_product_agent_attention", "LEGACY_AGG_MODES"]
