"""Lift-splat camera branch with LiDAR/radar-guided depth (BM2CP's camera branch, vectorised voxel pooling).

Precision and caching: the pixel frustum (depth bin centres x feature-cell centres) is built once per
(feature size, image size, device) and cached in fp32; the camera geometry (inverse intrinsics, rotation,
translation: values up to ~10^4 in the homogeneous pixel coordinates) always runs in fp32 with autocast
switched off, so a mixed-precision (fp16/bf16) run lifts to the same BEV cells as an fp32 run. The BEV
sum-pooling accumulates in fp32 as well.
"""
from __future__ import annotations

import contextlib
from typing import Dict, Optional, Tuple

import torch
import torch.nn as nn
import torch.nn.functional as F

from opencood_radar.errors import ModelConfigError
from opencood_radar.config.model_args import as_float_list, check_args
from .depth_bins import depth_bin_edges, depth_to_bin
from .image_trunk import build_image_trunk

GRID_CONF_KEYS = ["xbound", "ybound", "zbound", "ddiscr", "mode"]
_AUTOCAST_DEVICES = ("cpu", "cuda", "xpu", "mps")
_CACHE_MAX = 8


def _fp32_region(device: torch.device):
    """A context in which autocast is off on ``device`` (no-op for devices autocast does not know, e.g. meta)."""
    if device.type in _AUTOCAST_DEVICES:
        return torch.autocast(device_type=device.type, enabled=False)
    return contextlib.nullcontext()


def sparse_depth_to_cells(depth_map: torch.Tensor, out_hw) -> torch.Tensor:
    """Nearest valid measured depth per feature cell: (M, 1, Hi, Wi) metres (0 = none) -> (M, 1, fH, fW), 0 = none.

    Each cell covers (Hi/fH) x (Wi/fW) pixels; the minimum positive depth inside it is taken (the
    front-most return, as a projected point cloud would occlude what lies behind).
    """
    d = torch.where(depth_map > 0, depth_map, torch.full_like(depth_map, float("inf")))
    m = -F.adaptive_max_pool2d(-d, tuple(out_hw))
    return torch.where(torch.isfinite(m), m, torch.zeros_like(m))


def guide_depth_distribution(prob: torch.Tensor, bin_idx: torch.Tensor) -> torch.Tensor:
    """BM2CP's depth guidance: where a projected depth exists, the predicted distribution is replaced by a one-hot.

    Reads prob (M, D, fH, fW) softmax over D; bin_idx (M, fH, fW) long, -1 = no measurement.
    Returns (M, D, fH, fW).
    """
    D = prob.shape[1]
    has = bin_idx >= 0
    onehot = F.one_hot(bin_idx.clamp(min=0), D).permute(0, 3, 1, 2).to(prob.dtype)
    return torch.where(has[:, None], onehot, prob)


class LiftSplat(nn.Module):
    """Image encoder -> per-cell depth distribution x context features -> frustum points -> BEV (or voxel) pooling.

    Args:
        grid_conf: ``{xbound: [min, max, step], ybound, zbound, ddiscr: [d_min, d_max, bins], mode: LID|UD}``
            (metres, LiDAR frame of the CAV); the grid has nx = (max-min)/step columns, ny rows and
            nz = (zmax - zmin) / zstep height slices.
        out_channels: camera feature channels (BM2CP ``bev_dim``).
        img_downsample: image encoder stride; backbone / trunk_channels: the light built-in encoder
            (``small_cnn`` or a timm model name, then a 1x1 ``depthnet`` to D + C channels), used when
            ``encoder`` is None.
        encoder: optional module ``imgs (M, 3, Hi, Wi) -> (depth_logits (M, D, fH, fW), context (M, C, fH, fW))``
            (BM2CP's image encoder); replaces the light trunk.
        voxel_output: keep the height slices (``camera_voxels`` (N, C, nz, ny, nx), for voxel-level
            modality fusion) instead of summing them into ``camera_bev`` (N, C, ny, nx).
    """

    def __init__(self, grid_conf: dict, out_channels: int, img_downsample: int = 8, backbone: str = "small_cnn",
                 trunk_channels: int = 64, encoder: Optional[nn.Module] = None, voxel_output: bool = False):
        super().__init__()
        g = check_args(grid_conf, "img_params.grid_conf", GRID_CONF_KEYS, GRID_CONF_KEYS)
        self.xb = as_float_list(g["xbound"], "img_params.grid_conf.xbound", 3)
        self.yb = as_float_list(g["ybound"], "img_params.grid_conf.ybound", 3)
        self.zb = as_float_list(g["zbound"], "img_params.grid_conf.zbound", 3)
        dd = as_float_list(g["ddiscr"], "img_params.grid_conf.ddiscr", 3)
        self.d_min, self.d_max, self.D = dd[0], dd[1], int(dd[2])
        self.mode = g["mode"]
        edges = depth_bin_edges(self.d_min, self.d_max, self.D, self.mode)
        self.register_buffer("depth_centres", 0.5 * (edges[1:] + edges[:-1]), persistent=False)
        self.nx = int(round((self.xb[1] - self.xb[0]) / self.xb[2]))
        self.ny = int(round((self.yb[1] - self.yb[0]) / self.yb[2]))
        self.nz = int(round((self.zb[1] - self.zb[0]) / self.zb[2]))
        if self.nx < 1 or self.ny < 1 or self.nz < 1:
            raise ModelConfigError(
                f"img_params.grid_conf: empty grid from xbound {self.xb}, ybound {self.yb}, zbound {self.zb}")
        self.C = int(out_channels)
        self.downsample = int(img_downsample)
        self.voxel_output = bool(voxel_output)
        if encoder is None:
            self.trunk = build_image_trunk(backbone, trunk_channels, img_downsample)
            self.depthnet = nn.Conv2d(trunk_channels, self.D + self.C, 1)
            self.encoder = None
        else:
            self.encoder = encoder
        self._frustum_cache: Dict[tuple, torch.Tensor] = {}

    # -- geometry (fp32, cached) ------------------------------------------------------------------
    def pixel_frustum(self, fH: int, fW: int, Hi: int, Wi: int, device) -> torch.Tensor:
        """(D, fH, fW, 3) fp32 ``(u d, v d, d)`` of every (depth bin centre d, feature cell centre (u, v)) pair,
        pixel centres at integers of the Hi x Wi image. Built once per (fH, fW, Hi, Wi, device), then cached."""
        key = (int(fH), int(fW), int(Hi), int(Wi), str(device))
        fr = self._frustum_cache.get(key)
        if fr is None:
            with _fp32_region(torch.device(device)):
                sy, sx = Hi / fH, Wi / fW
                v = (torch.arange(fH, device=device, dtype=torch.float32) + 0.5) * sy - 0.5
                u = (torch.arange(fW, device=device, dtype=torch.float32) + 0.5) * sx - 0.5
                d = self.depth_centres.to(device=device, dtype=torch.float32)
                dd, vv, uu = torch.meshgrid(d, v, u, indexing="ij")  # (D, fH, fW)
                fr = torch.stack([uu * dd, vv * dd, dd], -1).contiguous()
            if len(self._frustum_cache) >= _CACHE_MAX:
                self._frustum_cache.clear()
            self._frustum_cache[key] = fr
        return fr

    def frustum_points(self, intrins: torch.Tensor, extrinsics: torch.Tensor, fH: int, fW: int, Hi: int, Wi: int) -> torch.Tensor:
        """LiDAR-frame xyz (M, D, fH, fW, 3) metres, fp32, of every (depth bin centre, feature cell centre) pair.

        Reads intrins (M, 3, 3) for the Hi x Wi image (pixel centres at integers), extrinsics (M, 4, 4)
        optical camera (x right, y down, z forward) -> LiDAR. Computed in fp32 with autocast off.
        """
        dev = intrins.device
        pix = self.pixel_frustum(fH, fW, Hi, Wi, dev)
        with _fp32_region(dev):
            K_inv = torch.linalg.inv(intrins.to(torch.float32))
            E = extrinsics.to(torch.float32)
            A = E[:, :3, :3] @ K_inv  # pixel*depth -> LiDAR rotation part, (M, 3, 3)
            t = E[:, :3, 3]
            return torch.einsum("mij,dhwj->mdhwi", A, pix) + t[:, None, None, None, :]

    def voxel_pool(self, feats: torch.Tensor, pts: torch.Tensor, n_cav: int, n_cam: int,
                   keep_z: Optional[bool] = None) -> torch.Tensor:
        """Sum-pool frustum features into the grid with one ``index_add_`` (fp32 accumulation, no host sync:
        points outside the grid go to a discarded slot).

        Reads feats (M, D, fH, fW, C), pts (M, D, fH, fW, 3) LiDAR frame metres, M = n_cav * n_cam.
        Returns (n_cav, C, ny, nx), or (n_cav, C, nz, ny, nx) with ``keep_z`` (default: ``voxel_output``).
        """
        keep_z = self.voxel_output if keep_z is None else bool(keep_z)
        C = feats.shape[-1]
        with _fp32_region(pts.device):
            p = pts.to(torch.float32)
            ix = torch.floor((p[..., 0] - self.xb[0]) / self.xb[2]).long()
            iy = torch.floor((p[..., 1] - self.yb[0]) / self.yb[2]).long()
            iz = torch.floor((p[..., 2] - self.zb[0]) / self.zb[2]).long()
        valid = (ix >= 0) & (ix < self.nx) & (iy >= 0) & (iy < self.ny) & (iz >= 0) & (iz < self.nz)
        nzo = self.nz if keep_z else 1
        if not keep_z:
            iz = torch.zeros_like(iz)
        cav = (torch.arange(feats.shape[0], device=feats.device) // n_cam).view(-1, 1, 1, 1).expand_as(ix)
        cells = nzo * self.ny * self.nx
        flat = cav * cells + (iz * self.ny + iy) * self.nx + ix
        dump = n_cav * cells
        flat = torch.where(valid, flat, torch.full_like(flat, dump))
        grid = torch.zeros(dump + 1, C, device=feats.device, dtype=torch.float32)
        grid.index_add_(0, flat.reshape(-1), feats.reshape(-1, C).to(torch.float32))
        out = grid[:dump].to(feats.dtype).view(n_cav, nzo, self.ny, self.nx, C)
        if keep_z:
            return out.permute(0, 4, 1, 2, 3).contiguous()
        return out[:, 0].permute(0, 3, 1, 2).contiguous()

    # -- encoder --------------------------------------------------------------------------------
    def encode(self, imgs: torch.Tensor):
        """imgs (M, 3, Hi, Wi) -> (depth_logits (M, D, fH, fW), context (M, C, fH, fW))."""
        if self.encoder is not None:
            logits, ctx = self.encoder(imgs)
        else:
            x = self.depthnet(self.trunk(imgs))
            logits, ctx = x[:, : self.D], x[:, self.D:]
        if logits.shape[1] != self.D or ctx.shape[1] != self.C:
            raise ValueError(f"LiftSplat: encoder gave {logits.shape[1]} depth / {ctx.shape[1]} context channels, "
                             f"expected {self.D} / {self.C}")
        return logits, ctx

    def depth_targets(self, depth_map: Optional[torch.Tensor], M: int, Hi: int, Wi: int, fH: int, fW: int) -> Optional[torch.Tensor]:
        """Bin index (M, fH, fW) long of the front-most projected point per feature cell, -1 = none (None without a map)."""
        if depth_map is None:
            return None
        cells = sparse_depth_to_cells(depth_map.reshape(M, 1, Hi, Wi).to(torch.float32), (fH, fW))[:, 0]
        return depth_to_bin(cells, self.d_min, self.d_max, self.D, self.mode)

    def forward(self, image_inputs: dict) -> dict:
        """Camera features of every CAV.

        Reads ``image_inputs``: imgs (N, Ncam, 3, Hi, Wi) normalised; intrins (N, Ncam, 3, 3) for Hi x Wi;
        extrinsics (N, Ncam, 4, 4) optical camera -> CAV LiDAR frame; depth_map (N, Ncam, 1, Hi, Wi)
        metres along the optical axis, 0 = none (optional: no guidance without it).
        Returns ``{camera_bev: (N, C, ny, nx)`` (or ``camera_voxels: (N, C, nz, ny, nx)`` with ``voxel_output``)
        in the CAV's LiDAR frame, ``depth_prob``: (N*Ncam, D, fH, fW) the (guided) depth distribution,
        ``depth_logits``: (N*Ncam, D, fH, fW) the encoder's unguided logits, ``depth_target``: (N*Ncam, fH, fW)
        bin of the projected depth, -1 = none (None without a depth map)}``.
        """
        for k in ("imgs", "intrins", "extrinsics"):
            if k not in image_inputs:
                raise KeyError(f"image_inputs: missing {k!r} (have {sorted(image_inputs)})")
        imgs = image_inputs["imgs"]
        if imgs.dim() != 5 or imgs.shape[2] != 3:
            raise ValueError(f"image_inputs.imgs: expected (N, Ncam, 3, H, W), got {tuple(imgs.shape)}")
        N, Ncam, _, Hi, Wi = imgs.shape
        M = N * Ncam
        logits, ctx = self.encode(imgs.reshape(M, 3, Hi, Wi))
        fH, fW = logits.shape[-2:]
        prob = logits.softmax(dim=1)
        target = self.depth_targets(image_inputs.get("depth_map"), M, Hi, Wi, fH, fW)
        if target is not None:
            prob = guide_depth_distribution(prob, target)
        vol = (prob[:, :, None] * ctx[:, None]).permute(0, 1, 3, 4, 2)  # (M, D, fH, fW, C)
        pts = self.frustum_points(image_inputs["intrins"].reshape(M, 3, 3), image_inputs["extrinsics"].reshape(M, 4, 4),
                                  fH, fW, Hi, Wi)
        out = {"depth_prob": prob, "depth_logits": logits, "depth_target": target}
        out["camera_voxels" if self.voxel_output else "camera_bev"] = self.voxel_pool(vol, pts, N, Ncam)
        return out

    def geometry_cache_size(self) -> int:
        """Number of cached pixel frustums (for tests / diagnostics)."""
        return len(self._frustum_cache)

    def extra_repr(self) -> str:
        return f"D={self.D}, C={self.C}, grid=({self.nx}, {self.ny}, {self.nz}), downsample={self.downsample}"


def grid_shape(grid_conf: dict) -> Tuple[int, int, int]:
    """(nx, ny, nz) of an ``img_params.grid_conf``."""
    xb = as_float_list(grid_conf["xbound"], "img_params.grid_conf.xbound", 3)
    yb = as_float_list(grid_conf["ybound"], "img_params.grid_conf.ybound", 3)
    zb = as_float_list(grid_conf["zbound"], "img_params.grid_conf.zbound", 3)
    return (int(round((xb[1] - xb[0]) / xb[2])), int(round((yb[1] - yb[0]) / yb[2])), int(round((zb[1] - zb[0]) / zb[2])))
