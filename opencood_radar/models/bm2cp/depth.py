"""Optional depth supervision of BM2CP's camera branch (not an equation of our paper).

Where a LiDAR (or radar) point projects into a feature cell, BM2CP's guidance replaces the predicted depth
distribution by the measured bin; the detection loss then gives the depth head no gradient at those cells.
The supervision loss acts on the *unguided* depth logits instead: the cross-entropy of the measured bin,
averaged over the cells that have a measurement.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F


def depth_supervision_loss(depth_logits: torch.Tensor, depth_target: torch.Tensor) -> torch.Tensor:
    """Mean cross-entropy ``-log softmax(logits)[bin*]`` over the cells with a projected depth.

    Reads depth_logits (M, D, fH, fW) (the encoder's raw logits, before guidance), depth_target (M, fH, fW)
    long bin index, -1 = no measurement. Returns a 0-dim fp32 tensor; 0 (still attached to the graph) when
    no cell has a measurement. Computed in fp32 (log-softmax over 48 bins under autocast would lose bits).
    """
    if depth_logits.dim() != 4 or depth_target.shape != (depth_logits.shape[0],) + tuple(depth_logits.shape[2:]):
        raise ValueError(f"depth_supervision_loss: logits (M, D, H, W) and target (M, H, W) expected, got "
                         f"{tuple(depth_logits.shape)} and {tuple(depth_target.shape)}")
    logits = depth_logits.float()
    valid = depth_target >= 0
    ce = F.cross_entropy(logits, depth_target.clamp(min=0).long(), reduction="none")  # (M, H, W)
    n = valid.sum().clamp(min=1).to(ce.dtype)
    return (ce * valid.to(ce.dtype)).sum() / n
