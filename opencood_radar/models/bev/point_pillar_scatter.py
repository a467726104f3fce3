"""Scatter pillar features onto the dense BEV grid (z slices stacked into channels when nz > 1)."""
from __future__ import annotations

from typing import Sequence

import torch
from torch import nn

from opencood_radar.errors import ModelConfigError
from ..debug_mode import debug_checks
from opencood_radar.config.model_args import as_int_list, check_args


class PointPillarScatter(nn.Module):
    """Dense BEV canvas from sparse pillars; ``out_channels = num_features * nz``.

    Channel order for ``nz > 1``: channel ``c * nz + z`` holds feature ``c`` of z slice ``z``
    (OpenPCDet's 3D-pillar scatter layout).
    """

    def __init__(self, num_features: int, grid_size: Sequence[int]):
        super().__init__()
        nx, ny, nz = as_int_list(grid_size, "PointPillarScatter.grid_size", 3)
        if min(nx, ny, nz) < 1:
            raise ModelConfigError(f"PointPillarScatter.grid_size: expected positive (nx, ny, nz), got {grid_size!r}")
        self.num_features = int(num_features)
        self.nx, self.ny, self.nz = nx, ny, nz
        self.grid_size = (nx, ny, nz)
        self.out_channels = self.num_features * nz

    @classmethod
    def from_config(cls, cfg: dict) -> "PointPillarScatter":
        """OpenCOOD's ``point_pillar_scatter`` section: ``{num_features, grid_size}``."""
        c = check_args(cfg, "point_pillar_scatter", ("num_features", "grid_size"), ("num_features", "grid_size"))
        return cls(c["num_features"], c["grid_size"])

    def forward(self, pillar_features: torch.Tensor, coords: torch.Tensor, batch_size: int) -> torch.Tensor:
        """Reads ``pillar_features`` (M, C) with C = num_features; ``coords`` (M, 4) int
        ``[cav_idx, z, y, x]`` (cav_idx < batch_size); ``batch_size`` = number of canvases (CAVs).
        Writes (batch_size, C * nz, ny, nx); empty cells are 0 (x along width, y along height).
        """
        if pillar_features.dim() != 2 or pillar_features.shape[1] != self.num_features:
            raise ValueError(
                f"PointPillarScatter: pillar_features expected (M, {self.num_features}), got {tuple(pillar_features.shape)}"
            )
        if coords.shape != (pillar_features.shape[0], 4):
            raise ValueError(f"PointPillarScatter: coords expected ({pillar_features.shape[0]}, 4), got {tuple(coords.shape)}")
        c = coords.long()
        b, z, y, x = c[:, 0], c[:, 1], c[:, 2], c[:, 3]
        upper = c.new_tensor([int(batch_size), self.nz, self.ny, self.nx])
        if debug_checks() and c.numel() and bool(((c < 0) | (c >= upper)).any()):
            raise ValueError(
                f"PointPillarScatter: coords out of the grid (batch_size={batch_size}, nz={self.nz}, "
                f"ny={self.ny}, nx={self.nx}); max coords {c.max(dim=0).values.tolist()}"
            )
        C = self.num_features
        cells = self.nz * self.ny * self.nx
        canvas = pillar_features.new_zeros(batch_size * cells, C)
        flat = b * cells + z * (self.ny * self.nx) + y * self.nx + x
        canvas = canvas.index_copy(0, flat, pillar_features)  # differentiable w.r.t. pillar_features
        canvas = canvas.view(batch_size, self.nz, self.ny, self.nx, C).permute(0, 4, 1, 2, 3)
        return canvas.reshape(batch_size, C * self.nz, self.ny, self.nx)
