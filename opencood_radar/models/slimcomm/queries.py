"""SlimComm query generation (Yazgan et al., "SlimComm: Doppler-Guided Sparse Queries for Bandwidth-Efficient
Cooperative 3-D Perception", ICCV 2025): the motion-centric dynamic map, reference queries on dynamic and
high-confidence cells, exploratory queries placed by a two-stage offset.

Only the paper's abstract was available when this was written: the formulas below are our reading of its
description (docs/models.md, "SlimComm", lists every choice as a deviation). All positions are in cells of the
query grid (the first backbone level) as (x = column, y = row), cell ``(i, j)``'s centre at ``(j, i)``.
"""
from __future__ import annotations

import math
from typing import Optional, Sequence, Tuple

import torch
import torch.nn as nn
import torch.nn.functional as F

from opencood_radar.errors import ModelConfigError
from ..doppler import DopplerMask
from opencood_radar.config.model_args import check_args

QUERY_KEYS = ("num_reference", "num_exploratory", "conf_thre", "dyn_thre", "stage1_range", "stage2_range",
              "hidden_dim")


def dynamic_map(doppler: DopplerMask, radar: dict, n_agents: int, size: Tuple[int, int],
                padded: Optional[Tuple[int, int]] = None) -> torch.Tensor:
    """SlimComm §3 "motion-centric dynamic map": per BEV cell, how likely it holds a moving object, from the
    ego-motion-compensated radar Doppler velocity of its points (the :class:`DopplerMask` saliency
    ``sigma(tau (|v_r| - eps))`` reduced per pillar, max over z, optional dilation), max-pooled to the query grid.

    Reads ``radar`` (``processed_radar``: voxel_features (M, P, C), voxel_num_points (M,), voxel_coords (M, 4)
    [agent, z, y, x]); ``size`` (h, w) the real query grid, ``padded`` (H, W) >= size to zero-pad to.
    Writes (n_agents, 1, H, W) in [0, 1], each agent in its own frame (no gradient: the map is a selection cue).
    """
    m = doppler(radar["voxel_features"], radar["voxel_num_points"], radar["voxel_coords"], n_agents,
                radar.get("voxel_dynamic"))
    m = DopplerMask.resample(m, size)
    if padded is not None and tuple(padded) != tuple(size):
        m = F.pad(m, (0, int(padded[1]) - int(size[1]), 0, int(padded[0]) - int(size[0])))
    return m


def reference_score(confidence: torch.Tensor, dynamic: torch.Tensor, conf_thre: float, dyn_thre: float) -> torch.Tensor:
    """SlimComm §3 reference-query score: a cell is a candidate when it is dynamic (``D > dyn_thre``) or
    confidently occupied (``C > conf_thre``); candidates are ranked by ``s = max(C, D)``, the others score -inf.

    Reads ``confidence`` C (N, 1, H, W) = max over anchors of sigmoid(single-agent class logits), ``dynamic`` D
    (N, 1, H, W) in [0, 1]. Writes (N, 1, H, W)."""
    cand = (confidence > conf_thre) | (dynamic > dyn_thre)
    s = torch.maximum(confidence, dynamic.to(confidence.dtype))
    return s.masked_fill(~cand, float("-inf"))


def select_reference_queries(score: torch.Tensor, k: int, valid_hw: Optional[Tuple[int, int]] = None):
    """SlimComm §3 reference queries: the ``k`` best-scoring candidate cells of each agent (a fixed budget, no
    data-dependent shape: one ``topk``, no host read).

    Reads ``score`` (N, 1, H, W) from :func:`reference_score`; ``valid_hw`` (h, w): only the top-left h x w cells
    are real (padding is never selected). Writes ``(positions (N, k', 2) float cells (x, y), valid (N, k') bool,
    flat_index (N, k') long)`` with k' = min(k, h * w); ``valid`` is false where fewer than k' cells were
    candidates (those slots are not sent)."""
    N, _, H, W = score.shape
    if valid_hw is not None and (int(valid_hw[0]), int(valid_hw[1])) != (H, W):
        h, w = int(valid_hw[0]), int(valid_hw[1])
        pad = torch.ones((H, W), dtype=torch.bool, device=score.device)
        pad[:h, :w] = False
        score = score.masked_fill(pad, float("-inf"))
        cells = h * w
    else:
        cells = H * W
    k = max(1, min(int(k), cells))
    vals, idx = torch.topk(score.reshape(N, H * W), k, dim=1)
    valid = torch.isfinite(vals)
    pos = torch.stack([(idx % W).to(score.dtype), (idx // W).to(score.dtype)], -1)
    return pos, valid, idx


def bilinear_gather(feat: torch.Tensor, pos: torch.Tensor) -> torch.Tensor:
    """Bilinear interpolation of ``feat`` (N, C, H, W) at ``pos`` (N, K, 2) cells (x, y) (cell centres at integer
    coordinates), zero outside the map. At integer positions it returns the cell's values exactly (weights 1, 0,
    0, 0), so a message reads no cell outside its queries' 2 x 2 footprints. Writes (N, K, C)."""
    N, C, H, W = feat.shape
    K = pos.shape[1]
    x, y = pos[..., 0], pos[..., 1]
    x0, y0 = torch.floor(x), torch.floor(y)
    fx, fy = x - x0, y - y0
    flat = feat.reshape(N, C, H * W)
    out = feat.new_zeros((N, C, K))
    for dx, dy, wgt in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)), (0, 1, (1 - fx) * fy), (1, 1, fx * fy)):
        xi, yi = x0 + dx, y0 + dy
        inside = ((xi >= 0) & (xi <= W - 1) & (yi >= 0) & (yi <= H - 1)).to(feat.dtype)
        ind = (yi.clamp(0, H - 1) * W + xi.clamp(0, W - 1)).long()
        g = torch.gather(flat, 2, ind[:, None, :].expand(N, C, K))
        out = out + g * (wgt * inside)[:, None, :].to(feat.dtype)
    return out.transpose(1, 2)


class ExploratoryQueryHead(nn.Module):
    """SlimComm §3 exploratory queries by a two-stage offset: from each reference query's feature ``f_r`` a first
    offset ``d1 = r1 tanh(W1 f_r)`` moves it towards an area worth probing (e.g. behind the object, where its
    own view is occluded); the feature read there ``f_1`` refines it, ``d2 = r2 tanh(W2 [f_r, f_1])``; the
    exploratory query sits at ``p + d1 + d2`` (clamped to the grid) and carries the feature interpolated there.

    Args: ``channels`` C of the query-grid features, ``num_exploratory`` E per reference query, ``stage1_range``
    r1 and ``stage2_range`` r2 in cells, ``hidden_dim`` of the two MLPs. The first stage's bias starts the E
    queries in E directions around the reference at half the range (a zero start would duplicate it).
    """

    def __init__(self, channels: int, num_exploratory: int, stage1_range: float, stage2_range: float,
                 hidden_dim: int):
        super().__init__()
        self.E, self.r1, self.r2 = int(num_exploratory), float(stage1_range), float(stage2_range)
        self.stage1 = nn.Sequential(nn.Linear(channels, hidden_dim), nn.ReLU(), nn.Linear(hidden_dim, 2 * self.E))
        self.stage2 = nn.Sequential(nn.Linear(2 * channels, hidden_dim), nn.ReLU(), nn.Linear(hidden_dim, 2 * self.E))
        with torch.no_grad():
            th = torch.arange(self.E, dtype=torch.float32) * (2 * math.pi / max(self.E, 1))
            self.stage1[-1].bias.copy_((math.atanh(0.5) * torch.stack([th.cos(), th.sin()], -1)).reshape(-1))
            nn.init.zeros_(self.stage2[-1].weight)
            nn.init.zeros_(self.stage2[-1].bias)

    def two_stage_offset(self, feat: torch.Tensor, pos: torch.Tensor, f_ref: torch.Tensor):
        """SlimComm §3 two-stage offset. Reads ``feat`` (N, C, H, W) the sender's query-grid map, ``pos`` (N, K, 2)
        reference positions (cells), ``f_ref`` (N, K, C) their features. Writes ``(d1, d2)`` (N, K, E, 2) cells."""
        N, K, C = f_ref.shape
        d1 = self.r1 * torch.tanh(self.stage1(f_ref).view(N, K, self.E, 2))
        p1 = (pos[:, :, None, :] + d1).reshape(N, K * self.E, 2)
        f1 = bilinear_gather(feat, p1).view(N, K, self.E, C)
        z = torch.cat([f_ref[:, :, None, :].expand(N, K, self.E, C), f1], -1)
        d2 = self.r2 * torch.tanh(self.stage2(z))
        return d1, d2

    def forward(self, feat: torch.Tensor, pos: torch.Tensor, f_ref: torch.Tensor,
                valid_hw: Optional[Sequence[int]] = None) -> torch.Tensor:
        """Writes the exploratory positions (N, K * E, 2) cells (x, y), query k's E children at k*E .. k*E+E-1."""
        N, K, _ = f_ref.shape
        H, W = feat.shape[-2:]
        h, w = (H, W) if valid_hw is None else (int(valid_hw[0]), int(valid_hw[1]))
        d1, d2 = self.two_stage_offset(feat, pos, f_ref)
        p = pos[:, :, None, :] + d1 + d2
        p = torch.stack([p[..., 0].clamp(0, w - 1), p[..., 1].clamp(0, h - 1)], -1)
        return p.reshape(N, K * self.E, 2)


def query_config(cfg: dict, where: str = "model.args.queries") -> dict:
    """The ``queries`` section, checked (errors name the key)."""
    c = check_args(cfg, where, QUERY_KEYS, ("num_reference",))
    out = {"num_reference": c["num_reference"], "num_exploratory": c.get("num_exploratory", 1),
           "conf_thre": c.get("conf_thre", 0.1), "dyn_thre": c.get("dyn_thre", 0.5),
           "stage1_range": c.get("stage1_range", 4.0), "stage2_range": c.get("stage2_range", 1.0),
           "hidden_dim": c.get("hidden_dim", 32)}
    for key in ("num_reference", "hidden_dim"):
        v = out[key]
        if not isinstance(v, int) or isinstance(v, bool) or v < 1:
            raise ModelConfigError(f"{where}.{key}: expected a positive integer, got {v!r}")
    v = out["num_exploratory"]
    if not isinstance(v, int) or isinstance(v, bool) or v < 0:
        raise ModelConfigError(f"{where}.num_exploratory: expected an integer >= 0 (per reference query), got {v!r}")
    for key in ("conf_thre", "dyn_thre"):
        v = out[key]
        if not isinstance(v, (int, float)) or isinstance(v, bool) or not 0.0 <= float(v) <= 1.0:
            raise ModelConfigError(f"{where}.{key}: expected a number in [0, 1], got {v!r}")
        out[key] = float(v)
    for key, lo in (("stage1_range", 0.0), ("stage2_range", 0.0)):
        v = out[key]
        if not isinstance(v, (int, float)) or isinstance(v, bool) or not float(v) >= lo:
            raise ModelConfigError(f"{where}.{key}: expected a number >= {lo:g} (cells of the query grid), got {v!r}")
        out[key] = float(v)
    if out["num_exploratory"] and out["stage1_range"] <= 0:
        raise ModelConfigError(f"{where}.stage1_range: expected > 0 cells with num_exploratory > 0, got {out['stage1_range']}")
    return out
