"""Parts shared by the two cooperative detector families (Where2comm-style and BM2CP-style).

``PillarBranch``: PillarVFE (LiDAR) or RadarPillarVFE -> scatter -> BEV map.
``CollaborativeBEVPipeline``: (pre-fusion gate) -> BEV backbone -> (channel gate) -> shrink ->
(channel gate) -> (mask spatial attention) -> single-agent head -> Where2comm communication and
fusion -> (same gates) -> head. Where the channel gate sits is the one difference between the
families (paper §3.5: after the compression in Where2comm, inside the backbone in BM2CP).
"""
from __future__ import annotations

from typing import Optional, Sequence

import torch
import torch.nn as nn
import torch.nn.functional as F

from ..bev.build_bev_backbone import build_bev_backbone
from ..bev.downsample_conv import DownsampleConv
from ..bev.point_pillar_scatter import PointPillarScatter
from ..doppler import ChannelGate, DopplerMask, MaskSpatialAttention, PreFusionGate
from ..heads import AnchorHead
from ..vfe import PillarVFE, RadarPillarVFE
from opencood_radar.config.radar_schema import radar_feature_dim
from opencood_radar.config.grid import compute_grid_size
from opencood_radar.errors import ConfigError, ModelConfigError
from opencood_radar.config.model_args import as_float_list, as_int_list, check_args, rename_deprecated_keys
from .communication import regroup
from ..debug_mode import debug_checks
from .fusers import as_lengths
from .where2comm_fusion import Where2commFusion

LIDAR_POINT_FEATURES = 4  # x, y, z, intensity
ATTENTION_KEYS = ["pre_fusion_gate", "channel_gate", "spatial_attention"]
#: old attention key names (PointPillarRadar's former schema) -> the one vocabulary
ATTENTION_RENAMES = {"pre_fusion": "pre_fusion_gate", "channel": "channel_gate", "spatial": "spatial_attention"}


def grid_size_from_range(voxel_size: Sequence[float], lidar_range: Sequence[float], where: str) -> list:
    """(nx, ny, nz) by :func:`opencood_radar.config.grid.compute_grid_size` (the one grid-size function; note the
    (voxel, range) argument order of this alias), errors naming ``where``."""
    v = as_float_list(voxel_size, f"{where}.voxel_size", 3)
    r = as_float_list(lidar_range, f"{where}.lidar_range", 6)
    try:
        g = [int(x) for x in compute_grid_size(r, v)]
    except ConfigError as exc:
        raise ModelConfigError(f"{where}: lidar_range {r} and voxel_size {v}: {exc}") from exc
    return g


class PillarBranch(nn.Module):
    """One point-cloud modality to a BEV map: ``{pillar_vfe, point_pillar_scatter}`` section.

    ``kind`` is ``lidar`` (PillarVFE, 4 features, reads ``processed_lidar``) or ``radar``
    (RadarPillarVFE, 8 features, reads ``processed_radar``). ``point_pillar_scatter.grid_size`` may be
    left out (then taken from the range); if present it must equal the range's grid.
    """

    def __init__(self, cfg: dict, kind: str, voxel_size, lidar_range, where: str):
        super().__init__()
        c = check_args(cfg, where, ["pillar_vfe", "point_pillar_scatter"], ["pillar_vfe", "point_pillar_scatter"])
        grid = grid_size_from_range(voxel_size, lidar_range, "model.args")
        sc = check_args(c["point_pillar_scatter"], f"{where}.point_pillar_scatter", ["num_features", "grid_size"], ["num_features"])
        if sc.get("grid_size") is not None and as_int_list(sc["grid_size"], f"{where}.point_pillar_scatter.grid_size", 3) != grid:
            raise ModelConfigError(
                f"{where}.point_pillar_scatter.grid_size: {sc['grid_size']} disagrees with lidar_range/voxel_size grid {grid}")
        if kind == "lidar":
            self.vfe = PillarVFE.from_config(c["pillar_vfe"], LIDAR_POINT_FEATURES, voxel_size, lidar_range)
            self.input_key = "processed_lidar"
        elif kind == "radar":
            self.vfe = RadarPillarVFE.from_config(c["pillar_vfe"], radar_feature_dim(), voxel_size, lidar_range)
            self.input_key = "processed_radar"
        else:
            raise ModelConfigError(f"{where}: kind must be 'lidar' or 'radar', got {kind!r}")
        if int(sc["num_features"]) != self.vfe.out_channels:
            raise ModelConfigError(
                f"{where}.point_pillar_scatter.num_features: {sc['num_features']} but pillar_vfe gives {self.vfe.out_channels}")
        self.scatter = PointPillarScatter(self.vfe.out_channels, grid)
        self.grid_size = grid
        self.out_channels = self.scatter.out_channels

    def forward(self, batch: dict, n_cav: int) -> torch.Tensor:
        """Reads ``batch[input_key]``: voxel_features (M, P, 4|8), voxel_num_points (M,), voxel_coords (M, 4)
        [cav_idx, z, y, x]; writes the BEV map (n_cav, C * nz, ny, nx) in each CAV's (or, with
        ``proj_first``, the ego's) LiDAR frame."""
        feats, coords = self.pillars(batch)
        return self.scatter(feats, coords, n_cav)

    def pillars(self, batch: dict):
        """Reads ``batch[input_key]`` (as :meth:`forward`); writes the pillar features (M, C) before the
        scatter and their ``voxel_coords`` (M, 4) [cav_idx, z, y, x]."""
        if self.input_key not in batch:
            raise KeyError(f"batch: missing {self.input_key!r} (the model's modality needs it; have {sorted(batch)})")
        p = batch[self.input_key]
        return self.vfe(p["voxel_features"], p["voxel_num_points"], p["voxel_coords"]), p["voxel_coords"]


def pillar_branches(args: dict, voxel_size, lidar_range) -> nn.ModuleDict:
    """``{lidar, radar}`` :class:`PillarBranch` es for the ``lidar_pillar`` / ``radar_pillar`` sections of
    ``model.args`` that are present and not null (errors name ``model.args.<section>``)."""
    branches = nn.ModuleDict()
    for key, kind in (("lidar_pillar", "lidar"), ("radar_pillar", "radar")):
        if args.get(key) is not None:
            branches[kind] = PillarBranch(args[key], kind, voxel_size, lidar_range, f"model.args.{key}")
    return branches


def scatter_pillars_into(canvas: torch.Tensor, pillar_features: torch.Tensor, coords: torch.Tensor,
                         channel_offset: int, nz: int) -> torch.Tensor:
    """Write pillars into channels ``[channel_offset * nz, (channel_offset + C) * nz)`` of a preallocated BEV
    canvas, in :class:`PointPillarScatter`'s layout (channel ``c * nz + z`` of a modality holds feature ``c`` of
    z slice ``z``), so that several modalities share one map without a ``torch.cat`` copy.

    Reads ``canvas`` (N, C_total * nz, H, W) with H >= ny, W >= nx (a padded canvas is fine; cells beyond the
    grid stay as they are), ``pillar_features`` (M, C), ``coords`` (M, 4) int [cav_idx, z, y, x] (unique
    cells). Writes ``canvas`` in place (autograd-tracked) and returns it.
    """
    n, ch, h, w = canvas.shape
    C = pillar_features.shape[1]
    if pillar_features.dim() != 2 or coords.shape != (pillar_features.shape[0], 4):
        raise ValueError(f"scatter_pillars_into: expected pillar_features (M, C) and coords (M, 4), got "
                         f"{tuple(pillar_features.shape)} and {tuple(coords.shape)}")
    if ch % nz or (channel_offset + C) * nz > ch:
        raise ValueError(f"scatter_pillars_into: channels {channel_offset}..{channel_offset + C} x nz={nz} do not "
                         f"fit a canvas of {ch} channels")
    c = coords.long()
    upper = c.new_tensor([n, nz, h, w])
    if debug_checks() and c.numel() and bool(((c < 0) | (c >= upper)).any()):
        raise ValueError(f"scatter_pillars_into: coords out of the canvas (N={n}, nz={nz}, H={h}, W={w}); "
                         f"max coords {c.max(dim=0).values.tolist()}")
    return _PillarWrite.apply(canvas, pillar_features.to(canvas.dtype), c[:, 0], c[:, 1], c[:, 2], c[:, 3],
                              int(channel_offset), int(nz))


def _modality_view(canvas: torch.Tensor, channel_offset: int, C: int, nz: int) -> torch.Tensor:
    """(N, nz, H, W, C) view of channels ``[channel_offset, channel_offset + C)`` of a modality (layout
    ``c * nz + z``): one row of C values per cell, so a write or a read indexes the M cells, not M x C."""
    n, ch, h, w = canvas.shape
    return canvas.view(n, ch // nz, nz, h, w).permute(0, 2, 3, 4, 1)[..., channel_offset: channel_offset + C]


class _PillarWrite(torch.autograd.Function):
    """:func:`scatter_pillars_into`'s write, in place, with its own backward: the gradient of the pillars is the
    canvas gradient read back at their cells, and the canvas gradient passes through unchanged. (Autograd's
    generic in-place rule would copy the whole canvas in the backward pass.) Passing the canvas gradient through
    unchanged is exact here because the cells written held constant zeros (each cell and channel is written
    once: unique cells, disjoint channel ranges per modality), so nothing upstream depends on the values
    replaced."""

    @staticmethod
    def forward(ctx, canvas, pillar_features, b, z, y, x, channel_offset, nz):
        _modality_view(canvas, channel_offset, pillar_features.shape[1], nz).index_put_((b, z, y, x), pillar_features)
        ctx.mark_dirty(canvas)
        ctx.save_for_backward(b, z, y, x)
        ctx.layout = (channel_offset, pillar_features.shape[1], nz)
        return canvas

    @staticmethod
    def backward(ctx, grad):
        b, z, y, x = ctx.saved_tensors
        g = None
        if ctx.needs_input_grad[1]:
            g = _modality_view(grad, *ctx.layout)[b, z, y, x]
        return grad, g, None, None, None, None, None, None


def modality_availability(batch: dict, kind: str, n_agents: int, device=None) -> Optional[torch.Tensor]:
    """(N,) bool: which of the N agents carries sensor ``kind`` (``batch['modality_available'][kind]``, mixed
    fleets: docs/data.md), or None when the batch does not say (every agent has every sensor). A wrong
    length is a ValueError naming the key. A tensor stays on its device (``device``: moved there); a list or
    array becomes a tensor on ``device``, else on the CPU (never on torch's default device)."""
    avail = batch.get("modality_available")
    if not avail or avail.get(kind) is None:
        return None
    a = avail[kind]
    if isinstance(a, torch.Tensor):
        a = a.reshape(-1) if device is None else a.to(device).reshape(-1)
    else:
        a = torch.as_tensor(a, device="cpu" if device is None else device).reshape(-1)
    if a.shape[0] != n_agents:
        raise ValueError(f"batch['modality_available'][{kind!r}]: expected {n_agents} agents (sum(record_len)), "
                         f"got {a.shape[0]}")
    return a.to(torch.bool)


def mask_pillars_by_agent(features: torch.Tensor, coords: torch.Tensor, available: Optional[torch.Tensor]) -> torch.Tensor:
    """Zero the pillar features (M, C) of agents without the sensor: ``available`` (N,) bool indexed by each
    pillar's ``coords[:, 0]`` (its agent). None: unchanged. One gather and a multiply (no host sync)."""
    if available is None or features.shape[0] == 0:
        return features
    if not isinstance(available, torch.Tensor):
        available = torch.as_tensor(available, dtype=torch.bool, device=features.device)
    keep = available.to(features.device)[coords[:, 0].long()].to(features.dtype)
    return features * keep[:, None]


def agent_modality_table(batch: dict, names: Sequence[str], n_agents: int, device) -> Optional[torch.Tensor]:
    """(N, K) bool per-agent modality table for the fuser (columns ``names``), from ``batch['agent_modality']``
    when given, else from ``batch['modality_available']``; None when the batch says neither."""
    if batch.get("agent_modality") is not None:
        return batch["agent_modality"]
    cols = [modality_availability(batch, k, n_agents, device) for k in names]
    if all(c is None for c in cols):
        return None
    cols = [torch.ones(n_agents, dtype=torch.bool, device=device) if c is None else c for c in cols]
    return torch.stack([c.to(device) for c in cols], 1)


def build_doppler_mask(cfg: Optional[dict], grid_size) -> Optional[DopplerMask]:
    return None if cfg is None else DopplerMask.from_config(cfg, grid_size)


class AttentionStages(nn.Module):
    """The three optional Doppler-guided stages (§3.4) from an ``attention`` section.

    ``{pre_fusion_gate: {init_gamma}, channel_gate: {reduction, init_gamma}, spatial_attention:
    {kernel_size, norm, init_gamma}}``; a missing sub-section leaves that stage out.
    """

    def __init__(self, cfg: Optional[dict], pre_channels: int, gate_channels: int, where: str = "model.args.attention"):
        super().__init__()
        c = check_args(rename_deprecated_keys(cfg or {}, ATTENTION_RENAMES, where), where, ATTENTION_KEYS)
        self.pre = None
        self.channel = None
        self.spatial = None
        if c.get("pre_fusion_gate") is not None:
            p = check_args(c["pre_fusion_gate"], f"{where}.pre_fusion_gate", ["init_gamma"])
            self.pre = PreFusionGate(**p)
        if c.get("channel_gate") is not None:
            p = check_args(c["channel_gate"], f"{where}.channel_gate", ["reduction", "init_gamma"])
            self.channel = ChannelGate(gate_channels, **p)
        if c.get("spatial_attention") is not None:
            p = check_args(c["spatial_attention"], f"{where}.spatial_attention", ["kernel_size", "norm", "init_gamma"])
            self.spatial = MaskSpatialAttention(**p)

    @property
    def any(self) -> bool:
        return any(m is not None for m in (self.pre, self.channel, self.spatial))


class CollaborativeBEVPipeline(nn.Module):
    """BEV map of every CAV -> fused ego detections.

    Args:
        in_channels: channels of the BEV map given to :meth:`forward`.
        backbone_cfg, shrink_cfg (or None), fusion_cfg: OpenCOOD/Where2comm sections.
        attention_cfg: see :class:`AttentionStages` (None: plain model).
        channel_gate_at: ``shrink`` (Where2comm: after the compression) or ``backbone`` (BM2CP: on the
            backbone output, before the compression).
        anchor_number, voxel_size, lidar_range: geometry; the fusion's ``downsample_rate`` must be 1 for
            multi-scale and the backbone x shrink stride for single-scale (checked).
    """

    def __init__(self, in_channels: int, backbone_cfg: dict, shrink_cfg: Optional[dict], fusion_cfg: dict,
                 attention_cfg: Optional[dict], channel_gate_at: str, anchor_number: int, voxel_size, lidar_range,
                 where: str = "model.args"):
        super().__init__()
        if channel_gate_at not in ("shrink", "backbone"):
            raise ValueError(f"channel_gate_at must be 'shrink' or 'backbone', got {channel_gate_at!r}")
        self.backbone = build_bev_backbone(backbone_cfg, in_channels)
        self.shrink = DownsampleConv.from_config(shrink_cfg, self.backbone.out_channels) if shrink_cfg else None
        head_in = self.shrink.out_channels if self.shrink is not None else self.backbone.out_channels
        gate_ch = head_in if channel_gate_at == "shrink" else self.backbone.out_channels
        self.channel_gate_at = channel_gate_at
        self.attention = AttentionStages(attention_cfg, in_channels, gate_ch, f"{where}.attention")
        r = as_float_list(lidar_range, f"{where}.lidar_range", 6)
        self.fusion = Where2commFusion.from_config(fusion_cfg, (r[0], r[1]), f"{where}.fusion_args",
                                                   level_channels=self.backbone.level_channels)
        fv = self.fusion.voxel_size
        vs = as_float_list(voxel_size, f"{where}.voxel_size", 3)
        if any(abs(a - b) > 1e-9 for a, b in zip(fv, vs)):
            raise ModelConfigError(f"{where}.fusion_args.voxel_size: {fv} differs from {where}.voxel_size {vs}")
        shrink_stride = 1
        if shrink_cfg:
            for s in as_int_list(shrink_cfg["stride"], f"{where}.shrink_header.stride"):
                shrink_stride *= s
        want = 1.0 if self.fusion.multi_scale else float(self.backbone.stride) * shrink_stride
        if abs(self.fusion.downsample_rate - want) > 1e-9:
            raise ModelConfigError(
                f"{where}.fusion_args.downsample_rate: expected {want:g} for multi_scale={self.fusion.multi_scale} "
                f"(backbone stride {self.backbone.stride:g}, shrink stride {shrink_stride}), got {self.fusion.downsample_rate:g}")
        if self.fusion.in_channels != head_in:
            raise ModelConfigError(
                f"{where}.fusion_args.in_channels: expected {head_in} (the channels of the features the head reads), "
                f"got {self.fusion.in_channels}")
        self.head = AnchorHead(head_in, anchor_number)
        # the backbone levels only align when the map is a multiple of prod(layer_strides): the paper's
        # 700 x 200 grid (0.4 m over [-140, 140] x [-40, 40]) is padded to 704 x 200 and the outputs cropped
        self.pad_multiple = 1
        for s_ in self.backbone.layer_strides:
            self.pad_multiple *= int(s_)
        self.out_stride = float(self.backbone.stride) * shrink_stride
        self.out_channels = head_in

    @property
    def comm_threshold(self) -> Optional[float]:
        """The communication's confidence threshold, settable at run time (see :class:`Where2commFusion`)."""
        return self.fusion.comm_threshold

    @comm_threshold.setter
    def comm_threshold(self, value: float) -> None:
        self.fusion.comm_threshold = value

    def _post_backbone(self, x: torch.Tensor, M: Optional[torch.Tensor]) -> torch.Tensor:
        """backbone output -> (channel gate) -> shrink -> (channel gate): the features to detect from."""
        a = self.attention
        if a.channel is not None and self.channel_gate_at == "backbone":
            x = a.channel(x)
        if self.shrink is not None:
            x = self.shrink(x)
        if a.channel is not None and self.channel_gate_at == "shrink":
            x = a.channel(x)
        return x

    def _detect(self, x: torch.Tensor, M: Optional[torch.Tensor]):
        if self.attention.spatial is not None:
            x = self.attention.spatial(x, DopplerMask.resample(M, tuple(x.shape[-2:])))
        return self.head(x)

    def padded_hw(self, ny: int, nx: int):
        """(H, W) of the zero-padded BEV the backbone reads: (ny, nx) rounded up to the backbone strides."""
        return ny + (-ny) % self.pad_multiple, nx + (-nx) % self.pad_multiple

    def forward(self, S: torch.Tensor, M: Optional[torch.Tensor], record_len,
                pairwise_t_matrix: torch.Tensor, grid_hw: Optional[Sequence[int]] = None,
                pre_gated: bool = False, modality: Optional[torch.Tensor] = None) -> dict:
        """Reads ``S`` (N, C, ny, nx) BEV maps of all CAVs (CAV LiDAR frames), or already zero-padded to
        :meth:`padded_hw` when ``grid_hw = (ny, nx)`` is given; ``M`` (N, 1, ny, nx) (or padded) Doppler mask in
        [0, 1] or None, ``record_len`` (B,), ``pairwise_t_matrix`` (B, L, L, 4, 4). ``pre_gated``: the caller has
        applied the pre-fusion gate (Eq. 6) per pillar already (:meth:`PreFusionGate.forward_pillars`), so it is
        skipped here. ``record_len``: a list of ints (no device read) or a tensor. ``modality`` (N, K) bool
        per-agent modality table for the fuser, or None.
        Writes ``{psm (B, A, H, W), rm (B, 7A, H, W), psm_single (N, A, H, W), rm_single (N, 7A, H, W),
        comm_rate 0-dim, comm_volume (dict, see Where2commFusion), fused_doppler_mask (B, 1, H, W) when the
        spatial attention reads it}``; H, W = (ny, nx) / output stride. The fused map's spatial attention uses
        the fused Doppler mask (every agent's mask warped to the ego and combined by max where it was sent).
        """
        record_len = as_lengths(record_len)
        a = self.attention
        if a.any and M is None:
            raise ValueError("the attention stages need a Doppler mask (model.args.doppler_mask and radar input)")
        ny, nx = S.shape[-2:] if grid_hw is None else (int(grid_hw[0]), int(grid_hw[1]))
        out_hw = (int(ny // self.out_stride), int(nx // self.out_stride))
        ph, pw = self.padded_hw(ny, nx)
        if tuple(S.shape[-2:]) not in ((ny, nx), (ph, pw)):
            raise ValueError(f"CollaborativeBEVPipeline: S has spatial shape {tuple(S.shape[-2:])}, expected "
                             f"{(ny, nx)} or padded {(ph, pw)}")
        if tuple(S.shape[-2:]) != (ph, pw):  # zeros = empty space beyond the range
            S = F.pad(S, (0, pw - S.shape[-1], 0, ph - S.shape[-2]))
        if M is not None and tuple(M.shape[-2:]) != (ph, pw):
            M = F.pad(M, (0, pw - M.shape[-1], 0, ph - M.shape[-2]))
        if a.pre is not None and not pre_gated:
            S = a.pre(S, M)
        feats = self._post_backbone(self.backbone(S), M)
        psm_single, rm_single = self._detect(feats, M)
        # the Doppler mask travels with the messages only when the fused map's spatial attention reads it
        M_msg = M if a.spatial is not None else None
        if self.fusion.multi_scale:
            fused, rate, ex = self.fusion(S, psm_single, record_len, pairwise_t_matrix, self.backbone, out_hw,
                                          doppler_mask=M_msg, modality=modality, return_extras=True)
            fused = self._post_backbone(fused, None)
        else:
            fused, rate, ex = self.fusion(feats, psm_single, record_len, pairwise_t_matrix, valid_hw=out_hw,
                                          doppler_mask=M_msg, modality=modality, return_extras=True)
        M_fused = ex["fused_doppler_mask"]
        psm, rm = self._detect(fused, M_fused)
        h, w = out_hw
        out = {"psm": psm[..., :h, :w], "rm": rm[..., :h, :w], "psm_single": psm_single[..., :h, :w],
               "rm_single": rm_single[..., :h, :w], "comm_rate": rate, "comm_volume": ex["comm_volume"]}
        if M_fused is not None:
            out["fused_doppler_mask"] = M_fused[..., :h, :w]
        if ex["fuser_extras"]:
            out["fuser_extras"] = ex["fuser_extras"]
        return out
