"""Where2comm spatial-confidence communication (Hu et al., NeurIPS 2022; not an equation of our paper)."""
from __future__ import annotations

import math
from typing import List, Optional, Tuple

import torch
import torch.nn as nn
import torch.nn.functional as F

from opencood_radar.errors import ModelConfigError
from opencood_radar.config.model_args import check_args
from .fusers import agent_slots, as_lengths


def gaussian_kernel(k_size: int, sigma: float) -> torch.Tensor:
    """Where2comm's fixed smoothing kernel: exp(-(x^2+y^2)/(2 sigma^2)) / (2 pi sigma^2), (k, k), unnormalised."""
    c = k_size // 2
    r = torch.arange(k_size, dtype=torch.float32) - c
    yy, xx = torch.meshgrid(r, r, indexing="ij")
    return torch.exp(-(xx ** 2 + yy ** 2) / (2.0 * sigma ** 2)) / (2.0 * math.pi * sigma ** 2)


def confidence_map(psm_single: torch.Tensor) -> torch.Tensor:
    """Where2comm confidence: max over anchors of sigmoid(cls logits); (N, A, H, W) -> (N, 1, H, W) in [0, 1]."""
    return psm_single.sigmoid().max(dim=1, keepdim=True)[0]


def regroup(x: torch.Tensor, record_len) -> List[torch.Tensor]:
    """Split the CAV axis (sum(record_len), ...) into one tensor per sample (record_len[b], ...).

    ``record_len``: a list of ints (no device read) or a (B,) tensor (read once)."""
    lens = as_lengths(record_len)
    if sum(lens) != x.shape[0]:
        raise ValueError(f"record_len sums to {sum(lens)} but the features hold {x.shape[0]} CAVs")
    return list(torch.split(x, lens, dim=0))


class Communication(nn.Module):
    """Per-cell binary send masks from single-agent confidence maps, and the communication rate.

    Args:
        thre: cells whose (smoothed) confidence exceeds ``thre`` are sent (inference; and training
            when ``train_random_k`` is false).
        gaussian_smooth: ``{k_size, c_sigma}`` or None: fixed Gaussian smoothing of the confidence first.
        train_random_k: OpenCOOD's / V2X-R's training rule (off by default; MediaBrain's released
            Where2comm thresholds in training too): in ``train()`` mode send the top-K cells of each agent
            with K = U(0, 1) * H * W drawn per sample (torch RNG), to learn under every bandwidth.
    """

    def __init__(self, thre: float, gaussian_smooth: Optional[dict] = None, train_random_k: bool = False):
        super().__init__()
        self.thre = thre
        self.train_random_k = bool(train_random_k)
        if gaussian_smooth is not None:
            gs = check_args(gaussian_smooth, "communication.gaussian_smooth", ["k_size", "c_sigma"], ["k_size", "c_sigma"])
            k = int(gs["k_size"])
            if k < 1 or k % 2 == 0:
                raise ModelConfigError(f"communication.gaussian_smooth.k_size: expected an odd integer >= 1, got {k!r}")
            if float(gs["c_sigma"]) <= 0:
                raise ModelConfigError(f"communication.gaussian_smooth.c_sigma: expected > 0, got {gs['c_sigma']!r}")
            self.register_buffer("kernel", gaussian_kernel(k, float(gs["c_sigma"]))[None, None], persistent=False)
        else:
            self.kernel = None

    @property
    def thre(self) -> float:
        """Confidence threshold; may be set at run time (validated: a number in [0, 1])."""
        return self._thre

    @thre.setter
    def thre(self, value: float) -> None:
        if not isinstance(value, (int, float)) or isinstance(value, bool) or not 0.0 <= float(value) <= 1.0:
            raise ModelConfigError(f"communication.thre: expected a number in [0, 1], got {value!r}")
        self._thre = float(value)

    @classmethod
    def from_config(cls, cfg: dict, where: str = "communication") -> "Communication":
        c = check_args(cfg, where, ["thre", "gaussian_smooth", "train_random_k"], ["thre"])
        rk = c.get("train_random_k", False)
        if not isinstance(rk, bool):
            raise ModelConfigError(f"{where}.train_random_k: expected true or false, got {rk!r}")
        return cls(c["thre"], c.get("gaussian_smooth"), rk)

    def forward(self, psm_single: torch.Tensor, record_len, valid_hw=None) -> Tuple[torch.Tensor, torch.Tensor]:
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
        lens = as_lengths(record_len)
        N, _, H, W = conf.shape
        ego = torch.as_tensor([sum(lens[:b]) for b in range(len(lens))], dtype=torch.long, device=conf.device)
        if self.training and self.train_random_k:
            # Where2comm's training rule: top-K per agent with K = U(0, 1) * H * W drawn per sample
            # drawn on the CPU explicitly (no device tensor, no host sync; the global CPU RNG as before)
            ks = [int(H * W * u) for u in torch.rand(len(lens), device="cpu").tolist()]
            flat = conf.reshape(N, H * W)
            m = torch.zeros_like(flat)
            k_max = max(ks) if ks else 0
            if k_max > 0:
                b_idx, _ = agent_slots(lens)
                order = torch.topk(flat, k=k_max, dim=1, sorted=True)[1]
                k_agent = torch.as_tensor([ks[b] for b in b_idx], device=conf.device)
                keep = (torch.arange(k_max, device=conf.device)[None, :] < k_agent[:, None]).to(flat.dtype)
                m.scatter_(1, order, keep)
            m = m.reshape(N, 1, H, W)
        else:
            m = (conf > self.thre).to(conf.dtype)
        n_collab = sum(max(n - 1, 0) for n in lens)
        sent = m.sum() - m.index_select(0, ego).sum()
        total = n_collab * H * W
        if (H, W) != (Hf, Wf):
            m = F.pad(m, (0, Wf - W, 0, Hf - H))
        m = m.index_fill(0, ego, 1.0)
        masks = [m]
        comm_rate = sent / total if total > 0 else conf.new_zeros(())
        return torch.cat(masks, 0).detach(), comm_rate.detach()
