"""Depth discretisation of the camera frustum (BM2CP / CaDDN: uniform ``UD`` or linear-increasing ``LID``)."""
from __future__ import annotations

import torch

from opencood_radar.errors import ModelConfigError

DEPTH_MODES = ("UD", "LID")


def depth_bin_edges(d_min: float, d_max: float, num_bins: int, mode: str = "LID", device=None) -> torch.Tensor:
    """Bin edges (num_bins + 1,) in metres along the optical axis (on ``device``; None: torch's default device).

    ``UD``: equal widths. ``LID`` (CaDDN's linear-increasing discretisation): width of bin i grows
    linearly, edge_i = d_min + delta * i (i + 1) / 2 with delta = 2 (d_max - d_min) / (D (D + 1)).
    """
    if mode not in DEPTH_MODES:
        raise ModelConfigError(f"img_params.grid_conf.mode: expected one of {DEPTH_MODES}, got {mode!r}")
    if not (0 <= d_min < d_max) or int(num_bins) < 1:
        raise ModelConfigError(
            f"img_params.grid_conf.ddiscr: expected [d_min, d_max, bins] with 0 <= d_min < d_max, bins >= 1; "
            f"got {[d_min, d_max, num_bins]}")
    i = torch.arange(int(num_bins) + 1, dtype=torch.float64, **({} if device is None else {"device": device}))
    if mode == "UD":
        edges = d_min + (d_max - d_min) * i / num_bins
    else:
        delta = 2.0 * (d_max - d_min) / (num_bins * (num_bins + 1))
        edges = d_min + delta * i * (i + 1) / 2.0
    return edges.to(torch.float32)


def depth_to_bin(depth: torch.Tensor, d_min: float, d_max: float, num_bins: int, mode: str = "LID") -> torch.Tensor:
    """Bin index (long, same shape) of metric depths; -1 where depth <= 0 (no measurement) or outside [d_min, d_max).

    Inverse of :func:`depth_bin_edges` (``LID``: i = floor(-0.5 + 0.5 sqrt(1 + 8 (d - d_min) / delta))).
    """
    d = depth.to(torch.float32)
    if mode == "UD":
        idx = torch.floor((d - d_min) / (d_max - d_min) * num_bins)
    elif mode == "LID":
        delta = 2.0 * (d_max - d_min) / (num_bins * (num_bins + 1))
        idx = torch.floor(-0.5 + 0.5 * torch.sqrt((1.0 + 8.0 * (d - d_min) / delta).clamp(min=0.0)))
    else:
        raise ModelConfigError(f"img_params.grid_conf.mode: expected one of {DEPTH_MODES}, got {mode!r}")
    idx = idx.clamp(max=num_bins - 1)  # rounding at d_max - eps
    valid = (d > 0) & (d >= d_min) & (d < d_max)
    return torch.where(valid, idx, torch.full_like(idx, -1)).long()


def depth_to_level(depth: torch.Tensor, d_min: float, d_max: float, num_bins: int, mode: str = "LID",
                   starts: torch.Tensor = None) -> torch.Tensor:
    """BM2CP's released depth level (long, same shape) of metric depths: the number of bin starts below ``d``,
    minus one (``bisect.bisect_left(starts, d) - 1``, as its dataset's ``generate_depth_map`` writes
    ``depth_map``). So a depth on a bin start falls in the bin below it, a depth at or beyond ``d_max`` in the
    last bin, and ``d <= d_min`` (including 0 = no measurement) gives -1 = none.

    ``starts``: :func:`depth_bin_edges` without the last edge (BM2CP's ``depth_discretization``); a caller that
    holds them (``LiftSplat.depth_starts``) passes them, else they are computed here."""
    if starts is None:
        starts = depth_bin_edges(d_min, d_max, num_bins, mode, device=depth.device)[:-1]
    return torch.searchsorted(starts, depth.to(torch.float32).contiguous(), side="left") - 1
