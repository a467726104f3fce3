"""Multi-stage mask-guided attention (paper §3.4): pre-fusion gate (Eq. 6), CBAM channel gate,
mask-guided spatial attention (Eq. 7-8).

Non-negative gains ``gamma >= 0`` (paper: "gamma_pre >= 0 learnable", "gamma >= 0") are stored as a
raw parameter and read through :func:`nonneg_gain`, a straight-through clamp: the forward value is
``max(raw, 0)`` (so ``gamma = 0`` is exactly representable and every gate is then exactly the
identity, bit for bit), while the backward pass hands ``dL/dgamma`` to ``raw`` unchanged everywhere,
so gradients reach the gain at 0 and a gain pushed below 0 can come back. (``relu(raw)`` would have
zero gradient at 0 and ``softplus`` can never be exactly 0.) All gains start at ``init_gamma`` = 0,
so a freshly built gate is the identity (ReZero-style residual start).
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from opencood_radar.errors import ModelConfigError


def nonneg_gain(raw: torch.Tensor) -> torch.Tensor:
    """``gamma = max(raw, 0)`` in the forward pass, identity gradient ``d gamma / d raw = 1``.

    Without autograd (inference, ``torch.no_grad``) this is the one kernel ``clamp``: the same value
    (``raw - (raw - max(raw, 0))`` is exactly ``max(raw, 0)`` in floating point), no straight-through graph.
    """
    if not (raw.requires_grad and torch.is_grad_enabled()):
        return raw.clamp(min=0.0)
    return raw - (raw - raw.clamp(min=0.0)).detach()


def residual_gain(gamma: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """``1 + gamma * w`` (the factor of Eq. (6), Eq. (8) and the channel gate) in two kernels, no temporary
    ``1 + ...`` copy (``(gamma * w) + 1`` in place, the same values)."""
    return (gamma * weights).add_(1.0)


def _check_mask(features: torch.Tensor, mask: torch.Tensor, who: str) -> None:
    if mask.dim() != 4 or mask.shape[1] != 1 or mask.shape[0] != features.shape[0] or mask.shape[-2:] != features.shape[-2:]:
        raise ValueError(
            f"{who}: mask expected ({features.shape[0]}, 1, {features.shape[-2]}, {features.shape[-1]}) to match the "
            f"features {tuple(features.shape)}, got {tuple(mask.shape)} (use DopplerMask.resample)"
        )


def _init_raw(init_gamma: float, who: str) -> nn.Parameter:
    if not float(init_gamma) >= 0:
        raise ModelConfigError(f"{who}.init_gamma: expected >= 0, got {init_gamma}")
    return nn.Parameter(torch.tensor(float(init_gamma)))


def pre_fusion_gating(S: torch.Tensor, M: torch.Tensor, gamma_pre: torch.Tensor) -> torch.Tensor:
    """Eq. (6): ``S <- S ⊙ (1 + gamma_pre * M~)``.

    ``S`` (N, C, H, W) BEV features, ``M~`` (N, 1, H, W) dilated Doppler mask in [0, 1] (broadcast
    over channels), ``gamma_pre >= 0`` scalar.
    """
    return S * residual_gain(gamma_pre, M)


def attention_map(pooled_and_mask: torch.Tensor, conv: nn.Module, norm: nn.Module) -> torch.Tensor:
    """Eq. (7): ``A = sigma(Norm(Conv7x7([AvgPool_c(F), MaxPool_c(F), M~])))``.

    Reads (N, 3, H, W) = channel-average, channel-max of ``F`` and ``M~``; writes ``A`` (N, 1, H, W) in (0, 1).
    """
    return torch.sigmoid(norm(conv(pooled_and_mask)))


def residual_spatial_weighting(F_: torch.Tensor, A: torch.Tensor, gamma: torch.Tensor) -> torch.Tensor:
    """Eq. (8): ``F^ = F ⊙ (1 + gamma * A)``, ``gamma >= 0``. ``F`` (N, C, H, W), ``A`` (N, 1, H, W)."""
    return F_ * residual_gain(gamma, A)


class PreFusionGate(nn.Module):
    """Pre-fusion residual gating, Eq. (6), with learnable ``gamma_pre >= 0`` (see module docstring)."""

    def __init__(self, init_gamma: float = 0.0):
        super().__init__()
        self.gamma_raw = _init_raw(init_gamma, "pre_fusion_gate")

    @property
    def gamma(self) -> torch.Tensor:
        return nonneg_gain(self.gamma_raw)

    def forward(self, S: torch.Tensor, M: torch.Tensor) -> torch.Tensor:
        """Reads ``S`` (N, C, H, W) BEV features, ``M`` (N, 1, H, W) Doppler mask in [0, 1] at S's
        resolution. Writes (N, C, H, W). ``out_channels`` is that of ``S`` (unchanged)."""
        _check_mask(S, M, "PreFusionGate")
        return pre_fusion_gating(S, M.to(S.dtype), self.gamma)

    def forward_pillars(self, pillar_features: torch.Tensor, coords: torch.Tensor, M: torch.Tensor) -> torch.Tensor:
        """Eq. (6) applied to the pillars before the BEV scatter: the same result as :meth:`forward` on the
        scattered map (``S`` is zero outside pillar cells, where ``S * (1 + g M)`` stays zero), at the cost of
        K pillars instead of C x H x W cells. Reads ``pillar_features`` (K, C), ``coords`` (K, 4)
        [b, z, y, x] voxel indices, ``M`` (N, 1, ny, nx) at the scatter's resolution. Writes (K, C)."""
        c = coords.long()
        H, W = M.shape[-2:]
        m = M.reshape(-1).index_select(0, (c[:, 0] * H + c[:, 2]) * W + c[:, 3])  # M[b, 0, y, x], one gather
        return pre_fusion_gating(pillar_features, m[:, None].to(pillar_features.dtype), self.gamma)


class ChannelGate(nn.Module):
    """CBAM-style channel gate (§3.4): ``w = sigmoid(MLP(AvgPool(F)) + MLP(MaxPool(F)))`` with a
    shared MLP ``C -> C/reduction -> C``, applied residually ``F * (1 + g * w)`` with learnable
    ``g >= 0``. Design choice: the paper gives no formula for this stage; the residual form with a
    zero-initialised gain (instead of CBAM's plain ``F * w``) keeps the pretrained/plain path
    exactly intact at ``g = 0`` like the other two gates.
    """

    def __init__(self, channels: int, reduction: int = 16, init_gamma: float = 0.0):
        super().__init__()
        channels, reduction = int(channels), int(reduction)
        if channels < 1 or reduction < 1:
            raise ModelConfigError(f"channel_gate: channels and reduction must be >= 1, got {channels}, {reduction}")
        hidden = max(channels // reduction, 1)
        self.mlp = nn.Sequential(nn.Linear(channels, hidden), nn.ReLU(), nn.Linear(hidden, channels))
        self.gamma_raw = _init_raw(init_gamma, "channel_gate")
        self.channels = channels
        self.out_channels = channels

    @property
    def gamma(self) -> torch.Tensor:
        return nonneg_gain(self.gamma_raw)

    def channel_weights(self, F_: torch.Tensor) -> torch.Tensor:
        """CBAM channel attention: (N, C, H, W) -> (N, C, 1, 1) in (0, 1). The shared MLP runs once on the
        stacked (2N, C) average and max descriptors (one pass instead of two)."""
        n = F_.shape[0]
        both = self.mlp(torch.cat([F_.mean(dim=(2, 3)), F_.amax(dim=(2, 3))], 0))
        return torch.sigmoid_(both[:n] + both[n:]).unsqueeze(-1).unsqueeze(-1)

    def forward(self, F_: torch.Tensor) -> torch.Tensor:
        """Reads (N, C, H, W) BEV features; writes (N, C, H, W) = ``F * (1 + g * w)``."""
        if F_.dim() != 4 or F_.shape[1] != self.channels:
            raise ValueError(f"ChannelGate: expected (N, {self.channels}, H, W), got {tuple(F_.shape)}")
        return F_ * residual_gain(self.gamma, self.channel_weights(F_))


class MaskSpatialAttention(nn.Module):
    """Residual mask-guided spatial attention, Eq. (7)-(8); ``norm`` in ``'bn' | 'gn' | 'none'``
    (``gn`` = GroupNorm(1, 1): per-sample normalisation over the map)."""

    def __init__(self, kernel_size: int = 7, norm: str = "bn", init_gamma: float = 0.0):
        super().__init__()
        kernel_size = int(kernel_size)
        if kernel_size < 1 or kernel_size % 2 == 0:
            raise ModelConfigError(f"spatial_attention.kernel_size: expected an odd size >= 1, got {kernel_size}")
        if norm == "bn":
            self.norm = nn.BatchNorm2d(1)
        elif norm == "gn":
            self.norm = nn.GroupNorm(1, 1)
        elif norm == "none":
            self.norm = nn.Identity()
        else:
            raise ModelConfigError(f"spatial_attention.norm: expected 'bn', 'gn' or 'none', got {norm!r}")
        self.conv = nn.Conv2d(3, 1, kernel_size, padding=kernel_size // 2, bias=(norm == "none"))
        self.gamma_raw = _init_raw(init_gamma, "spatial_attention")

    @property
    def gamma(self) -> torch.Tensor:
        return nonneg_gain(self.gamma_raw)

    def attention(self, F_: torch.Tensor, M: torch.Tensor) -> torch.Tensor:
        """``A`` of Eq. (7): (N, C, H, W), (N, 1, H, W) -> (N, 1, H, W)."""
        x = torch.cat([F_.mean(dim=1, keepdim=True), F_.amax(dim=1, keepdim=True), M.to(F_.dtype)], dim=1)
        return attention_map(x, self.conv, self.norm)

    def forward(self, F_: torch.Tensor, M: torch.Tensor) -> torch.Tensor:
        """Reads ``F`` (N, C, H, W) fused BEV features, ``M`` (N, 1, H, W) Doppler mask at F's
        resolution. Writes ``F^`` (N, C, H, W), Eq. (8). Channels unchanged."""
        _check_mask(F_, M, "MaskSpatialAttention")
        return residual_spatial_weighting(F_, self.attention(F_, M), self.gamma)
