"""Single-vehicle PointPillars family for MAN TruckScenes (paper §4.9, Table "truckscenes").

Variants by YAML (``hypes_yaml/truckscenes/pp_*.yaml``), the same components as the Where2comm ladder
(docs/reproduce.md, "Ablation ladder"):

=====================  ==================================================================
PP-L                   LiDAR pillars only (``modality.radar: false``)
PP-LR                  + radar pillars (RadarPillarVFE without velocity channels), BEV concatenated
PP-LR+A                + Doppler mask, pre-fusion gate, channel gate, mask spatial attention
PP-LR+A+Vel            + velocity channels and the velocity MLP of Eq. (5) in the radar VFE
PP-LR+A+Vel+Temp       + radar history frames (dataset ``radar.history_frames``) and time-lag channel
=====================  ==================================================================

Composition, from the same parts as the cooperative models (:class:`PillarBranch`,
:class:`AttentionStages`): ``[lidar_pillar] (+) [radar_pillar]`` scattered into one BEV ->
PreFusionGate(mask) -> BaseBEVBackbone -> ChannelGate -> MaskSpatialAttention(mask) -> AnchorHead.

Schema (one vocabulary with the cooperative models): ``lidar_pillar`` / ``radar_pillar`` sections
``{pillar_vfe, point_pillar_scatter}`` and ``attention: {pre_fusion_gate, channel_gate, spatial_attention}``.
The former keys (``pillar_vfe``, ``radar_pillar_vfe``, ``point_pillar_scatter`` at ``model.args``;
``attention.pre_fusion / channel / spatial``) are still read, with a FutureWarning naming the new key.
"""
from __future__ import annotations

import warnings
from typing import Optional

import torch
from torch import nn

from ...registry import MODELS
from ..bev.build_bev_backbone import build_bev_backbone
from ..doppler import DopplerMask
from ..fusion.collaborative_pipeline import (AttentionStages, PillarBranch, grid_size_from_range,
                                             mask_pillars_by_agent, modality_availability, scatter_pillars_into)
from ..fusion.fusers import as_lengths
from ..heads import AnchorHead
from opencood_radar.ops.device_voxelize import voxelize_batch_inputs
from opencood_radar.errors import ModelConfigError
from opencood_radar.config.model_args import as_float_list, check_args

MODEL_KEYS = (
    "voxel_size", "lidar_range", "anchor_number", "box_code_size", "modality", "lidar_pillar", "radar_pillar",
    "doppler_mask", "attention", "base_bev_backbone",
)
#: the former flat keys, read and moved into the branch sections
OLD_KEYS = ("pillar_vfe", "radar_pillar_vfe", "point_pillar_scatter")


def grid_from_range(lidar_range, voxel_size) -> list:
    """``(nx, ny, nz) = round((range[3:6] - range[0:3]) / voxel_size)`` (see :func:`grid_size_from_range`)."""
    return grid_size_from_range(voxel_size, lidar_range, "model.args")


def upgrade_flat_pillar_keys(args: dict, where: str = "model.args") -> dict:
    """The former schema -> the branch sections, warning (FutureWarning) for every old key found.

    ``pillar_vfe`` + ``point_pillar_scatter`` -> ``lidar_pillar: {pillar_vfe, point_pillar_scatter}``;
    ``radar_pillar_vfe`` -> ``radar_pillar: {pillar_vfe, point_pillar_scatter}`` (the radar scatter's
    ``num_features`` = the radar VFE's last ``num_filters``; ``grid_size`` shared).
    """
    a = dict(args)
    if not any(k in a for k in OLD_KEYS):
        return a
    for k in OLD_KEYS:
        if k in a and a[k] is not None:
            new = {"pillar_vfe": "lidar_pillar.pillar_vfe", "radar_pillar_vfe": "radar_pillar.pillar_vfe",
                   "point_pillar_scatter": "lidar_pillar.point_pillar_scatter"}[k]
            warnings.warn(f"{where}.{k} is deprecated; rename it to {where}.{new}", FutureWarning, stacklevel=3)
    for new in ("lidar_pillar", "radar_pillar"):
        if a.get(new) is not None:
            raise ModelConfigError(f"{where}: give either {new} or the former keys {', '.join(OLD_KEYS)}, not both")
    sc = dict(a.pop("point_pillar_scatter", None) or {})
    lidar, radar = a.pop("pillar_vfe", None), a.pop("radar_pillar_vfe", None)
    if lidar is not None:
        a["lidar_pillar"] = {"pillar_vfe": lidar, "point_pillar_scatter": dict(sc)}
    if radar is not None:
        nf = (radar or {}).get("num_filters", [64])
        nf = nf[-1] if isinstance(nf, (list, tuple)) else nf
        rsc = {"num_features": int(nf)}
        if sc.get("grid_size") is not None:
            rsc["grid_size"] = sc["grid_size"]
        a["radar_pillar"] = {"pillar_vfe": radar, "point_pillar_scatter": rsc}
    return a


# state-dict names of the releases before the shared pillar branches / attention stages -> today's
LEGACY_KEY_PREFIXES = (("lidar_vfe.", "branches.lidar.vfe."), ("radar_vfe.", "branches.radar.vfe."),
                       ("pre_fusion_gate.", "attention.pre."), ("channel_gate.", "attention.channel."),
                       ("spatial_attention.", "attention.spatial."))


def _rename_legacy_keys(module, state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys,
                        error_msgs) -> None:
    """``load_state_dict`` pre-hook: a checkpoint written before the pillar branches and attention stages were
    shared with the cooperative pipeline (``lidar_vfe.*``, ``radar_vfe.*``, ``pre_fusion_gate.*``,
    ``channel_gate.*``, ``spatial_attention.*``) loads by name (renamed in place, one warning); every loader
    (ours, OpenCOOD's ``load_saved_model``, a plain ``load_state_dict``) gets it."""
    renamed = 0
    for key in [k for k in state_dict if k.startswith(prefix)]:
        rest = key[len(prefix):]
        for old, new in LEGACY_KEY_PREFIXES:
            if rest.startswith(old) and prefix + new + rest[len(old):] not in state_dict:
                state_dict[prefix + new + rest[len(old):]] = state_dict.pop(key)
                renamed += 1
                break
    if renamed:
        import warnings

        warnings.warn(f"PointPillarRadar: {renamed} parameter(s) of the checkpoint carry the names of an earlier "
                      "release (lidar_vfe / radar_vfe / pre_fusion_gate / channel_gate / spatial_attention); "
                      "loaded under today's names (branches.* / attention.*)", FutureWarning, stacklevel=3)


@MODELS.register()
class PointPillarRadar(nn.Module):
    """PointPillars with optional radar pillars and Doppler-guided attention (one vehicle).

    ``args`` = ``hypes['model']['args']`` with keys :data:`MODEL_KEYS`:
    ``voxel_size`` (3,) m, ``lidar_range`` (6,) m, ``anchor_number`` A, ``box_code_size`` (7),
    ``modality {lidar, radar, camera}`` (camera must be false), ``lidar_pillar`` (null without LiDAR) and
    ``radar_pillar`` (null without radar): ``{pillar_vfe, point_pillar_scatter: {num_features, grid_size}}``
    (grid_size optional, checked against the range), ``doppler_mask`` (null or DopplerMask keys; needs radar),
    ``attention`` (null or ``{pre_fusion_gate: {init_gamma}, channel_gate: {reduction, init_gamma},
    spatial_attention: {kernel_size, norm, init_gamma}}``; needs ``doppler_mask``), ``base_bev_backbone``.
    """

    def __init__(self, args: dict):
        super().__init__()
        a = check_args(upgrade_flat_pillar_keys(args), "model.args", MODEL_KEYS,
                       ("voxel_size", "lidar_range", "anchor_number", "modality", "base_bev_backbone"))
        self.voxel_size = as_float_list(a["voxel_size"], "model.args.voxel_size", 3)
        self.lidar_range = as_float_list(a["lidar_range"], "model.args.lidar_range", 6)
        self.grid_size = grid_from_range(self.lidar_range, self.voxel_size)
        mod = check_args(a["modality"], "model.args.modality", ("lidar", "radar", "camera"), ("lidar", "radar"))
        if mod.get("camera", False):
            raise ModelConfigError("model.args.modality.camera: PointPillarRadar has no camera branch; expected false")
        self.use_lidar, self.use_radar = bool(mod["lidar"]), bool(mod["radar"])
        if not (self.use_lidar or self.use_radar):
            raise ModelConfigError("model.args.modality: expected lidar and/or radar true, got both false")
        self.branches = nn.ModuleDict()
        for key, kind, on in (("lidar_pillar", "lidar", self.use_lidar), ("radar_pillar", "radar", self.use_radar)):
            if on:
                if a.get(key) is None:
                    raise ModelConfigError(f"model.args.{key}: required when modality.{kind} is true")
                self.branches[kind] = PillarBranch(a[key], kind, self.voxel_size, self.lidar_range, f"model.args.{key}")
            elif a.get(key) is not None:
                raise ModelConfigError(f"model.args.{key}: given but modality.{kind} is false; set it to null")
        self.bev_channels = sum(b.out_channels for b in self.branches.values())

        self.doppler_mask: Optional[DopplerMask] = None
        if a.get("doppler_mask") is not None:
            if not self.use_radar:
                raise ModelConfigError("model.args.doppler_mask: needs modality.radar true (or set it to null)")
            self.doppler_mask = DopplerMask.from_config(a["doppler_mask"], self.grid_size)

        self.backbone = build_bev_backbone(a["base_bev_backbone"], self.bev_channels)
        c = self.backbone.out_channels
        if a.get("attention") is not None and self.doppler_mask is None:
            raise ModelConfigError("model.args.attention: needs model.args.doppler_mask (the gates read the mask)")
        self.attention = AttentionStages(a.get("attention"), self.bev_channels, c, "model.args.attention")
        self.head = AnchorHead(c, int(a["anchor_number"]), int(a.get("box_code_size", 7)))
        self.out_channels = c
        self.register_load_state_dict_pre_hook(_rename_legacy_keys)

    # attribute names of the former class (read-only views of the shared parts)
    @property
    def lidar_vfe(self):
        return self.branches["lidar"].vfe if "lidar" in self.branches else None

    @property
    def radar_vfe(self):
        return self.branches["radar"].vfe if "radar" in self.branches else None

    @property
    def pre_fusion_gate(self):
        return self.attention.pre

    @property
    def channel_gate(self):
        return self.attention.channel

    @property
    def spatial_attention(self):
        return self.attention.spatial

    def forward(self, batch_ego: dict) -> dict:
        """Reads ``batch_ego`` (docs/design.md): ``record_len`` (B,) all ones (single vehicle; a list or a
        tensor); ``processed_lidar`` {voxel_features (M, P, 4), voxel_coords (M, 4) [b, z, y, x],
        voxel_num_points (M,)} when LiDAR; ``processed_radar`` (same, radar feature columns) when radar.
        ``modality_available`` ``{lidar: (B,) bool, radar: (B,) bool}``, if present: a vehicle without a sensor
        gets zero features of it and an empty Doppler mask.
        Writes {``psm`` (B, A, H, W), ``rm`` (B, 7A, H, W), ``comm_rate`` 0-dim (0: not cooperative),
        ``doppler_mask`` (B, 1, ny, nx) when a Doppler mask is configured}; H, W = grid / backbone stride.
        Deferred point inputs (``preprocess.args.voxelize_on: device``) are voxelised here first, on the batch's device.
        """
        voxelize_batch_inputs(batch_ego)  # no-op for voxel inputs
        lens = as_lengths(batch_ego["record_len"])  # a list from the collate; a tensor is read once
        B = len(lens)
        if any(n != 1 for n in lens):
            raise ValueError(f"PointPillarRadar is single-vehicle: record_len must be all ones, got {lens}")
        # a sample whose vehicle lacks a sensor (``modality_available``): zero features of it, empty Doppler mask
        avail = {kind: modality_availability(batch_ego, kind, B) for kind in self.branches}
        pillars = []
        for kind, branch in self.branches.items():
            f, c = branch.pillars(batch_ego)
            pillars.append((kind, mask_pillars_by_agent(f, c, avail[kind]), c))
        mask = None
        if self.doppler_mask is not None:
            r = batch_ego["processed_radar"]
            mask = self.doppler_mask(r["voxel_features"], r["voxel_num_points"], r["voxel_coords"], B,
                                     r.get("voxel_dynamic"))
            if avail.get("radar") is not None:
                mask = mask * avail["radar"].to(mask.device, mask.dtype).view(-1, 1, 1, 1)
        st = self.attention
        nx, ny, nz = self.grid_size
        f0 = pillars[0][1]
        S = f0.new_zeros((B, self.bev_channels, ny, nx))
        off = 0
        for kind, f, c in pillars:
            if st.pre is not None:
                # Eq. (6) on the combined BEV S, applied per pillar (identical: S is zero off the pillars)
                f = st.pre.forward_pillars(f, c, mask)
            scatter_pillars_into(S, f, c, off, nz)
            off += self.branches[kind].out_channels // nz
        F_ = self.backbone(S)
        if st.channel is not None:
            F_ = st.channel(F_)
        if st.spatial is not None:
            F_ = st.spatial(F_, DopplerMask.resample(mask, F_.shape[-2:]))
        psm, rm = self.head(F_)
        out = {"psm": psm, "rm": rm, "comm_rate": psm.new_zeros(())}
        if mask is not None:
            out["doppler_mask"] = mask
        return out
