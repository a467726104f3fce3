"""Pillar Feature Net layer shared by :class:`PillarVFE` and :class:`RadarPillarVFE`, plus the
padding-aware helpers both use (point mask, PointPillars offsets, masked max-pool).

Padding: a voxel tensor ``(M, P, C)`` holds ``voxel_num_points[m]`` real points in rows ``0..n-1``
and padding after them. Here padded points never influence the result: BatchNorm statistics are
taken over the real points only and the max-pool ignores padded rows. (OpenCOOD zeroes padded
points, which still pass through Linear+BN and can win the max; we deliberately do not.)

Two forms of the same computation: the padded one (:func:`pillar_offsets`, :func:`apply_on_points`,
:func:`masked_max`, :func:`run_pfn`) and the point-list one the VFEs run (:class:`RealPoints`,
:func:`run_pfn_points`): the K real points gathered once, every per-point stage on (K, C) and the pillar max a
scatter-max over the pillar index, so no (M, P, C) tensor is built past the input (a radar pillar holds one to
three of its P = 16 / 32 slots). Both give the same values (tested).
"""
from __future__ import annotations

from typing import Sequence

import torch
from torch import nn


def point_mask(voxel_num_points: torch.Tensor, max_points: int) -> torch.Tensor:
    """Bool ``(M, P)``: True for the real points of each voxel (row ``p < voxel_num_points[m]``)."""
    idx = torch.arange(max_points, device=voxel_num_points.device).unsqueeze(0)
    return idx < voxel_num_points.long().unsqueeze(1)


def apply_on_points(module: nn.Module, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Apply a per-point ``module`` (``(K, Cin) -> (K, Cout)``) to the real points of ``x`` only.

    Reads ``x`` (M, P, Cin), ``mask`` (M, P) bool; writes (M, P, Cout) with padded rows zero.
    BatchNorm inside ``module`` therefore sees the real points only.
    """
    idx = mask.reshape(-1).nonzero().squeeze(1)  # the rows x[mask] reads, in its order (one nonzero, not two)
    flat = module(x.reshape(-1, x.shape[-1]).index_select(0, idx))
    out = flat.new_zeros(x.shape[0] * x.shape[1], flat.shape[-1])
    return out.index_copy_(0, idx, flat).view(x.shape[0], x.shape[1], flat.shape[-1])


def masked_max(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Max over the real points: ``(M, P, C), (M, P) -> (M, C)``; a voxel with no point gives 0."""
    neg = torch.finfo(x.dtype).min
    out = x.masked_fill(~mask.unsqueeze(-1), neg).max(dim=1).values
    empty = ~mask.any(dim=1)
    if bool(empty.any()):
        out = out.masked_fill(empty.unsqueeze(-1), 0.0)
    return out


def pillar_offsets(
    xyz: torch.Tensor,
    mask: torch.Tensor,
    voxel_coords: torch.Tensor,
    voxel_size: Sequence[float],
    point_cloud_range: Sequence[float],
) -> tuple:
    """PointPillars point augmentation: offsets to the pillar's point mean and to the pillar centre.

    Reads ``xyz`` (M, P, 3) metres in the voxelised frame; ``mask`` (M, P) real points;
    ``voxel_coords`` (M, 4) int ``[cav_idx, z, y, x]`` voxel indices; ``voxel_size`` (3,) metres;
    ``point_cloud_range`` (6,) metres ``[x0, y0, z0, x1, y1, z1]``.
    Writes ``(f_cluster, f_center)``, each (M, P, 3) metres (padded rows zero):
    ``f_cluster = p - mean(real points)``, ``f_center = p - (origin + (idx + 0.5) * voxel_size)``.
    """
    m = mask.unsqueeze(-1).to(xyz.dtype)
    n = m.sum(dim=1, keepdim=True).clamp(min=1.0)
    mean = (xyz * m).sum(dim=1, keepdim=True) / n
    f_cluster = (xyz - mean) * m
    vs = xyz.new_tensor([float(v) for v in voxel_size])
    origin = xyz.new_tensor([float(v) for v in point_cloud_range[:3]])
    idx_xyz = voxel_coords[:, [3, 2, 1]].to(xyz.dtype)  # (x, y, z) indices
    centre = origin + (idx_xyz + 0.5) * vs  # (M, 3)
    f_center = (xyz - centre.unsqueeze(1)) * m
    return f_cluster, f_center


class PFNLayer(nn.Module):
    """One PointPillars PFN layer: Linear (+ BatchNorm1d) + ReLU per point, then max over the pillar.

    A non-last layer outputs ``out_channels // 2`` per point and concatenates the pillar max to each
    point (OpenCOOD/OpenPCDet semantics), so its per-point output has ``out_channels`` channels.
    """

    def __init__(self, in_channels: int, out_channels: int, use_norm: bool = True, last_layer: bool = False):
        super().__init__()
        self.last_layer = bool(last_layer)
        if not self.last_layer and out_channels % 2:
            raise ValueError(f"PFNLayer: a non-last layer needs an even out_channels, got {out_channels}")
        units = out_channels if self.last_layer else out_channels // 2
        layers = [nn.Linear(in_channels, units, bias=not use_norm)]
        if use_norm:
            layers.append(nn.BatchNorm1d(units, eps=1e-3, momentum=0.01))
        layers.append(nn.ReLU())
        self.point_net = nn.Sequential(*layers)
        self.out_channels = int(out_channels)

    def forward(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """Reads ``x`` (M, P, Cin) per-point features, ``mask`` (M, P) bool real points.

        Writes (M, Cout) pillar features if last layer, else (M, P, Cout) per-point features with
        padded rows zero.
        """
        h = apply_on_points(self.point_net, x, mask)
        pooled = masked_max(h, mask)  # (M, units)
        if self.last_layer:
            return pooled
        out = torch.cat([h, pooled.unsqueeze(1).expand_as(h)], dim=-1)
        return out * mask.unsqueeze(-1).to(out.dtype)


class RealPoints:
    """The real points of a padded voxel tensor: ``idx`` (K,) their rows in the flattened (M * P) layout (pillar
    order, then slot order), ``pillar`` (K,) the pillar of each, ``mask`` (M, P) and ``num_pillars`` M."""

    def __init__(self, voxel_num_points: torch.Tensor, max_points: int):
        self.mask = point_mask(voxel_num_points, max_points)
        self.idx = self.mask.reshape(-1).nonzero().squeeze(1)
        self.pillar = torch.div(self.idx, int(max_points), rounding_mode="floor")
        self.num_pillars = int(voxel_num_points.shape[0])

    def gather(self, x: torch.Tensor) -> torch.Tensor:
        """(M, P, C) -> (K, C): the real points' rows."""
        return x.reshape(-1, x.shape[-1]).index_select(0, self.idx)

    def per_pillar(self, x: torch.Tensor) -> torch.Tensor:
        """(M, C) -> (K, C): each point's pillar row."""
        return x.index_select(0, self.pillar)

    def pillar_max(self, h: torch.Tensor) -> torch.Tensor:
        """(K, C) -> (M, C): max over each pillar's points (:func:`masked_max`; a pillar with no point: 0), with
        :func:`masked_max`'s gradient too (:class:`_PillarMax`)."""
        return _PillarMax.apply(h, self.pillar, self.num_pillars)


class _PillarMax(torch.autograd.Function):
    """Scatter-max of points over their pillars whose gradient goes to the *first* point (in slot order) holding
    each maximum, as ``torch.max(dim=1)`` on the padded tensor gives it. (``scatter_reduce``'s own backward splits
    the gradient evenly among tied points; float32 ties do occur among a million points, and the split would
    change a training run's numerics against the padded form.)"""

    @staticmethod
    def forward(ctx, h, pillar, num_pillars):
        index = pillar.unsqueeze(1).expand_as(h)
        out = h.new_zeros(num_pillars, h.shape[1]).scatter_reduce(0, index, h, "amax", include_self=False)
        ctx.k = h.shape[0]
        if ctx.needs_input_grad[0]:
            k = h.shape[0]
            pos = torch.arange(k, device=h.device).unsqueeze(1).expand_as(h)
            holds = torch.where(h == out.index_select(0, pillar), pos, torch.full_like(pos, k))
            first = torch.full((num_pillars, h.shape[1]), k, dtype=torch.long, device=h.device)
            ctx.save_for_backward(first.scatter_reduce(0, index, holds, "amin", include_self=True))
        return out

    @staticmethod
    def backward(ctx, grad):
        first, = ctx.saved_tensors
        g = grad.new_zeros(ctx.k + 1, grad.shape[1])  # row k takes the pillars without points (dropped)
        g.scatter_(0, first, grad)
        return g[: ctx.k], None, None


def point_offsets(xyz: torch.Tensor, pts: RealPoints, voxel_coords: torch.Tensor, voxel_size: Sequence[float],
                  point_cloud_range: Sequence[float]) -> tuple:
    """:func:`pillar_offsets` for the real points: reads ``xyz`` (M, P, 3) (the pillar means are summed over the
    padded slots as there, so the values are the same), writes ``(f_cluster, f_center)``, each (K, 3)."""
    m = pts.mask.unsqueeze(-1).to(xyz.dtype)
    n = m.sum(dim=1).clamp(min=1.0)
    mean = (xyz * m).sum(dim=1) / n  # (M, 3)
    vs = xyz.new_tensor([float(v) for v in voxel_size])
    origin = xyz.new_tensor([float(v) for v in point_cloud_range[:3]])
    centre = origin + (voxel_coords[:, [3, 2, 1]].to(xyz.dtype) + 0.5) * vs  # (M, 3)
    xyz_k = pts.gather(xyz)
    return xyz_k - pts.per_pillar(mean), xyz_k - pts.per_pillar(centre)


def run_pfn_points(layers: nn.ModuleList, features: torch.Tensor, pts: RealPoints) -> torch.Tensor:
    """:func:`run_pfn` on the real points: (K, Cin) -> (M, Cout). A non-last layer's per-point output is
    ``[h, pillar max of h]`` (OpenCOOD / OpenPCDet), as in :meth:`PFNLayer.forward`."""
    x = features
    for layer in layers:
        h = layer.point_net(x)
        pooled = pts.pillar_max(h)
        if layer.last_layer:
            return pooled
        x = torch.cat([h, pts.per_pillar(pooled)], dim=-1)
    return x


def build_pfn(in_channels: int, num_filters: Sequence[int], use_norm: bool) -> nn.ModuleList:
    """Stack of :class:`PFNLayer` with widths ``num_filters`` (the last one pools)."""
    filters = [int(in_channels)] + [int(f) for f in num_filters]
    if len(filters) < 2:
        raise ValueError("num_filters: expected at least one filter width, got []")
    return nn.ModuleList(
        PFNLayer(filters[i], filters[i + 1], use_norm=use_norm, last_layer=(i == len(filters) - 2))
        for i in range(len(filters) - 1)
    )


def run_pfn(layers: nn.ModuleList, features: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Run a PFN stack: (M, P, Cin) -> (M, Cout)."""
    x = features
    for layer in layers:
        x = layer(x, mask)
    return x
