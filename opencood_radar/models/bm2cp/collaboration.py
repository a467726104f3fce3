"""BM2CP's BEV stage and collaboration: ResNet BEV backbone -> shrink -> single-agent head -> adaptive-threshold
communication -> warping to the ego -> per-level attention fusion over agents (``AttenComm``) -> head.

With the Doppler stages (RCA, paper §3.5 "BM2CP (radar-camera)"): pre-fusion gating on the fused
radar-camera BEV before the backbone (Eq. 6), channel gating on the backbone output ("within the backbone"),
and the residual mask-guided spatial attention (Eq. 7-8) on the features each head reads (the fused map uses
the ego's Doppler mask).
"""
from __future__ import annotations

from typing import Optional

import torch
import torch.nn as nn
import torch.nn.functional as F

from opencood_radar.errors import ModelConfigError
from ..bev import DownsampleConv
from ..doppler import DopplerMask
from ..fusion.collaborative_pipeline import AttentionStages
from ..fusion.communication import regroup
from ..fusion.fusers import FuserInputs, build_fuser, fuser_spec_from_config
from ..fusion.warping import is_identity, normalize_pairwise_tfm, warp_affine
from ..heads import AnchorHead
from opencood_radar.config.model_args import as_float_list, as_int_list, check_args
from .communication import AdaptiveCommunication
from .resnet_bev_backbone import ResNetBEVBackbone

COLLAB_KEYS = ["voxel_size", "downsample_rate", "in_channels", "multi_scale", "agg_operator", "communication",
               "layer_nums", "num_filters", "multi_scale_levels"]
#: ``official``: BM2CP's ``AttenComm``: every level from the unmasked fused map, only level 0 masked;
#: ``masked_chain`` (our earlier variant): levels 1.. recomputed from the masked level 0
MULTI_SCALE_LEVELS = ("official", "masked_chain")
#: how the send mask (confidence grid) is brought to level 0's grid: ``bilinear`` (released code), ``nearest``
MASK_RESIZE_MODES = ("bilinear", "nearest")
SHRINK_KEYS = ["use", "kernal_size", "stride", "padding", "dim", "input_dim"]


class Bm2cpCollaboration(nn.Module):
    """Fused modality BEV of every CAV -> ego detections.

    Args:
        in_channels: channels of the fused modality map (C * Z).
        backbone_cfg: ``modality_fusion.bev_backbone``; shrink_cfg: ``modality_fusion.shrink_header`` (or None);
        collab_cfg: ``collaborative_fusion``; attention_cfg: the Doppler stages (None: plain);
        anchor_number, voxel_size, lidar_range: geometry.
    """

    def __init__(self, in_channels: int, backbone_cfg: dict, shrink_cfg: Optional[dict], collab_cfg: dict,
                 attention_cfg: Optional[dict], anchor_number: int, voxel_size, lidar_range, where: str = "model.args"):
        super().__init__()
        self.backbone = ResNetBEVBackbone.from_config(backbone_cfg, in_channels, f"{where}.modality_fusion.bev_backbone")
        self.shrink = None
        shrink_stride = 1
        if shrink_cfg is not None:
            s = check_args(shrink_cfg, f"{where}.modality_fusion.shrink_header", SHRINK_KEYS, ["dim"])
            if s.pop("use", True):
                self.shrink = DownsampleConv.from_config(s, self.backbone.out_channels)
                for st in as_int_list(s.get("stride", [1]), f"{where}.modality_fusion.shrink_header.stride"):
                    shrink_stride *= st
        head_in = self.shrink.out_channels if self.shrink is not None else self.backbone.out_channels
        self.attention = AttentionStages(attention_cfg, in_channels, self.backbone.out_channels, f"{where}.attention")
        c = check_args(collab_cfg, f"{where}.collaborative_fusion", COLLAB_KEYS,
                       ["voxel_size", "downsample_rate", "in_channels", "multi_scale", "agg_operator"])
        w = f"{where}.collaborative_fusion"
        self.voxel_size = as_float_list(c["voxel_size"], f"{w}.voxel_size", 3)
        vs = as_float_list(voxel_size, f"{where}.voxel_size", 3)
        if any(abs(a - b) > 1e-9 for a, b in zip(self.voxel_size, vs)):
            raise ModelConfigError(f"{w}.voxel_size: {self.voxel_size} differs from {where}.voxel_size {vs}")
        self.multi_scale = bool(c["multi_scale"])
        self.out_stride = float(self.backbone.stride) * shrink_stride
        want = 1.0 if self.multi_scale else self.out_stride
        if abs(float(c["downsample_rate"]) - want) > 1e-9:
            raise ModelConfigError(f"{w}.downsample_rate: expected {want:g} for multi_scale={self.multi_scale} "
                                   f"(backbone stride {self.backbone.stride:g}, shrink stride {shrink_stride}), "
                                   f"got {c['downsample_rate']}")
        if int(c["in_channels"]) != head_in:
            raise ModelConfigError(f"{w}.in_channels: expected {head_in} (the channels the head reads), got {c['in_channels']}")
        for key, have in (("layer_nums", self.backbone.layer_nums), ("num_filters", self.backbone.level_channels)):
            if key in c and as_int_list(c[key], f"{w}.{key}") != list(have):
                raise ModelConfigError(f"{w}.{key}: {c[key]} disagrees with the BEV backbone's {list(have)}")
        agg = dict(c["agg_operator"])
        fd = agg.get("feature_dim")
        if fd is not None and int(fd) != head_in:
            raise ModelConfigError(f"{w}.agg_operator.feature_dim: {fd} disagrees with in_channels {head_in}")
        name, args = fuser_spec_from_config({"agg_operator": agg}, w)  # ATTEN -> where2comm, MAX -> fcooper
        self.agg = build_fuser(name, args, head_in, f"{w}.agg_operator")
        comm = check_args(c.get("communication") or {}, f"{w}.communication", ["threshold_grad", "mask_resize"])
        self.communication = AdaptiveCommunication(str(comm.get("threshold_grad", "none")))
        self.mask_resize = str(comm.get("mask_resize", "bilinear"))
        if self.mask_resize not in MASK_RESIZE_MODES:
            raise ModelConfigError(f"{w}.communication.mask_resize: expected one of {MASK_RESIZE_MODES}, "
                                   f"got {self.mask_resize!r}")
        self.multi_scale_levels = str(c.get("multi_scale_levels", "official"))
        if self.multi_scale_levels not in MULTI_SCALE_LEVELS:
            raise ModelConfigError(f"{w}.multi_scale_levels: expected one of {MULTI_SCALE_LEVELS}, "
                                   f"got {self.multi_scale_levels!r}")
        self.head = AnchorHead(head_in, int(anchor_number))
        r = as_float_list(lidar_range, f"{where}.lidar_range", 6)
        self.bev_origin = (r[0], r[1])
        self.pad_multiple = 1
        for s_ in self.backbone.layer_strides:
            self.pad_multiple *= int(s_)
        self.out_channels = head_in

    # ------------------------------------------------------------------------------------------
    def padded_hw(self, ny: int, nx: int):
        return ny + (-ny) % self.pad_multiple, nx + (-nx) % self.pad_multiple

    def _post_backbone(self, x: torch.Tensor) -> torch.Tensor:
        if self.attention.channel is not None:  # BM2CP: channel gating within the backbone (its output)
            x = self.attention.channel(x)
        return self.shrink(x) if self.shrink is not None else x

    def _detect(self, x: torch.Tensor, M: Optional[torch.Tensor]):
        if self.attention.spatial is not None:
            x = self.attention.spatial(x, DopplerMask.resample(M, tuple(x.shape[-2:])))
        return self.head(x)

    def _resize_send_mask(self, masks: torch.Tensor, size) -> torch.Tensor:
        """The send mask (N, 1, h, w) at level 0's grid: bilinear (``align_corners=False``, the released
        ``AttenComm``; soft values at the edges of sent regions) or nearest (option); unchanged when equal."""
        if tuple(masks.shape[-2:]) == tuple(size):
            return masks
        if self.mask_resize == "bilinear":
            return F.interpolate(masks, size=tuple(size), mode="bilinear", align_corners=False)
        return F.interpolate(masks, size=tuple(size), mode="nearest")

    def _fuse_level(self, x: torch.Tensor, record_len, affine: Optional[torch.Tensor]) -> torch.Tensor:
        """x (N, C, H, W) -> (B, C, H, W): each sample's agents warped onto its ego's grid, fused per cell by the
        registered fuser (``agg_operator.mode``: ATTEN = ``where2comm``, MAX = ``fcooper``). BM2CP's fusion reads
        every cell of every agent (the unsent cells are zeros, not left out), so the fuser gets an all-ones
        ``comm_mask``."""
        H, W = x.shape[-2:]
        groups = regroup(x, record_len)
        warped = []
        for b, feats in enumerate(groups):
            L = feats.shape[0]
            if affine is not None and L > 1:
                feats = warp_affine(feats, affine[b, 0, :L], (H, W))
            warped.append(feats)
        feats = torch.cat(warped, 0)
        lens = [int(g.shape[0]) for g in groups]
        out = self.agg(FuserInputs(features=feats, record_len=lens,
                                    comm_mask=feats.new_ones((feats.shape[0], 1, H, W))))
        return out[0] if isinstance(out, tuple) else out  # a fuser may add extras: BM2CP keeps the features

    def forward(self, S: torch.Tensor, thres_map: torch.Tensor, M: Optional[torch.Tensor], record_len: torch.Tensor,
                pairwise_t_matrix: torch.Tensor) -> dict:
        """Reads S (N, C, ny, nx) fused modality BEV (CAV LiDAR frames), thres_map (N, 1, ny, nx), M (N, 1, ny, nx)
        Doppler mask or None, record_len (B,), pairwise_t_matrix (B, L, L, 4, 4) i -> j metric.
        Writes ``{psm (B, A, H, W), rm (B, 7A, H, W), psm_single, rm_single (N, ...), comm_rate 0-dim,
        comm_mask (N, 1, H, W)}``, H, W = (ny, nx) / output stride.
        """
        a = self.attention
        if a.any and M is None:
            raise ValueError("the attention stages need a Doppler mask (model.args.doppler_mask and radar input)")
        ny, nx = S.shape[-2:]
        ph, pw = self.padded_hw(ny, nx)
        pad = (0, pw - nx, 0, ph - ny)
        if pad[1] or pad[3]:  # zeros = empty space beyond the range; the threshold there never lets a cell pass
            S = F.pad(S, pad)
            thres_map = F.pad(thres_map, pad, value=1.0)
            M = None if M is None else F.pad(M, pad)
        h, w = int(ny // self.out_stride), int(nx // self.out_stride)
        if a.pre is not None:
            S = a.pre(S, M)
        levels = self.backbone.forward_levels(S)
        feats = self._post_backbone(self.backbone.upsample_and_concat(levels))
        psm_single, rm_single = self._detect(feats, M)
        masks, rate = self.communication(psm_single, thres_map, record_len, valid_hw=(h, w))
        identity = is_identity(pairwise_t_matrix)
        affine = None if identity else normalize_pairwise_tfm(
            pairwise_t_matrix, ph, pw, self.voxel_size, 1.0,
            (self.bev_origin[0] + pw * self.voxel_size[0] / 2.0, self.bev_origin[1] + ph * self.voxel_size[1] / 2.0))
        M_ego = None if M is None else torch.stack([m[0] for m in regroup(M, record_len)], 0)
        if self.multi_scale:
            fused_levels = []
            x = None
            for i, block in enumerate(self.backbone.blocks):
                if i == 0:  # level 0 of the single-agent pass, masked: what the collaborators send
                    x = levels[0] * self._resize_send_mask(masks, levels[0].shape[-2:])
                elif self.multi_scale_levels == "official":  # AttenComm: levels 1.. of the unmasked map
                    x = levels[i]
                else:
                    x = block(x)
                fused_levels.append(self._fuse_level(x, record_len, affine))
            fused = self._post_backbone(self.backbone.upsample_and_concat(fused_levels))
        else:
            fused = self._fuse_level(feats * masks, record_len, affine)
        psm, rm = self._detect(fused, M_ego)
        return {"psm": psm[..., :h, :w], "rm": rm[..., :h, :w], "psm_single": psm_single[..., :h, :w],
                "rm_single": rm_single[..., :h, :w], "comm_rate": rate, "comm_mask": masks[..., :h, :w]}
