"""PointPillars pillar feature encoder (LiDAR), OpenCOOD ``pillar_vfe`` semantics, padding-exact."""
from __future__ import annotations

from typing import Sequence

import torch
from torch import nn

from opencood_radar.errors import ModelConfigError
from opencood_radar.config.model_args import as_float_list, as_int_list, check_args
from .pfn_layer import RealPoints, build_pfn, point_offsets, run_pfn_points

PILLAR_VFE_KEYS = ("use_norm", "with_distance", "use_absolute_xyz", "num_filters")


class PillarVFE(nn.Module):
    """Per-pillar encoder: PointPillars augmentation -> PFN layers -> max-pool over real points.

    Per point the feature is ``[p (C, or C-3 without absolute xyz), p_xyz - mean (3),
    p_xyz - pillar centre (3), (|p_xyz| if with_distance)]``, the first three input columns
    being x, y, z in metres in the voxelised (CAV LiDAR or ego) frame.
    """

    def __init__(
        self,
        num_point_features: int,
        voxel_size: Sequence[float],
        point_cloud_range: Sequence[float],
        num_filters: Sequence[int] = (64,),
        use_norm: bool = True,
        with_distance: bool = False,
        use_absolute_xyz: bool = True,
    ):
        super().__init__()
        if int(num_point_features) < 3:
            raise ModelConfigError(f"PillarVFE: num_point_features must be >= 3 (x, y, z first), got {num_point_features}")
        self.num_point_features = int(num_point_features)
        self.voxel_size = as_float_list(voxel_size, "PillarVFE.voxel_size", 3)
        self.point_cloud_range = as_float_list(point_cloud_range, "PillarVFE.point_cloud_range", 6)
        self.use_norm = bool(use_norm)
        self.with_distance = bool(with_distance)
        self.use_absolute_xyz = bool(use_absolute_xyz)
        num_filters = as_int_list(num_filters, "PillarVFE.num_filters")
        in_ch = self.num_point_features + 6 if self.use_absolute_xyz else self.num_point_features + 3
        in_ch += int(self.with_distance)
        self.in_channels = in_ch
        self.pfn_layers = build_pfn(in_ch, num_filters, self.use_norm)
        self.out_channels = int(num_filters[-1])

    @classmethod
    def from_config(cls, cfg: dict, num_point_features: int, voxel_size, point_cloud_range) -> "PillarVFE":
        """Build from OpenCOOD's ``pillar_vfe`` section (keys ``use_norm, with_distance,
        use_absolute_xyz, num_filters``); any other key raises :class:`ModelConfigError`."""
        c = check_args(cfg, "pillar_vfe", PILLAR_VFE_KEYS)
        return cls(num_point_features, voxel_size, point_cloud_range, **c)

    def forward(
        self, voxel_features: torch.Tensor, voxel_num_points: torch.Tensor, voxel_coords: torch.Tensor
    ) -> torch.Tensor:
        """Reads ``voxel_features`` (M, P, C) float, columns ``[x, y, z, ...]`` (metres, voxelised
        frame; LiDAR: ``[x, y, z, intensity]``); ``voxel_num_points`` (M,) int real points per pillar;
        ``voxel_coords`` (M, 4) int ``[cav_idx, z, y, x]``.
        Writes (M, out_channels) pillar features. Padded points (rows >= voxel_num_points) have no
        influence, in train and eval mode alike.
        """
        if voxel_features.dim() != 3 or voxel_features.shape[-1] != self.num_point_features:
            raise ValueError(
                f"PillarVFE: voxel_features expected (M, P, {self.num_point_features}), got {tuple(voxel_features.shape)}"
            )
        pts = RealPoints(voxel_num_points, voxel_features.shape[1])
        f_cluster, f_center = point_offsets(voxel_features[..., :3], pts, voxel_coords, self.voxel_size,
                                            self.point_cloud_range)
        p = pts.gather(voxel_features)  # (K, C): every per-point stage runs on the real points only
        feats = [p if self.use_absolute_xyz else p[:, 3:], f_cluster, f_center]
        if self.with_distance:
            feats.append(torch.linalg.norm(p[:, :3], dim=-1, keepdim=True))
        return run_pfn_points(self.pfn_layers, torch.cat(feats, dim=-1), pts)
