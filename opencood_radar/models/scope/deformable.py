"""Scope's confidence-aware cross-agent collaboration: per backbone level, the ego's features at the cells the
agents are confident about query every agent's map with multi-scale deformable attention, the agents taking
the place of the "scales" (Yang et al., ICCV 2023; official ``scope_deformable_transformer.py``:
``RPN_transformer_deformable_mtf_singlescale``, ``Deform_Transformer``, ``MSDeformAttn`` with its CUDA kernel).

Pure torch: the sampling of the CUDA kernel is the shared
:func:`~opencood_radar.models.fusion.deformable_attention.ms_deform_attn_sample` (bilinear ``grid_sample``, zero
outside the map, ``align_corners=False``, as the kernel and Deformable DETR's reference implementation), the agents
taking the place of its value levels. The
selected cells (:func:`select_queries`) are gathered per sample, as in the official code (one host read of
their number per sample and level). The queries are independent of one another (no self-attention between them
in the official forward), so ``dense_queries: true`` computes every cell and keeps the result at the selected
ones instead: the same values without any host read, at the cost of computing all cells.
"""
from __future__ import annotations

from typing import Optional, Sequence

import torch
import torch.nn as nn

from opencood_radar.errors import ModelConfigError
from ..fusion.deformable_attention import deformable_init_, ms_deform_attn_sample
from opencood_radar.config.model_args import check_args

CROSS_AGENT_KEYS = ["heads", "head_dim", "points", "mlp_dim", "dropout", "min_queries", "query_threshold",
                    "dense_queries"]


def select_queries(confidence: torch.Tensor, threshold: float, min_queries: int) -> torch.Tensor:
    """Scope, confidence-aware cross-agent collaboration: which ego cells become queries (official
    ``RPN_transformer_deformable_mtf_singlescale.forward``: the summed confidence of the sample's agents is
    sorted and the cells above ``threshold`` (0.001) are taken, at least ``min_queries`` (500) of them).

    ``confidence`` (B, L, 1, H, W) each agent's smoothed confidence on the ego grid (0 for absent agents).
    Returns (B, H*W) bool: score > threshold, or among the ``min_queries`` highest scores (ties at the last
    one included)."""
    B = confidence.shape[0]
    s = confidence.sum(dim=1).reshape(B, -1)
    k = min(int(min_queries), s.shape[1])
    sel = s > float(threshold)
    if k > 0:
        kth = torch.topk(s, k, dim=1).values[:, -1:]
        sel = sel | (s >= kth)
    return sel


class MSDeformAttn(nn.Module):
    """Deformable attention over L agent maps (official ``MSDeformAttn`` with ``n_levels`` = the agent slots):
    ``sampling_offsets`` Linear(C, M L P 2), ``attention_weights`` Linear(C, M L P), ``value_proj``
    Linear(C, M D), ``output_proj`` Linear(M D, C); Deformable DETR's initialisation (offsets: head h points
    along angle 2 pi h / M, point p at distance p + 1 cells; attention weights 0; Xavier projections)."""

    def __init__(self, channels: int, levels: int, heads: int = 8, head_dim: int = 64, points: int = 9):
        super().__init__()
        self.C, self.L, self.M, self.D, self.P = int(channels), int(levels), int(heads), int(head_dim), int(points)
        self.sampling_offsets = nn.Linear(self.C, self.M * self.L * self.P * 2)
        self.attention_weights = nn.Linear(self.C, self.M * self.L * self.P)
        self.value_proj = nn.Linear(self.C, self.M * self.D)
        self.output_proj = nn.Linear(self.M * self.D, self.C)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        deformable_init_(self.sampling_offsets, self.attention_weights, self.M, self.L, self.P)
        nn.init.xavier_uniform_(self.value_proj.weight)
        nn.init.zeros_(self.value_proj.bias)
        nn.init.xavier_uniform_(self.output_proj.weight)
        nn.init.zeros_(self.output_proj.bias)

    def forward(self, query: torch.Tensor, reference: torch.Tensor, src: torch.Tensor, hw,
                present: Optional[torch.Tensor] = None, n_present: Optional[int] = None) -> torch.Tensor:
        """``query`` (Q, C), ``reference`` (Q, 2) normalised (x, y), ``src`` (L, H*W, C) the agents' maps
        (flattened row-major), ``hw`` = (H, W), ``present`` (L,) bool: absent agents' values are zero.
        ``n_present``: the present agents are the first n slots (known on the host): the absent ones, whose values
        are zero, are not sampled (the same result; their share of the softmax still counts). Returns (Q, C)."""
        H, W = int(hw[0]), int(hw[1])
        Q = query.shape[0]
        n = self.L if n_present is None else int(n_present)
        v = self.value_proj(src[:n])
        if present is not None:
            v = v * present[:n].to(v.dtype)[:, None, None]
        v = v.view(n, H, W, self.M, self.D).permute(0, 3, 4, 1, 2)  # (n, M, D, H, W)
        off = self.sampling_offsets(query).view(Q, self.M, self.L, self.P, 2)[:, :, :n]
        a = self.attention_weights(query).view(Q, self.M, self.L * self.P).softmax(-1).view(Q, self.M, self.L, self.P)
        norm = torch.tensor([W, H], dtype=off.dtype, device=off.device)
        loc = reference[:, None, None, None, :] + off / norm
        # the agents are the value levels of Deformable DETR's sampling (one batch row)
        out = ms_deform_attn_sample(list(v[:, None]), loc[None], a[:, :, :n][None].to(v.dtype))[0]
        return self.output_proj(out)


class ConfidenceAwareCrossAgent(nn.Module):
    """One level of Scope's cross-agent collaboration (official ``RPN_transformer_deformable_mtf_singlescale``
    with a depth-1 ``Deform_Transformer``): for the selected ego cells q (:func:`select_queries`),

    ``pe = Linear(2, C)(pos_q)`` with ``pos_q = (x / W, y / H)``; ``x = F_ego[q]``;
    ``x = x + Dropout(MSDeformAttn(LN(x) + pe, pos_q, LN(F_agents)))``; ``x = x + FFN(LN'(x))`` with
    FFN = Linear(C, mlp) -> GELU (tanh form) -> Dropout -> Linear(mlp, C) -> Dropout;
    the output is the ego map with the selected cells replaced by x. ``levels`` = the agent slots (max_cav).
    ``dense_queries``: compute every cell and select afterwards (no host read; see the module docstring)."""

    def __init__(self, channels: int, levels: int, heads: int = 8, head_dim: int = 64, points: int = 9,
                 mlp_dim: int = 256, dropout: float = 0.3, min_queries: int = 500, query_threshold: float = 0.001,
                 dense_queries: bool = False):
        super().__init__()
        C = int(channels)
        self.pos_embedding = nn.Linear(2, C)
        self.norm = nn.LayerNorm(C)
        self.attn = MSDeformAttn(C, levels, heads, head_dim, points)
        self.attn_dropout = nn.Dropout(float(dropout))
        self.ffn_norm = nn.LayerNorm(C)
        self.ffn = nn.Sequential(nn.Linear(C, int(mlp_dim)), nn.GELU(approximate="tanh"), nn.Dropout(float(dropout)),
                                 nn.Linear(int(mlp_dim), C), nn.Dropout(float(dropout)))
        self.min_queries, self.query_threshold = int(min_queries), float(query_threshold)
        self.levels = int(levels)
        self.dense_queries = bool(dense_queries)

    @classmethod
    def from_config(cls, cfg, channels: int, levels: int, where: str = "model.args.fusion_args.cross_agent"):
        c = check_args(cfg or {}, where, CROSS_AGENT_KEYS)
        for key in ("heads", "head_dim", "points", "mlp_dim", "min_queries"):
            if key in c and (isinstance(c[key], bool) or not isinstance(c[key], int) or c[key] < (0 if key == "min_queries" else 1)):
                raise ModelConfigError(f"{where}.{key}: expected a positive integer, got {c[key]!r}")
        if "dense_queries" in c and not isinstance(c["dense_queries"], bool):
            raise ModelConfigError(f"{where}.dense_queries: expected true or false, got {c['dense_queries']!r}")
        if "dropout" in c and not 0.0 <= float(c["dropout"]) < 1.0:
            raise ModelConfigError(f"{where}.dropout: expected a number in [0, 1), got {c['dropout']!r}")
        return cls(channels, levels, **c)

    def forward(self, agents: torch.Tensor, present: torch.Tensor, confidence: torch.Tensor,
                lens: Optional[Sequence[int]] = None) -> torch.Tensor:
        """``agents`` (B, L, C, H, W) every agent slot's map on the ego grid (slot 0 = the ego), ``present`` (B, L)
        bool, ``confidence`` (B, L, 1, H, W) the slots' smoothed confidences (0 where absent). ``lens``: the
        agents of each sample when they fill its first slots (then absent slots are not sampled). Returns the
        collaborated ego maps (B, C, H, W)."""
        B, L, C, H, W = agents.shape
        if L != self.levels:
            raise ValueError(f"ConfidenceAwareCrossAgent: built for {self.levels} agent slots, got {L}")
        sel = select_queries(confidence, self.query_threshold, self.min_queries)  # (B, H*W)
        ys = torch.arange(H, device=agents.device, dtype=agents.dtype)
        xs = torch.arange(W, device=agents.device, dtype=agents.dtype)
        pos = torch.stack([(xs / W)[None, :].expand(H, W), (ys / H)[:, None].expand(H, W)], -1).reshape(H * W, 2)
        pe = self.pos_embedding(pos)
        outs = []
        for b in range(B):
            src = agents[b].flatten(2).transpose(1, 2)  # (L, H*W, C)
            ego = src[0]
            if self.dense_queries:
                x, p, e = ego, pos, pe
            else:  # the selected cells only (one host read: how many there are)
                idx = torch.nonzero(sel[b]).squeeze(1)
                x, p, e = ego.index_select(0, idx), pos.index_select(0, idx), pe.index_select(0, idx)
            n = None if lens is None else int(lens[b])
            att = self.attn(self.norm(x) + e, p, self.norm(src if n is None else src[:n]), (H, W), present[b], n)
            x = x + self.attn_dropout(att)
            x = x + self.ffn(self.ffn_norm(x))
            x = torch.where(sel[b][:, None], x, ego) if self.dense_queries else ego.index_copy(0, idx, x)
            outs.append(x.transpose(0, 1).reshape(C, H, W))
        return torch.stack(outs, 0)
