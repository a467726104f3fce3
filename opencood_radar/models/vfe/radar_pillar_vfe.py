"""Velocity-conditioned radar PillarVFE (paper §3.2, Eq. (3)-(5))."""
from __future__ import annotations

from typing import Optional, Sequence

import torch
from torch import nn

# the radar schema owns the column order; indices come from it (read when a module is built)
from opencood_radar.config.radar_schema import VELOCITY_FEATURES, RadarColumns, radar_columns
from opencood_radar.errors import ModelConfigError
from opencood_radar.config.model_args import as_float_list, as_int_list, check_args
from .pfn_layer import RealPoints, apply_on_points, build_pfn, point_offsets, run_pfn_points

RADAR_PILLAR_VFE_KEYS = (
    "use_norm",
    "use_velocity",
    "num_filters",
    "velocity_scale",
    "use_velocity_mlp",
    "velocity_hidden_dim",
    "velocity_embed_dim",
    "use_time_lag",
)


def _col(name: str, columns: Optional[RadarColumns] = None) -> int:
    cols = radar_columns() if columns is None else columns
    try:
        return cols[name]
    except KeyError:
        raise ModelConfigError(f"RADAR_FEATURES {cols.names} has no column {name!r}") from None


def normalise_velocity(v: torch.Tensor, velocity_scale: float) -> torch.Tensor:
    """Velocity normalisation of §3.2: ``v / velocity_scale`` (fixed scale, m/s -> unitless).

    A fixed positive divisor preserves the Doppler sign (receding > 0) and the ratio between the
    components, and brings typical road speeds to O(1). Reads/writes (..., 4).
    """
    return v / float(velocity_scale)


def assemble_radar_features(
    voxel_features: torch.Tensor, velocity_scale: float, columns: Optional[RadarColumns] = None
) -> tuple:
    """Model side of Eq. (3)-(4): reads the radar feature ``f = (x, y, z, v)`` (Eq. 4), built by
    ``opencood_radar.data.doppler.radar_point_features`` with raw m/s, and returns its parts with the
    velocity vector ``v = (v_rel, v_r, v_rx, v_ry)`` (Eq. 3) normalised as §3.2 prescribes.

    Reads ``voxel_features`` (M, P, C), or the real points alone (K, C), with columns ``RADAR_FEATURES``
    (``columns``, default the current schema): x, y, z metres (voxelised
    frame), v_rel m/s (raw Doppler, receding > 0), v_r m/s (ego-compensated, Eq. 1), (v_rx, v_ry)
    m/s = v_r (u_x, u_y), dt s.
    Writes ``(xyz (..., 3), v (..., 4) normalised, dt (..., 1))``; ``f`` is ``cat(xyz, v)``.
    """
    xyz = take_columns(voxel_features, [_col(n, columns) for n in ("x", "y", "z")])
    v = take_columns(voxel_features, [_col(n, columns) for n in VELOCITY_FEATURES])
    dt = take_columns(voxel_features, [_col("dt", columns)])
    return xyz, normalise_velocity(v, velocity_scale), dt


def take_columns(x: torch.Tensor, cols: Sequence[int]) -> torch.Tensor:
    """``x[..., cols]``: a view (no copy, no index kernel) when ``cols`` are consecutive, as in the shipped schema;
    a gathered copy otherwise. Either way the same values."""
    c0 = int(cols[0])
    if list(cols) == list(range(c0, c0 + len(cols))):
        return x[..., c0: c0 + len(cols)]
    return x[..., list(cols)]


class VelocityMLP(nn.Module):
    """Eq. (5): ``v_hat = f_theta(v)``, a two-layer MLP with BatchNorm and PReLU.

    ``Linear(4, hidden) -> BN -> PReLU -> Linear(hidden, embed) -> BN -> PReLU``, applied per point
    (BatchNorm statistics over real points only, see :func:`apply_on_points`).
    """

    def __init__(self, in_channels: int = 4, hidden_dim: int = 16, embed_dim: int = 16):
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(in_channels, hidden_dim, bias=False),
            nn.BatchNorm1d(hidden_dim, eps=1e-3, momentum=0.01),
            nn.PReLU(hidden_dim),
            nn.Linear(hidden_dim, embed_dim, bias=False),
            nn.BatchNorm1d(embed_dim, eps=1e-3, momentum=0.01),
            nn.PReLU(embed_dim),
        )
        self.out_channels = int(embed_dim)

    def forward(self, v: torch.Tensor, mask: Optional[torch.Tensor] = None) -> torch.Tensor:
        """Eq. (5). Reads ``v`` (M, P, 4) normalised velocity vectors with ``mask`` (M, P) real points, writes
        ``v_hat`` (M, P, embed_dim) with padded rows zero; or, without ``mask``, the real points alone: (K, 4) ->
        (K, embed_dim) (what :class:`RadarPillarVFE` passes)."""
        if mask is None:
            return self.net(v)
        return apply_on_points(self.net, v, mask)


class RadarPillarVFE(nn.Module):
    """Radar pillar encoder (§3.2): per point ``[x, y, z, v_hat, p - mean, p - centre, (dt)]`` ->
    PFN -> max-pool over the real points.

    ``use_velocity=False`` is the 'no Vel' ablation (the paper's "Vel" = velocity-conditioned PillarVFE):
    the PFN gets no velocity channel at all (position and offsets only) and there is no MLP.
    ``use_velocity_mlp=False`` (with ``use_velocity``) feeds the normalised ``v`` itself instead of Eq. (5).
    ``use_time_lag=True`` appends the time lag ``dt`` (s) of aggregated history points (§3.1).
    """

    def __init__(
        self,
        num_point_features: int,
        voxel_size: Sequence[float],
        point_cloud_range: Sequence[float],
        num_filters: Sequence[int] = (64,),
        use_norm: bool = True,
        velocity_scale: float = 10.0,
        use_velocity_mlp: bool = True,
        velocity_hidden_dim: int = 16,
        velocity_embed_dim: int = 16,
        use_time_lag: bool = False,
        use_velocity: bool = True,
    ):
        super().__init__()
        if not bool(use_velocity) and bool(use_velocity_mlp):
            raise ModelConfigError("radar_pillar.pillar_vfe.use_velocity_mlp: true needs use_velocity: true (the MLP "
                                   "reads the velocity channels)")
        self.columns = radar_columns()
        if int(num_point_features) != self.columns.dim:
            raise ModelConfigError(
                f"RadarPillarVFE: num_point_features must be {self.columns.dim} (RADAR_FEATURES="
                f"{self.columns.names}), got {num_point_features}"
            )
        if not float(velocity_scale) > 0:
            raise ModelConfigError(f"RadarPillarVFE: velocity_scale must be > 0 (m/s), got {velocity_scale}")
        self.num_point_features = int(num_point_features)
        self.voxel_size = as_float_list(voxel_size, "RadarPillarVFE.voxel_size", 3)
        self.point_cloud_range = as_float_list(point_cloud_range, "RadarPillarVFE.point_cloud_range", 6)
        self.velocity_scale = float(velocity_scale)
        self.use_velocity = bool(use_velocity)
        self.use_velocity_mlp = bool(use_velocity_mlp)
        self.use_time_lag = bool(use_time_lag)
        if not self.use_velocity:
            self.velocity_mlp = None
            v_ch = 0
        elif self.use_velocity_mlp:
            self.velocity_mlp = VelocityMLP(len(VELOCITY_FEATURES), int(velocity_hidden_dim), int(velocity_embed_dim))
            v_ch = self.velocity_mlp.out_channels
        else:
            self.velocity_mlp = None
            v_ch = len(VELOCITY_FEATURES)
        num_filters = as_int_list(num_filters, "RadarPillarVFE.num_filters")
        self.in_channels = 3 + v_ch + 3 + 3 + int(self.use_time_lag)
        self.pfn_layers = build_pfn(self.in_channels, num_filters, bool(use_norm))
        self.out_channels = int(num_filters[-1])

    @classmethod
    def from_config(cls, cfg: dict, num_point_features: int, voxel_size, point_cloud_range) -> "RadarPillarVFE":
        """Build from a ``radar_pillar.pillar_vfe`` section (keys ``RADAR_PILLAR_VFE_KEYS``); unknown keys raise."""
        c = check_args(cfg, "radar_pillar.pillar_vfe", RADAR_PILLAR_VFE_KEYS)
        return cls(num_point_features, voxel_size, point_cloud_range, **c)

    def forward(
        self, voxel_features: torch.Tensor, voxel_num_points: torch.Tensor, voxel_coords: torch.Tensor
    ) -> torch.Tensor:
        """Reads ``voxel_features`` (M, P, C) columns ``RADAR_FEATURES`` (x, y, z m; v_rel, v_r,
        v_rx, v_ry m/s; dt s); ``voxel_num_points`` (M,); ``voxel_coords`` (M, 4) ``[cav_idx, z, y, x]``.
        Writes (M, out_channels) pillar features; padded points have no influence.
        """
        if voxel_features.dim() != 3 or voxel_features.shape[-1] != self.num_point_features:
            raise ValueError(
                f"RadarPillarVFE: voxel_features expected (M, P, {self.num_point_features}) with columns "
                f"{self.columns.names}, got {tuple(voxel_features.shape)}"
            )
        pts = RealPoints(voxel_num_points, voxel_features.shape[1])
        xyz_padded = take_columns(voxel_features, [_col(n, self.columns) for n in ("x", "y", "z")])
        f_cluster, f_center = point_offsets(xyz_padded, pts, voxel_coords, self.voxel_size, self.point_cloud_range)
        # every per-point stage on the K real points only (Eq. (3)-(5) read one point at a time)
        xyz, v, dt = assemble_radar_features(pts.gather(voxel_features), self.velocity_scale, self.columns)
        v_hat = self.velocity_mlp(v) if self.velocity_mlp is not None else v  # Eq. (5) per point
        feats = [xyz, v_hat, f_cluster, f_center] if self.use_velocity else [xyz, f_cluster, f_center]
        if self.use_time_lag:
            feats.append(dt)
        return run_pfn_points(self.pfn_layers, torch.cat(feats, dim=-1), pts)
