"""Scope's context-aware information aggregation: the ego's current BEV features enhanced with its previous
frames (Yang et al., "Spatio-Temporal Domain Awareness for Multi-Agent Collaborative Perception", ICCV 2023;
the official module ``scope_modules/temporal_fusion_lstm.py``: ``TemporalFusion_lstm``, ``SpatialAttention_mtf``,
``SyncLSTM``, ``MotionLSTM``, ``STPN_MotionLSTM``).

Per sample, with frames ``[t, t-1, ..., t-K]`` of the ego's (shrunk) BEV map, all in the current ego frame:

1. temporal gate (:func:`temporal_gate`): a 7x7 conv over the channel-mean and channel-max of the current map
   plus those of the sum of the past maps gives a per-cell weight w; each past map becomes
   ``(1 - w) tanh(F_t) + w F_{t-k}``;
2. the current and the gated past maps are compressed to ``compressed_channels`` (two conv3x3 + BN + ReLU);
3. a convolutional LSTM (:func:`motion_lstm_step`, every gate a small two-level U-Net) runs from the oldest
   frame to the current one, its hidden state started at the oldest frame's map and its cell state at a
   learned map ``init_c``;
4. the last hidden state is expanded back to the input channels (two conv3x3 + BN + ReLU).

The learned maps (``init_c`` and the gate biases) have the size of the BEV grid, so the module is tied to the
grid it was built for (``height`` x ``width``).
"""
from __future__ import annotations

import math
from typing import Tuple

import torch
import torch.nn as nn
import torch.nn.functional as F

from opencood_radar.errors import ModelConfigError
from opencood_radar.config.model_args import check_args

TEMPORAL_FUSION_KEYS = ["compressed_channels", "attention_kernel", "height", "width"]


def _conv_bn(c_in: int, c_out: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1), nn.BatchNorm2d(c_out), nn.ReLU())


def temporal_gate(current: torch.Tensor, past: torch.Tensor, conv: nn.Conv2d) -> torch.Tensor:
    """Scope, context-aware information aggregation: the gate between the current map and each past map
    (official ``SpatialAttention_mtf``).

    ``current`` (1, C, H, W) the ego's map at t, ``past`` (K, C, H, W) its maps at t-1 .. t-K (current frame);
    ``conv`` Conv2d(2 -> 1). With d(X) = [mean_c X, max_c X] (1, 2, H, W):
    ``w = sigmoid(conv(d(F_t) + d(sum_k F_{t-k})))`` (1, 1, H, W) and the result (K, C, H, W) is
    ``(1 - w) * tanh(F_t) + w * F_{t-k}`` for every k."""
    def desc(x):
        return torch.cat([x.mean(dim=1, keepdim=True), x.max(dim=1, keepdim=True)[0]], dim=1)

    w = torch.sigmoid(conv(desc(current) + desc(past.sum(dim=0, keepdim=True))))
    return (1.0 - w) * torch.tanh(current) + w * past


class STPN(nn.Module):
    """The gate network of Scope's motion LSTM (official ``STPN_MotionLSTM``): a two-level U-Net on C channels,
    conv3x3 s2 (C -> 2C) + conv3x3, conv3x3 s2 (2C -> 4C) + conv3x3, up x2 and concat with level 1 -> two
    conv3x3 (6C -> 2C), up x2 and concat with the input -> two conv3x3 (3C -> C); every conv + BN + ReLU."""

    def __init__(self, channels: int):
        super().__init__()
        c = int(channels)
        self.down1 = nn.Sequential(_conv_bn(c, 2 * c, 2), _conv_bn(2 * c, 2 * c))
        self.down2 = nn.Sequential(_conv_bn(2 * c, 4 * c, 2), _conv_bn(4 * c, 4 * c))
        self.up1 = nn.Sequential(_conv_bn(6 * c, 2 * c), _conv_bn(2 * c, 2 * c))
        self.up2 = nn.Sequential(_conv_bn(3 * c, c), _conv_bn(c, c))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(N, C, H, W) -> (N, C, H, W) (any H, W: the up-sampling goes back to the skip's size)."""
        x1 = self.down1(x)
        x2 = self.down2(x1)
        y = self.up1(torch.cat([F.interpolate(x2, size=x1.shape[-2:], mode="nearest"), x1], dim=1))
        return self.up2(torch.cat([F.interpolate(y, size=x.shape[-2:], mode="nearest"), x], dim=1))


def motion_lstm_step(x: torch.Tensor, h: torch.Tensor, c: torch.Tensor, U: nn.ModuleDict, V: nn.ModuleDict,
                     b: nn.ParameterDict) -> Tuple[torch.Tensor, torch.Tensor]:
    """Scope, context-aware information aggregation: one step of the convolutional motion LSTM (official
    ``MotionLSTM.forward``). ``x`` the frame's compressed map, ``h`` / ``c`` hidden and cell state, all
    (1, C', H, W); ``U`` / ``V`` the gate networks on the input and on the hidden state, ``b`` the per-cell biases:

    ``i = sigmoid(U_i x + V_i h + b_i)``, ``f = sigmoid(U_f x + V_f h + b_f)``, ``g = tanh(U_c x + V_c h + b_c)``,
    ``o = sigmoid(U_o x + V_o x + b_o)`` (the official output gate applies V_o to the input, not to h; kept),
    ``c' = f c + i g``, ``h' = o tanh(c')``. Returns ``(h', c')``."""
    i = torch.sigmoid(U["i"](x) + V["i"](h) + b["i"])
    f = torch.sigmoid(U["f"](x) + V["f"](h) + b["f"])
    g = torch.tanh(U["c"](x) + V["c"](h) + b["c"])
    o = torch.sigmoid(U["o"](x) + V["o"](x) + b["o"])
    c_new = f * c + i * g
    return o * torch.tanh(c_new), c_new


class ContextAwareTemporal(nn.Module):
    """Scope's temporal module (official ``TemporalFusion_lstm`` with its ``SyncLSTM``).

    Args:
        channels: C of the maps (the shrink output).
        height, width: the map's grid (the learned ``init_c`` and gate biases have this size).
        compressed_channels: C' of the LSTM (official: 64); must divide into C (C / C' >= 1).
        attention_kernel: kernel of the temporal gate's conv (official: 7).
    """

    def __init__(self, channels: int, height: int, width: int, compressed_channels: int = 64,
                 attention_kernel: int = 7):
        super().__init__()
        C, Cc = int(channels), int(compressed_channels)
        if Cc < 1 or Cc > C:
            raise ModelConfigError(f"model.args.fusion_args.temporal_fusion.compressed_channels: expected 1 .. {C} "
                                   f"(the map's channels), got {compressed_channels!r}")
        k = int(attention_kernel)
        if k < 1 or k % 2 == 0:
            raise ModelConfigError(f"model.args.fusion_args.temporal_fusion.attention_kernel: expected an odd "
                                   f"integer >= 1, got {attention_kernel!r}")
        self.channels, self.compressed, self.hw = C, Cc, (int(height), int(width))
        self.gate_conv = nn.Conv2d(2, 1, k, padding=k // 2, bias=False)
        self.compress = None
        self.expand = None
        if Cc != C:
            mid = int(math.sqrt(C / Cc)) * Cc  # official: ratio = int(sqrt(C / C')) x C'
            self.compress = nn.Sequential(_conv_bn(C, mid), _conv_bn(mid, Cc))
            self.expand = nn.Sequential(_conv_bn(Cc, mid), _conv_bn(mid, C))
        self.U = nn.ModuleDict({g: STPN(Cc) for g in "ifco"})
        self.V = nn.ModuleDict({g: STPN(Cc) for g in "ifco"})
        H, W = self.hw
        self.b = nn.ParameterDict({g: nn.Parameter(torch.zeros(1, Cc, H, W)) for g in "ifco"})
        self.init_c = nn.Parameter(torch.rand(Cc, H, W))

    @classmethod
    def from_config(cls, cfg, channels: int, hw, where: str = "model.args.fusion_args.temporal_fusion"):
        c = check_args(cfg or {}, where, TEMPORAL_FUSION_KEYS)
        for key, v in (("height", hw[0]), ("width", hw[1])):
            if c.get(key) is not None and int(c[key]) != int(v):
                raise ModelConfigError(f"{where}.{key}: {c[key]} but the shrunk BEV map is {hw[0]} x {hw[1]} "
                                       "(height x width) for this lidar_range / voxel_size; leave it out or set that")
        return cls(channels, hw[0], hw[1], c.get("compressed_channels", 64), c.get("attention_kernel", 7))

    def forward_sample(self, frames: torch.Tensor) -> torch.Tensor:
        """One sample: ``frames`` (K + 1, C, H, W) = the ego's maps at ``[t, t-1, ..., t-K]`` (current frame);
        returns the temporally enhanced current map (1, C, H, W)."""
        if tuple(frames.shape[-2:]) != self.hw or frames.shape[1] != self.channels:
            raise ValueError(f"ContextAwareTemporal: expected maps (K+1, {self.channels}, {self.hw[0]}, "
                             f"{self.hw[1]}), got {tuple(frames.shape)}")
        cur, past = frames[:1], frames[1:]
        x = torch.cat([cur, temporal_gate(cur, past, self.gate_conv)], dim=0)
        if self.compress is not None:
            x = self.compress(x)
        h, c = x[-1:], self.init_c[None]
        for i in range(x.shape[0] - 2, -1, -1):  # oldest past frame -> the current one
            h, c = motion_lstm_step(x[i:i + 1], h, c, self.U, self.V, self.b)
        return self.expand(h) if self.expand is not None else h

    def forward(self, current: torch.Tensor, past: torch.Tensor) -> torch.Tensor:
        """``current`` (B, C, H, W) the ego maps at t, ``past`` (B, K, C, H, W) at t-1 .. t-K -> (B, C, H, W).
        Runs sample by sample (the batch norms see one sample's frames, as in the official code)."""
        return torch.cat([self.forward_sample(torch.cat([current[b:b + 1], past[b]], 0))
                          for b in range(current.shape[0])], dim=0)
