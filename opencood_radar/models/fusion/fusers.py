"""Agent fusers: the public, registered per-location fusion of the agents' ego-aligned BEV features.

A fuser is the part of a cooperative model that turns "every agent's features, already warped onto the
ego's grid" into "the ego's fused features". The framework (:class:`~.where2comm_fusion.Where2commFusion`)
does everything around it: the communication (which cells each collaborator sends), the warping of the
features, the send masks and the Doppler masks onto the ego grid, the multi-scale loop and the volume
count. The full contract is written in ``docs/extending.md``; :func:`opencood_radar.testing.check_fuser`
checks it for any fuser class.

Registering a fuser::

    from opencood_radar.registry import FUSERS
    from opencood_radar.models.fusion.fusers import Fuser

    @FUSERS.register("my_fuser")
    class MyFuser(Fuser):
        def forward(self, inputs):            # inputs: FuserInputs
            x, valid = inputs.padded()        # (B, L, C, H, W), (B, L, 1, H, W) bool
            ...
            return fused                      # (B, self.out_channels, H, W)

and selecting it in a hypes YAML: ``model.args.fusion_args.fuser: {core_method: my_fuser, args: {...}}``.

Built-in fusers (all keep every invariant of the contract):

==============  ============================================================================================
``where2comm``  Where2comm's per-location attention over agents (the default, the models of the paper)
``att_fuse``    OpenCOOD's AttFuse self-attention (same attention; the AttFuse baseline differs by model
                settings: single scale, no selection: ``hypes_yaml/*/where2comm_*_attfuse.yaml``)
``fcooper``     F-Cooper's element-wise maxout over agents
``s_adafusion`` S-AdaFusion (Qiao & Zulkernine, WACV 2023): max and mean over agents stacked as two
                3D-conv input channels, Conv3d(2 -> 1, 3x3x3) + ReLU
==============  ============================================================================================
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional, Sequence, Tuple, Union

import torch
import torch.nn as nn

from opencood_radar.errors import ModelConfigError
from opencood_radar.registry import FUSERS
from opencood_radar.config.model_args import LEGACY_AGG_MODES, check_args


def as_lengths(record_len: Union[torch.Tensor, Sequence[int]]) -> List[int]:
    """``record_len`` as a Python list of ints.

    A list or tuple (what the collate gives) is used as is: no device read. A tensor is read once
    (one host sync; pass a list to avoid it).
    """
    if isinstance(record_len, torch.Tensor):
        return [int(v) for v in record_len.reshape(-1).tolist()]
    return [int(v) for v in record_len]


def agent_slots(lens: Sequence[int]) -> Tuple[List[int], List[int]]:
    """For N = sum(lens) agents: (sample index, slot within the sample) of each, slot 0 = the ego."""
    b_idx, slot = [], []
    for b, n in enumerate(lens):
        b_idx.extend([b] * n)
        slot.extend(range(n))
    return b_idx, slot


def ego_rows(x: torch.Tensor, record_len) -> torch.Tensor:
    """The ego's row of every sample: x (N, ...) -> (B, ...) (one index, no loop)."""
    lens = as_lengths(record_len)
    idx = torch.as_tensor([sum(lens[:b]) for b in range(len(lens))], dtype=torch.long, device=x.device)
    return x.index_select(0, idx)


@dataclass
class FuserInputs:
    """What a fuser reads (one feature level). N = sum(record_len) agents, each sample's agents contiguous,
    its ego first; all maps are on the EGO's grid (already warped; cells a collaborator does not cover are
    zero and unsent).

    Attributes:
        features: (N, C, H, W) ego-aligned per-agent BEV features.
        record_len: agents per sample (Python ints; B = len(record_len)).
        comm_mask: (N, 1, H, W) in {0, 1}: 1 where the agent's message holds that cell (each ego row all
            ones). Features at 0 cells are zero and carry no information; a fuser must ignore them.
        pairwise_t_matrix: (B, L, L, 4, 4) metric frame transforms ``[b, i, j]`` = agent i -> agent j (the
            warping is already done; for fusers that need geometry, e.g. distances), or None.
        doppler_mask: (N, 1, H, W) ego-aligned Doppler masks in [0, 1] (zero where not sent), or None.
        modality: (N, K) bool: which sensor modality each agent has (``modality_names`` names the K
            columns; all True when the batch does not say).
        modality_names: names of the columns of ``modality`` (e.g. ``("lidar", "radar")``).
        level: index of the feature level (multi-scale fusion calls the fuser of each level).
    """

    features: torch.Tensor
    record_len: List[int]
    comm_mask: torch.Tensor
    pairwise_t_matrix: Optional[torch.Tensor] = None
    doppler_mask: Optional[torch.Tensor] = None
    modality: Optional[torch.Tensor] = None
    modality_names: Tuple[str, ...] = ()
    level: int = 0
    _cache: Dict[str, Any] = field(default_factory=dict, repr=False)

    @property
    def batch_size(self) -> int:
        return len(self.record_len)

    @property
    def max_agents(self) -> int:
        return max(self.record_len) if self.record_len else 0

    def groups(self) -> List[torch.Tensor]:
        """Per-sample views ``[(L_b, C, H, W), ...]`` of ``features`` (ego first)."""
        return list(torch.split(self.features, self.record_len, dim=0))

    def padded(self) -> Tuple[torch.Tensor, torch.Tensor]:
        """``(x, valid)``: x (B, L, C, H, W) with L = max(record_len) (missing agents zero) and valid
        (B, L, 1, H, W) bool = the agent exists and sent that cell. Built with one index copy (no loop over
        samples, no device read)."""
        if "padded" not in self._cache:
            x = self.features
            N, C, H, W = x.shape
            B, L = self.batch_size, self.max_agents
            sent = self.comm_mask > 0.5
            if all(n == L for n in self.record_len):  # every sample full: a view, no copy
                xp, vp = x.view(B, L, C, H, W), sent.view(B, L, 1, H, W).clone()
            else:
                b_idx, slot = agent_slots(self.record_len)
                flat = torch.as_tensor([b * L + s for b, s in zip(b_idx, slot)], dtype=torch.long, device=x.device)
                xp = x.new_zeros((B * L, C, H, W)).index_copy(0, flat, x).view(B, L, C, H, W)
                vp = torch.zeros((B * L, 1, H, W), dtype=torch.bool, device=x.device)
                vp = vp.index_copy(0, flat, sent).view(B, L, 1, H, W)
            vp[:, 0] = True  # the ego always has its own map
            self._cache["padded"] = (xp, vp)
        return self._cache["padded"]


class Fuser(nn.Module):
    """Base class of a fuser: ``Fuser(in_channels, **args)``; ``forward(FuserInputs)`` returns the fused ego
    features (B, out_channels, H, W), or ``(fused, extras)`` with a dict of extra outputs (e.g.
    ``{"bytes_per_message": (N,) tensor}`` when the fuser sends something other than the masked features).

    ``lone_ego_identity``: set True when a lone ego's output equals its input (parameter-free fusers such
    as attention and max); :func:`opencood_radar.testing.check_fuser` then checks that too.
    """

    lone_ego_identity = False

    def __init__(self, in_channels: int, **args: Any):
        super().__init__()
        if args:
            raise ModelConfigError(f"{type(self).__name__}: unknown fuser arg(s) {', '.join(sorted(args))}")
        self.in_channels = int(in_channels)
        self.out_channels = int(in_channels)

    def forward(self, inputs: FuserInputs):  # pragma: no cover - abstract
        raise NotImplementedError


def ego_attention_scores(q: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
    """Where2comm/AttFuse attention logits of the ego query: ``(q / sqrt(C)) . k`` per cell, in fp32.

    Reads q (B, C, P) the ego's features, k (B, L, C, P) every agent's; returns (B, L, P) fp32. The scale is
    applied before the product (no fp16 overflow of ``q . k`` under autocast).
    """
    C = q.shape[1]
    qs = q.float() * (1.0 / math.sqrt(C))
    return (k.float() * qs[:, None]).sum(dim=2)


def masked_agent_attention(x: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """softmax((Q / sqrt(C)) K^T) V over the agents at every cell, Q = the ego, K = V = every agent that sent
    the cell (unsent cells are left out of the softmax: a cell that was not sent was not received).

    Reads x (B, L, C, H, W), valid (B, L, 1, H, W) bool (the ego row all True). Returns (B, C, H, W) in x's
    dtype; the scores and the softmax are computed in fp32.
    """
    B, L, C, H, W = x.shape
    k = x.reshape(B, L, C, H * W)
    score = ego_attention_scores(k[:, 0], k)  # (B, L, P)
    score = score.masked_fill(~valid.reshape(B, L, H * W), float("-inf"))
    attn = torch.softmax(score, dim=1)
    out = (attn[:, :, None] * k.float()).sum(dim=1)
    return out.reshape(B, C, H, W).to(x.dtype)


@FUSERS.register("where2comm")
class Where2commAttentionFuser(Fuser):
    """Where2comm's per-location multi-agent attention (its ``AttenFusion``): at every cell, the ego's
    feature attends to the features of the agents that sent that cell, ``softmax(Q K^T / sqrt(C)) V``
    with Q = K = V = the features (no learnable parameters). Lone ego: the output is its input."""

    lone_ego_identity = True

    def forward(self, inputs: FuserInputs) -> torch.Tensor:
        x, valid = inputs.padded()
        return masked_agent_attention(x, valid)


@FUSERS.register("att_fuse")
class AttFuseFuser(Where2commAttentionFuser):
    """OpenCOOD's AttFuse (Xu et al., ICRA 2022, "OPV2V"): scaled dot-product self-attention across the
    agents at every cell, the ego's row kept. The attention is the same as Where2comm's; the AttFuse model
    fuses once at the single-scale backbone output and sends every cell (its YAMLs set that)."""


@FUSERS.register("fcooper")
class FCooperFuser(Fuser):
    """F-Cooper's maxout fusion (Chen et al., SEC 2019): element-wise maximum over the agents that sent the
    cell. Lone ego: the output is its input."""

    lone_ego_identity = True

    def forward(self, inputs: FuserInputs) -> torch.Tensor:
        x, valid = inputs.padded()
        return x.masked_fill(~valid, float("-inf")).max(dim=1).values


def masked_max_and_mean(x: torch.Tensor, valid: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
    """Per-cell max and mean over the agents that sent the cell: x (B, L, C, H, W), valid (B, L, 1, H, W)
    -> two (B, C, H, W) maps (the ego always counts, so no cell is empty)."""
    xmax = x.masked_fill(~valid, float("-inf")).max(dim=1).values
    v = valid.to(x.dtype)
    xmean = (x * v).sum(dim=1) / v.sum(dim=1).clamp(min=1.0)
    return xmax, xmean


@FUSERS.register("s_adafusion")
class SAdaFusionFuser(Fuser):
    """S-AdaFusion (Qiao & Zulkernine, "Adaptive Feature Fusion for Cooperative Perception using LiDAR Point
    Clouds", WACV 2023): the agents' features are reduced by max- and average-pooling over the agent axis;
    the two maps are stacked as the two input channels of a 3D convolution over (C, H, W),
    ``Conv3d(2 -> 1, kernel 3, padding 1)`` + ReLU, whose single output channel is the fused map
    (the pooling counts only the agents that sent the cell). Args: ``kernel_size`` (odd, default 3)."""

    def __init__(self, in_channels: int, kernel_size: int = 3):
        super().__init__(in_channels)
        k = int(kernel_size)
        if k < 1 or k % 2 == 0:
            raise ModelConfigError(f"fusion_args.fuser.args.kernel_size: expected an odd integer >= 1, got {kernel_size!r}")
        self.conv3d = nn.Conv3d(2, 1, k, stride=1, padding=k // 2)
        self.relu = nn.ReLU()

    def forward(self, inputs: FuserInputs) -> torch.Tensor:
        x, valid = inputs.padded()
        xmax, xmean = masked_max_and_mean(x, valid)
        return self.relu(self.conv3d(torch.stack([xmax, xmean], dim=1))).squeeze(1)


#: old ``agg_operator.mode`` values -> fuser names (the old schema is still read)


def import_fuser_module(module: str, where: str = "fusion_args.fuser.module") -> None:
    """Import a user's module whose ``@FUSERS.register`` decorators add fusers (``fuser.module`` in a YAML)."""
    import importlib

    try:
        importlib.import_module(module)
    except (ImportError, TypeError, ValueError) as e:  # TypeError: a relative name ('.x') without a package
        raise ModelConfigError(f"{where}: cannot import {module!r} ({e}); is it installed or on PYTHONPATH?") from None


def fuser_spec_from_config(fusion_args: dict, where: str) -> Tuple[str, dict]:
    """``(name, args)`` from ``fusion_args.fuser: {core_method, args, module}`` or the old ``agg_operator: {mode}``.

    ``module`` (optional) is imported first: a user's package that registers its fuser.

    Both may be given only if they agree. Unknown names raise :class:`RegistryError` listing the fusers.
    """
    new, old = fusion_args.get("fuser"), fusion_args.get("agg_operator")
    name = args = None
    if new is not None:
        f = check_args(new, f"{where}.fuser", ["core_method", "args", "module"], ["core_method"])
        name, args = str(f["core_method"]), dict(f.get("args") or {})
        if f.get("module"):
            import_fuser_module(str(f["module"]), f"{where}.fuser.module")
    if old is not None:
        o = check_args(old, f"{where}.agg_operator", ["mode", "feature_dim"], ["mode"])
        mode = o["mode"]
        if mode not in LEGACY_AGG_MODES:
            raise ModelConfigError(
                f"{where}.agg_operator.mode: unknown operator {mode!r}; known: {', '.join(LEGACY_AGG_MODES)} "
                f"(or use {where}.fuser.core_method with one of: {', '.join(FUSERS.names())})")
        legacy = LEGACY_AGG_MODES[mode]
        if name is not None and FUSERS.get_core_method(name) is not FUSERS.get(legacy):
            raise ModelConfigError(
                f"{where}: fuser.core_method {name!r} and agg_operator.mode {mode!r} disagree; give one of them")
        if name is None:
            name, args = legacy, {}
    if name is None:
        raise ModelConfigError(f"{where}: missing fuser (fuser: {{core_method: NAME}}; known: {', '.join(FUSERS.names())})")
    return name, args


def build_fuser(name: str, args: Optional[dict], in_channels: int, where: str = "fusion_args.fuser") -> Fuser:
    """``FUSERS[name](in_channels, **args)`` (OpenCOOD's core_method rule: case and underscores ignored)."""
    cls = FUSERS.get_core_method(name)
    try:
        return cls(int(in_channels), **dict(args or {}))
    except TypeError as e:
        raise ModelConfigError(f"{where}.args: {cls.__name__} does not take {sorted((args or {}))}: {e}") from None
