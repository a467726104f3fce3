"""Where2comm spatial-confidence communication (Hu et al., NeurIPS 2022; not an equation of our paper)."""
from __future__ import annotations

import math
from typing import List, Optional, Tuple

import torch
import torch.nn as nn
import torch.nn.functional as F

from opencood_radar.errors import ModelConfigError
from ..vfe.args import check_keys


def gaussian_kernel(k_size: int, sigma: float) -> torch.Tensor:
    """Where2comm's fixed smoothing kernel: exp(-(x^2+y^2)/(2 sigma^2)) / (2 pi sigma^2), (k, k), unnormalised."""
    c = k_size // 2
    r = torch.arange(k_size, dtype=torch.float32) - c
    yy, xx = torch.meshgrid(r, r, indexing="ij")
    return torch.exp(-(xx ** 2 + yy ** 2) / (2.0 * sigma ** 2)) / (2.0 * math.pi * sigma ** 2)


def confidence_map(psm_single: torch.Tensor) -> torch.Tensor:
    """Where2comm confidence: max over anchors of sigmoid(cls logits); (N, A, H, W) -> (N, 1, H, W) in [0, 1]."""
    return psm_single.sigmoid().max(dim=1, keepdim=True)[0]


def regroup(x: torch.Tensor, record_len: torch.Tensor) -> List[torch.Tensor]:
    """Split the CAV axis (sum(record_len), ...) into one tensor per sample (record_len[b], ...)."""
    lens = [int(v) for v in record_len.reshape(-1).tolist()]
    if sum(lens) != x.shape[0]:
        raise ValueError(f"record_len sums to {sum(lens)} but the features hold {x.shape[0]} CAVs")
    return list(torch.split(x, lens, dim=0))


class Communication(nn.Module):
    """Per-cell binary send masks from single-agent confidence maps, and the communication rate.

    Args:
        thre: cells whose (smoothed) confidence exceeds ``thre`` are sent (inference; and training
            when ``train_random_k`` is false).
        gaussian_smooth: ``{k_size, c_sigma}`` or None: fixed Gaussian smoothing of the confidence first.
        train_random_k: Where2comm's training rule: in ``train()`` mode send the top-K cells of each
            agent with K = U(0, 1) * H * W drawn per sample (torch RNG), to learn under every bandwidth.
    """

    def __init__(self, thre: float, gaussian_smooth: Optional[dict] = None, train_random_k: bool = True):
        super().__init__()
        if not isinstance(thre, (int, float)) or isinstance(thre, bool) or not 0.0 <= float(thre) <= 1.0:
            raise ModelConfigError(f"communication.thre: expected a number in [0, 1], got {thre!r}")
        self.thre = float(thre)
        self.train_random_k = bool(train_random_k)
        if gaussian_smooth is not None:
            gs = check_keys(gaussian_smooth, "communication.gaussian_smooth", ["k_size", "c_sigma"], ["k_size", "c_sigma"])
            k = int(gs["k_size"])
            if k < 1 or k % 2 == 0:
                raise ModelConfigError(f"communication.gaussian_smooth.k_size: expected an odd integer >= 1, got {k!r}")
            if float(gs["c_sigma"]) <= 0:
                raise ModelConfigError(f"communication.gaussian_smooth.c_sigma: expected > 0, got {gs['c_sigma']!r}")
            self.register_buffer("kernel", gaussian_kernel(k, float(gs["c_sigma"]))[None, None], persistent=False)
        else:
            self.kernel = None

    @classmethod
    def from_config(cls, cfg: dict, where: str = "communication") -> "Communication":
        c = check_keys(cfg, where, ["thre", "gaussian_smooth", "train_random_k"], ["thre"])
        return cls(c["thre"], c.get("gaussian_smooth"), c.get("train_random_k", True))

    def forward(self, psm_single: torch.Tensor, record_len: torch.Tensor, valid_hw=None) -> Tuple[torch.Tensor, torch.Tensor]:
        """Reads: ``psm_single`` (N, A, H, W) single-agent class logits of all CAVs; ``record_len`` (B,);
        ``valid_hw`` (h, w): only the top-left h x w cells are real (the rest is padding the detector added
        so that the backbone levels align): padding is never sent and not counted in the rate.

        Returns ``(masks, comm_rate)``: masks (N, 1, H, W) in {0, 1} (each ego row all ones: the ego
        keeps its full map); comm_rate 0-dim tensor = sent non-ego cells / all non-ego cells of the
        batch (0 when no sample has a collaborator).
        """
        conf = confidence_map(psm_single)
        Hf, Wf = conf.shape[-2:]
        if valid_hw is not None:
            conf = conf[..., : int(valid_hw[0]), : int(valid_hw[1])]
        if self.kernel is not None:
            conf = F.conv2d(conf, self.kernel.to(conf.dtype), padding=self.kernel.shape[-1] // 2)
        masks, sent, total = [], conf.new_zeros(()), 0
        for c in regroup(conf, record_len):
            L, _, H, W = c.shape
            if self.training and self.train_random_k:
                k = int(H * W * float(torch.rand(())))
                flat = c.reshape(L, H * W)
                m = torch.zeros_like(flat)
                if k > 0:
                    idx = torch.topk(flat, k=k, dim=1, sorted=False)[1]
                    m.scatter_(1, idx, 1.0)
                m = m.reshape(L, 1, H, W)
            else:
                m = (c > self.thre).to(c.dtype)
            if L > 1:
                sent = sent + m[1:].sum()
                total += (L - 1) * H * W
            if (H, W) != (Hf, Wf):
                m = F.pad(m, (0, Wf - W, 0, Hf - H))
            m = m.clone()
            m[0] = 1.0
            masks.append(m)
        comm_rate = sent / total if total > 0 else conf.new_zeros(())
        return torch.cat(masks, 0).detach(), comm_rate.detach()
