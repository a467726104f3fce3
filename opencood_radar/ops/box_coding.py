"""OpenCOOD's anchor box coding: centre boxes and matched anchors <-> regression deltas.

Boxes are ``[x, y, z, h, w, l, yaw]`` (order ``hwl``) or ``[x, y, z, l, w, h, yaw]`` (``lwh``); the code is
``((x-xa)/d, (y-ya)/d, (z-za)/ha, log(h/ha), log(w/wa), log(l/la), yaw-yaw_a)`` with ``d = sqrt(la^2 + wa^2)``.
"""
from __future__ import annotations

from typing import Tuple

import numpy as np
import torch

from opencood_radar.errors import PostprocessConfigError


def dim_index(order: str) -> Tuple[int, int, int]:
    """Column indices (h, w, l) of a centre box in ``order``."""
    if order == "hwl":
        return 3, 4, 5
    if order == "lwh":
        return 5, 4, 3
    raise PostprocessConfigError(f"postprocess.order: expected 'hwl' or 'lwh', got {order!r}")


def encode_boxes(gt: np.ndarray, anchors: np.ndarray, order: str = "hwl") -> np.ndarray:
    """OpenCOOD box encoding, (N, 7) GT and (N, 7) matched anchors -> (N, 7) regression targets:
    ``((x-xa)/d, (y-ya)/d, (z-za)/ha, log(h/ha), log(w/wa), log(l/la), yaw-yaw_a)``, d = sqrt(la^2+wa^2);
    the size logs are taken column by column (positions 3, 4, 5 in ``order``)."""
    ih, iw, il = dim_index(order)
    gt = np.asarray(gt, dtype=np.float64)
    an = np.asarray(anchors, dtype=np.float64)
    d = np.sqrt(an[:, il] ** 2 + an[:, iw] ** 2)
    out = np.empty_like(gt)
    out[:, 0] = (gt[:, 0] - an[:, 0]) / d
    out[:, 1] = (gt[:, 1] - an[:, 1]) / d
    out[:, 2] = (gt[:, 2] - an[:, 2]) / an[:, ih]
    out[:, 3:6] = np.log(gt[:, 3:6] / an[:, 3:6])
    out[:, 6] = gt[:, 6] - an[:, 6]
    return out


def decode_boxes(deltas: torch.Tensor, anchors: torch.Tensor, order: str = "hwl") -> torch.Tensor:
    """Inverse of :func:`encode_boxes`: (..., 7) deltas and broadcastable (..., 7) anchors -> boxes."""
    ih, iw, il = dim_index(order)
    anchors = anchors.to(deltas.dtype)
    d = torch.sqrt(anchors[..., il] ** 2 + anchors[..., iw] ** 2)
    x = deltas[..., 0] * d + anchors[..., 0]
    y = deltas[..., 1] * d + anchors[..., 1]
    z = deltas[..., 2] * anchors[..., ih] + anchors[..., 2]
    dims = torch.exp(deltas[..., 3:6]) * anchors[..., 3:6]
    yaw = deltas[..., 6] + anchors[..., 6]
    return torch.cat([x[..., None], y[..., None], z[..., None], dims, yaw[..., None]], dim=-1)
