"""Pillar-BEV x camera-BEV modality fusion with a learned per-cell gate (BM2CP-style modality fusion)."""
from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F


class ModalityGateFusion(nn.Module):
    """out = Conv1x1([g_p * P, g_c * C]) with (g_p, g_c) = sigmoid(Conv3x3([P, C])) per cell.

    The camera map is resized (bilinear) to the pillar grid when the two grids differ in resolution
    but cover the same metric extent (checked by the detector).
    """

    def __init__(self, pillar_channels: int, camera_channels: int, out_channels: int):
        super().__init__()
        cin = int(pillar_channels) + int(camera_channels)
        self.gate = nn.Conv2d(cin, 2, 3, padding=1)
        self.proj = nn.Sequential(nn.Conv2d(cin, out_channels, 1, bias=False), nn.BatchNorm2d(out_channels), nn.ReLU(inplace=True))
        self.out_channels = int(out_channels)

    def forward(self, pillar_bev: torch.Tensor, camera_bev: torch.Tensor) -> torch.Tensor:
        """Reads pillar_bev (N, Cp, ny, nx), camera_bev (N, Cc, ny', nx') in the CAV's LiDAR frame; writes (N, out, ny, nx)."""
        if camera_bev.shape[-2:] != pillar_bev.shape[-2:]:
            camera_bev = F.interpolate(camera_bev, size=pillar_bev.shape[-2:], mode="bilinear", align_corners=False)
        g = torch.sigmoid(self.gate(torch.cat([pillar_bev, camera_bev], 1)))
        return self.proj(torch.cat([pillar_bev * g[:, :1], camera_bev * g[:, 1:]], 1))
