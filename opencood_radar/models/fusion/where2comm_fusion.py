"""Where2comm collaboration: confidence-masked messages, warping to the ego, a registered fuser per level.

The fuser (``fusion_args.fuser``, see :mod:`.fusers` and docs/extending.md) is the only part that changes
when a YAML switches fusers; everything else here (communication, warping, masks, the volume count, the
fused Doppler mask) is shared.
"""
from __future__ import annotations

from typing import Dict, List, Optional, Sequence, Tuple

import torch
import torch.nn as nn
import torch.nn.functional as F

from opencood_radar.errors import ModelConfigError
from opencood_radar.config.model_args import as_float_list, check_args
from .communication import Communication
from ..debug_mode import debug_checks
from .fusers import FuserInputs, agent_slots, as_lengths, build_fuser, fuser_spec_from_config
from .warping import is_identity, normalize_pairwise_tfm, warp_affine

FUSION_ARGS_KEYS = ["voxel_size", "downsample_rate", "in_channels", "multi_scale", "agg_operator", "fuser",
                    "communication", "bytes_per_value", "multi_scale_levels", "fuse_unsent"]
#: ``official`` (MediaBrain's ``where2comm_attn.py``): with the ResNet backbone every level is computed from the
#: unmasked input and only level 0 is masked; with the plain backbone levels 1.. are computed from the masked
#: level 0; levels 1.. are never masked again. ``masked_chain`` (our earlier variant): levels 1.. always from the
#: masked level 0, each masked again with the resized send mask.
MULTI_SCALE_LEVELS = ("official", "masked_chain")
#: ``zeros`` (released code): an unsent cell enters the fuser as a zero feature (it takes part in the attention
#: softmax / the max); ``skip`` (our option): the fuser leaves unsent cells out
FUSE_UNSENT_MODES = ("zeros", "skip")

#: the broadcast rate of OPV2V / Where2comm messages, Hz (Mbit/s figures use it)
MESSAGE_RATE_HZ = 10.0


def communication_volume(sent_cells: torch.Tensor, channels: int, bytes_per_value: int, lens: Sequence[int],
                         rate_hz: float = MESSAGE_RATE_HZ) -> Dict[str, torch.Tensor]:
    """Bytes on the air: each collaborator's message holds ``sent_cells`` cells x ``channels`` values x
    ``bytes_per_value`` bytes (docs/models.md, "Communication volume").

    Reads ``sent_cells`` (N,) cells each agent sends (the ego rows 0: the ego sends nothing to itself),
    ``lens`` the agents per sample. Returns 0-dim/1-dim tensors: ``bytes_per_message`` (N,),
    ``bytes_per_frame`` (B,) = the sum over the sample's collaborators (what its ego receives in one frame),
    ``log2_bytes_per_frame`` (B,) = log2(max(bytes, 1)) (Where2comm's volume axis), ``mbit_per_s`` (B,) =
    bytes_per_frame x 8 x rate_hz / 1e6.
    """
    per_msg = sent_cells.to(torch.float32) * float(channels) * float(bytes_per_value)
    b_idx, _ = agent_slots(lens)
    idx = torch.as_tensor(b_idx, dtype=torch.long, device=per_msg.device)
    per_frame = per_msg.new_zeros(len(lens)).index_add(0, idx, per_msg)
    return {"bytes_per_message": per_msg, "bytes_per_frame": per_frame,
            "log2_bytes_per_frame": torch.log2(per_frame.clamp(min=1.0)),
            "mbit_per_s": per_frame * 8.0 * float(rate_hz) / 1e6}


def resize_mask(mask: torch.Tensor, size) -> torch.Tensor:
    """A {0,1} or [0,1] mask at another resolution: max-pool when shrinking (a coarse cell holds what any of
    its fine cells holds), nearest neighbour when growing."""
    H, W = int(size[0]), int(size[1])
    h, w = mask.shape[-2:]
    if (h, w) == (H, W):
        return mask
    if H <= h and W <= w:
        if h % H == 0 and w % W == 0:
            return F.max_pool2d(mask, kernel_size=(h // H, w // W))
        return F.adaptive_max_pool2d(mask, (H, W))
    return F.interpolate(mask, size=(H, W), mode="nearest")


class Where2commFusion(nn.Module):
    """Where2comm's fusion net (single- or multi-scale), shared by both detector families.

    Args:
        voxel_size: (dx, dy, dz) metres of one BEV cell at the resolution of the fusion input.
        downsample_rate: cell size of the fusion input in voxels (1 for multi-scale, which receives the
            scattered pillar map; the backbone output stride for single-scale).
        in_channels: channels of the features the detection head reads (Where2comm's meaning; for
            single-scale that is the fusion input, checked at run time).
        multi_scale: fuse every backbone level (the backbone is then passed to ``forward``).
        agg_operator: the old schema ``{mode: ATTEN|MAX}`` (= fuser ``where2comm`` / ``fcooper``).
        communication: see :class:`Communication` (None: send every cell).
        bev_origin: (x_min, y_min) metres of the grid's first cell corner in the LiDAR frame (from the
            detector's range); the grid centre follows from the map's actual size (padding allowed).
        fuser: ``{core_method: NAME, args: {...}}`` a registered fuser (``opencood_radar.registry.FUSERS``).
        level_channels: channels of each backbone level (multi-scale: one fuser per level is built);
            None: one fuser of ``in_channels`` serves every level.
        bytes_per_value: bytes of one transmitted value (4: fp32) for the volume count.
        multi_scale_levels: :data:`MULTI_SCALE_LEVELS` (``official`` by default).
        fuse_unsent: :data:`FUSE_UNSENT_MODES` (``zeros`` by default).
    """

    def __init__(
        self,
        voxel_size: Sequence[float],
        downsample_rate: float,
        in_channels: int,
        multi_scale: bool,
        agg_operator: Optional[dict] = None,
        communication: Optional[dict] = None,
        bev_origin: Optional[Sequence[float]] = None,
        fuser: Optional[dict] = None,
        level_channels: Optional[Sequence[int]] = None,
        bytes_per_value: int = 4,
        where: str = "fusion_args",
        multi_scale_levels: str = "official",
        fuse_unsent: str = "zeros",
    ):
        super().__init__()
        if multi_scale_levels not in MULTI_SCALE_LEVELS:
            raise ModelConfigError(f"{where}.multi_scale_levels: expected one of {MULTI_SCALE_LEVELS}, "
                                   f"got {multi_scale_levels!r}")
        if fuse_unsent not in FUSE_UNSENT_MODES:
            raise ModelConfigError(f"{where}.fuse_unsent: expected one of {FUSE_UNSENT_MODES}, got {fuse_unsent!r}")
        self.multi_scale_levels, self.fuse_unsent = multi_scale_levels, fuse_unsent
        self.voxel_size = as_float_list(voxel_size, f"{where}.voxel_size", 3)
        self.downsample_rate = float(downsample_rate)
        self.in_channels = int(in_channels)
        self.multi_scale = bool(multi_scale)
        spec = {}
        if fuser is not None:
            spec["fuser"] = fuser
        if agg_operator is not None:
            spec["agg_operator"] = agg_operator
            fd = dict(agg_operator).get("feature_dim")
            if fd is not None and int(fd) != self.in_channels:
                raise ModelConfigError(
                    f"{where}.agg_operator.feature_dim: {fd} disagrees with {where}.in_channels {self.in_channels}")
        self.fuser_name, self.fuser_args = fuser_spec_from_config(spec, where)
        chans = list(level_channels) if (self.multi_scale and level_channels) else [self.in_channels]
        self.fusers = nn.ModuleList([build_fuser(self.fuser_name, self.fuser_args, c, f"{where}.fuser") for c in chans])
        if not isinstance(bytes_per_value, int) or isinstance(bytes_per_value, bool) or bytes_per_value < 1:
            raise ModelConfigError(f"{where}.bytes_per_value: expected a positive integer (4 = fp32), got {bytes_per_value!r}")
        self.bytes_per_value = int(bytes_per_value)
        self.communication = Communication.from_config(communication, f"{where}.communication") if communication else None
        self.bev_origin = None if bev_origin is None else (float(bev_origin[0]), float(bev_origin[1]))
        #: what a message carries, for the volume report (set by the detector: lidar, radar, lidar+radar, ...)
        self.message_modality = "unknown"
        #: names of the columns of the per-agent modality table passed to ``forward``
        self.modality_names: Tuple[str, ...] = ()

    @classmethod
    def from_config(cls, cfg: dict, bev_origin=None, where: str = "model.args.fusion_args",
                    level_channels: Optional[Sequence[int]] = None) -> "Where2commFusion":
        c = check_args(cfg, where, FUSION_ARGS_KEYS, ["voxel_size", "downsample_rate", "in_channels", "multi_scale"])
        return cls(c["voxel_size"], c["downsample_rate"], c["in_channels"], c["multi_scale"], c.get("agg_operator"),
                   c.get("communication"), bev_origin, c.get("fuser"), level_channels, c.get("bytes_per_value", 4), where,
                   str(c.get("multi_scale_levels", "official")), str(c.get("fuse_unsent", "zeros")))

    # -- runtime settings ----------------------------------------------------------------------
    @property
    def comm_threshold(self) -> Optional[float]:
        """The confidence threshold of the communication (None: every cell is sent). Settable at run time
        (e.g. for an AP-volume sweep): ``model.pipeline.fusion.comm_threshold = 0.1``."""
        return None if self.communication is None else self.communication.thre

    @comm_threshold.setter
    def comm_threshold(self, value: float) -> None:
        if self.communication is None:
            raise ModelConfigError("comm_threshold: this model has no fusion_args.communication (it sends every cell)")
        self.communication.thre = value

    # ------------------------------------------------------------------------------------------
    def bev_center(self, H: int, W: int):
        """(x, y) metres of the centre of an H x W input grid (OpenCOOD: the origin when no range is known)."""
        if self.bev_origin is None:
            return (0.0, 0.0)
        return (self.bev_origin[0] + W * self.voxel_size[0] * self.downsample_rate / 2.0,
                self.bev_origin[1] + H * self.voxel_size[1] * self.downsample_rate / 2.0)

    def agent_affine(self, pairwise_t_matrix: torch.Tensor, lens: List[int], H: int, W: int) -> torch.Tensor:
        """(N, 2, 3) ``affine_grid`` matrices taking the ego grid to each agent's grid (row ``[b, 0, j]``)."""
        norm = normalize_pairwise_tfm(pairwise_t_matrix, H, W, self.voxel_size, self.downsample_rate, self.bev_center(H, W))
        b_idx, slot = agent_slots(lens)
        dev = norm.device
        return norm[torch.as_tensor(b_idx, device=dev), 0, torch.as_tensor(slot, device=dev)]

    def _fuser_for(self, level: int) -> nn.Module:
        return self.fusers[level] if level < len(self.fusers) else self.fusers[-1]

    def _warp(self, t: torch.Tensor, affine: Optional[torch.Tensor], mode: str = "bilinear") -> torch.Tensor:
        return t if affine is None else warp_affine(t, affine, tuple(t.shape[-2:]), mode)

    def _fuse_level(self, level: int, x: torch.Tensor, send: torch.Tensor, lens: List[int], affine,
                    pairwise_t_matrix, doppler: Optional[torch.Tensor], modality) -> Tuple[torch.Tensor, dict]:
        """Warp the agents' features, send masks and Doppler masks (each at x's resolution) to the ego grid,
        run the level's fuser. Returns ``(fused (B, C', H, W), extras)``."""
        xw = self._warp(x, affine)
        mw = (self._warp(send, affine, "nearest") > 0.5).to(x.dtype)
        ego = torch.as_tensor([sum(lens[:b]) for b in range(len(lens))], dtype=torch.long, device=x.device)
        mw = mw.index_fill(0, ego, 1.0)
        dw = None if doppler is None else self._warp(doppler, affine) * mw
        if modality is None:
            modality = torch.ones((x.shape[0], max(1, len(self.modality_names))), dtype=torch.bool, device=x.device)
        seen = torch.ones_like(mw) if self.fuse_unsent == "zeros" else mw  # what the fuser treats as received
        inputs = FuserInputs(xw * mw, lens, seen, pairwise_t_matrix, dw, modality, tuple(self.modality_names), level)
        out = self._fuser_for(level)(inputs)
        extras = {}
        if isinstance(out, tuple):
            out, extras = out[0], dict(out[1] or {})
        if debug_checks() and out.shape[0] != len(lens):
            raise ValueError(f"fuser {self.fuser_name!r}: returned {tuple(out.shape)}, expected batch {len(lens)}")
        return out, extras

    def _send_masks(self, psm_single, lens, x: torch.Tensor, valid_hw):
        """(masks (N, 1, h, w) at psm's grid, rate 0-dim): the communication's, or all ones (send all)."""
        if self.communication is None:
            return None, x.new_zeros(())
        return self.communication(psm_single, lens, valid_hw)

    def forward(
        self,
        x: torch.Tensor,
        psm_single: torch.Tensor,
        record_len,
        pairwise_t_matrix: torch.Tensor,
        backbone: Optional[nn.Module] = None,
        valid_hw=None,
        doppler_mask: Optional[torch.Tensor] = None,
        modality: Optional[torch.Tensor] = None,
        return_extras: bool = False,
    ):
        """Collaborative fusion.

        Reads: ``x`` (N, C, H, W) per-CAV BEV features in each CAV's LiDAR frame (single-scale: the
        shrunk backbone output; multi-scale: the pre-backbone BEV map, run through ``backbone.blocks``
        here); ``psm_single`` (N, A, h, w) single-agent class logits (h, w = the level-0 grid for
        multi-scale, the input grid for single-scale; resized by nearest neighbour otherwise);
        ``record_len`` (B,) as a list of ints (a tensor is read once); ``pairwise_t_matrix``
        (B, max_cav, max_cav, 4, 4) metric, [b, i, j] = i -> j. ``valid_hw``: real (unpadded) size of
        ``psm_single`` (see :class:`Communication`). ``doppler_mask`` (N, 1, H0, W0) each agent's Doppler mask
        in its own frame (any resolution of the same extent) or None: it travels with the message (one more
        value per sent cell) and comes back fused. ``modality`` (N, K) bool per-agent modality table or None.

        Returns ``(fused, comm_rate)``: fused (B, C', H', W') ego-frame features (multi-scale: the
        backbone's up-sampled concatenation), comm_rate 0-dim tensor in [0, 1]; with ``return_extras``
        also a dict: ``comm_volume`` (see :func:`communication_volume`, plus ``channels``,
        ``bytes_per_value``, ``modality``), ``fused_doppler_mask`` (B, 1, h, w) at the message grid (the max
        over the agents' warped masks at the cells they sent; None without a Doppler mask), and whatever the
        fuser returned as extras (``fuser_extras``).
        """
        lens = as_lengths(record_len)
        if sum(lens) != x.shape[0]:
            raise ValueError(f"record_len {lens} sums to {sum(lens)} but the features hold {x.shape[0]} CAVs")
        H, W = x.shape[-2:]
        identity = is_identity(pairwise_t_matrix)
        extras_f: dict = {}

        def affine_at(h, w):
            return None if identity else self.agent_affine(pairwise_t_matrix, lens, h, w)

        if not self.multi_scale:
            if x.shape[1] != self.in_channels:
                raise ModelConfigError(
                    f"model.args.fusion_args.in_channels: is {self.in_channels} but the fusion input has {x.shape[1]} channels")
            masks, rate = self._send_masks(psm_single, lens, x, valid_hw)
            send = torch.ones_like(x[:, :1]) if masks is None else resize_mask(masks, x.shape[-2:])
            x = x * send
            msg = (x, send)
            dm = None if doppler_mask is None else resize_mask(doppler_mask, x.shape[-2:])
            fused, extras_f = self._fuse_level(0, x, send, lens, affine_at(H, W), pairwise_t_matrix, dm, modality)
        else:
            if backbone is None:
                raise ValueError("Where2commFusion(multi_scale=True).forward needs the BEV backbone")
            fused_levels, rate, send0, msg = [], x.new_zeros(()), None, None
            dm = None
            official = self.multi_scale_levels == "official"
            # MediaBrain: with the ResNet backbone every level comes from the unmasked input (level 0 masked only)
            unmasked = backbone.forward_levels(x) if official and hasattr(backbone, "resnet") else None
            for i, block in enumerate(backbone.blocks):
                x = unmasked[i] if unmasked is not None else block(x)
                if i == 0:
                    masks, rate = self._send_masks(psm_single, lens, x, valid_hw)
                    send0 = torch.ones_like(x[:, :1]) if masks is None else resize_mask(masks, x.shape[-2:])
                    x = x * send0
                    msg = (x, send0)
                    dm = None if doppler_mask is None else resize_mask(doppler_mask, x.shape[-2:])
                send = send0 if i == 0 else (torch.ones_like(x[:, :1]) if official else resize_mask(send0, x.shape[-2:]))
                out, ex = self._fuse_level(i, x, send, lens, affine_at(*x.shape[-2:]), pairwise_t_matrix,
                                           dm if i == 0 else None, modality)
                extras_f.update(ex)
                fused_levels.append(out)
            fused = backbone.upsample_and_concat(fused_levels)
        if not return_extras:
            return fused, rate
        extras = {"comm_volume": self._volume(msg, lens, valid_hw, doppler_mask is not None, extras_f),
                  "fused_doppler_mask": None, "fuser_extras": extras_f}
        if dm is not None:
            extras["fused_doppler_mask"] = self._fused_doppler(dm, msg[1], lens, affine_at(*dm.shape[-2:]))
        return fused, rate, extras

    def _fused_doppler(self, dm: torch.Tensor, send: torch.Tensor, lens: List[int], affine) -> torch.Tensor:
        """Max over each sample's agents of their Doppler masks warped to the ego grid, where they sent."""
        mw = (self._warp(send, affine, "nearest") > 0.5).to(dm.dtype)
        ego = torch.as_tensor([sum(lens[:b]) for b in range(len(lens))], dtype=torch.long, device=dm.device)
        mw = mw.index_fill(0, ego, 1.0)
        dw = self._warp(dm, affine) * mw
        B, L = len(lens), max(lens)
        b_idx, slot = agent_slots(lens)
        flat = torch.as_tensor([b * L + s for b, s in zip(b_idx, slot)], dtype=torch.long, device=dm.device)
        pad = dw.new_zeros((B * L,) + tuple(dw.shape[1:])).index_copy(0, flat, dw)
        return pad.view(B, L, *dw.shape[1:]).max(dim=1).values

    def _volume(self, msg, lens: List[int], valid_hw, with_doppler: bool, fuser_extras: dict) -> dict:
        """The volume of the messages: the masked level-0 (multi-scale) or single-scale features, plus one
        Doppler value per sent cell when the Doppler mask travels (see :func:`communication_volume`)."""
        x, send = msg
        h, w = x.shape[-2:]
        if valid_hw is not None and self.communication is None:
            # padding beyond the real grid is never sent
            hh, ww = min(h, int(valid_hw[0])), min(w, int(valid_hw[1]))
            send = send.clone()
            send[..., hh:, :] = 0
            send[..., :, ww:] = 0
        ego = torch.as_tensor([sum(lens[:b]) for b in range(len(lens))], dtype=torch.long, device=x.device)
        cells = send.sum(dim=(1, 2, 3)).index_fill(0, ego, 0.0)
        channels = int(x.shape[1]) + int(with_doppler)
        vol = communication_volume(cells, channels, self.bytes_per_value, lens)
        if "bytes_per_message" in fuser_extras:  # the fuser sends something else: it counts it
            vol = {**vol, **communication_volume(fuser_extras["bytes_per_message"], 1, 1, lens)}
        vol.update({"sent_cells": cells, "channels": channels, "bytes_per_value": self.bytes_per_value,
                    "modality": self.message_modality, "rate_hz": MESSAGE_RATE_HZ})
        return vol
