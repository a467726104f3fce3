"""Lift-splat camera BEV with LiDAR/radar-guided depth (BM2CP's camera branch, vectorised voxel pooling)."""
from __future__ import annotations


import torch
import torch.nn as nn
import torch.nn.functional as F

from opencood_radar.errors import ModelConfigError
from ..vfe.args import as_float_list, check_keys
from .depth_bins import depth_bin_edges, depth_to_bin
from .image_trunk import build_image_trunk

GRID_CONF_KEYS = ["xbound", "ybound", "zbound", "ddiscr", "mode"]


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
    """Image trunk -> per-cell depth distribution x context features -> frustum points -> BEV sum-pooling.

    Args:
        grid_conf: ``{xbound: [min, max, step], ybound, zbound, ddiscr: [d_min, d_max, bins], mode: LID|UD}``
            (metres, LiDAR frame of the CAV); the BEV has nx = (max-min)/step columns, ny rows; all points
            inside zbound are summed into one BEV cell.
        out_channels: camera BEV channels (BM2CP ``bev_dim``).
        img_downsample: image trunk stride; backbone: ``small_cnn`` or a timm model name.
    """

    def __init__(self, grid_conf: dict, out_channels: int, img_downsample: int = 8, backbone: str = "small_cnn",
                 trunk_channels: int = 64):
        super().__init__()
        g = check_keys(grid_conf, "img_params.grid_conf", GRID_CONF_KEYS, GRID_CONF_KEYS)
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
        if self.nx < 1 or self.ny < 1:
            raise ModelConfigError(f"img_params.grid_conf: empty BEV grid from xbound {self.xb}, ybound {self.yb}")
        self.C = int(out_channels)
        self.trunk = build_image_trunk(backbone, trunk_channels, img_downsample)
        self.depthnet = nn.Conv2d(trunk_channels, self.D + self.C, 1)
        self.downsample = int(img_downsample)

    def frustum_points(self, intrins: torch.Tensor, extrinsics: torch.Tensor, fH: int, fW: int, Hi: int, Wi: int) -> torch.Tensor:
        """LiDAR-frame xyz (M, D, fH, fW, 3) metres of every (depth bin centre, feature cell centre) pair.

        Reads intrins (M, 3, 3) for the Hi x Wi image (pixel centres at integers), extrinsics (M, 4, 4)
        optical camera (x right, y down, z forward) -> LiDAR.
        """
        dev, dt = intrins.device, intrins.dtype
        sy, sx = Hi / fH, Wi / fW
        v = (torch.arange(fH, device=dev, dtype=dt) + 0.5) * sy - 0.5
        u = (torch.arange(fW, device=dev, dtype=dt) + 0.5) * sx - 0.5
        d = self.depth_centres.to(dev, dt)
        dd, vv, uu = torch.meshgrid(d, v, u, indexing="ij")  # (D, fH, fW)
        pix = torch.stack([uu * dd, vv * dd, dd], -1)  # homogeneous pixel times depth
        cam = torch.einsum("mij,dhwj->mdhwi", torch.linalg.inv(intrins), pix)
        R, t = extrinsics[:, :3, :3], extrinsics[:, :3, 3]
        return torch.einsum("mij,mdhwj->mdhwi", R, cam) + t[:, None, None, None, :]

    def voxel_pool(self, feats: torch.Tensor, pts: torch.Tensor, n_cav: int, n_cam: int) -> torch.Tensor:
        """Sum-pool frustum features into the BEV grid with one ``index_add_``.

        Reads feats (M, D, fH, fW, C), pts (M, D, fH, fW, 3) LiDAR frame metres, M = n_cav * n_cam.
        Returns (n_cav, C, ny, nx).
        """
        C = feats.shape[-1]
        ix = torch.floor((pts[..., 0] - self.xb[0]) / self.xb[2]).long()
        iy = torch.floor((pts[..., 1] - self.yb[0]) / self.yb[2]).long()
        z = pts[..., 2]
        valid = (ix >= 0) & (ix < self.nx) & (iy >= 0) & (iy < self.ny) & (z >= self.zb[0]) & (z < self.zb[1])
        cav = (torch.arange(feats.shape[0], device=feats.device) // n_cam).view(-1, 1, 1, 1).expand_as(ix)
        flat = (cav * self.ny + iy) * self.nx + ix
        bev = feats.new_zeros(n_cav * self.ny * self.nx, C)
        bev.index_add_(0, flat[valid], feats[valid])
        return bev.view(n_cav, self.ny, self.nx, C).permute(0, 3, 1, 2).contiguous()

    def forward(self, image_inputs: dict) -> dict:
        """Camera BEV of every CAV.

        Reads ``image_inputs``: imgs (N, Ncam, 3, Hi, Wi) normalised; intrins (N, Ncam, 3, 3) for Hi x Wi;
        extrinsics (N, Ncam, 4, 4) optical camera -> CAV LiDAR frame; depth_map (N, Ncam, 1, Hi, Wi)
        metres along the optical axis, 0 = none (optional: no guidance without it).
        Returns ``{camera_bev: (N, C, ny, nx) in the CAV's LiDAR frame, depth_prob: (N*Ncam, D, fH, fW)
        the (guided) depth distribution}``.
        """
        for k in ("imgs", "intrins", "extrinsics"):
            if k not in image_inputs:
                raise KeyError(f"image_inputs: missing {k!r} (have {sorted(image_inputs)})")
        imgs = image_inputs["imgs"]
        N, Ncam, _, Hi, Wi = imgs.shape
        M = N * Ncam
        x = self.trunk(imgs.reshape(M, 3, Hi, Wi))
        fH, fW = x.shape[-2:]
        x = self.depthnet(x)
        prob = x[:, : self.D].softmax(dim=1)
        ctx = x[:, self.D:]
        dmap = image_inputs.get("depth_map")
        if dmap is not None:
            cells = sparse_depth_to_cells(dmap.reshape(M, 1, Hi, Wi).to(prob.dtype), (fH, fW))[:, 0]
            prob = guide_depth_distribution(prob, depth_to_bin(cells, self.d_min, self.d_max, self.D, self.mode))
        vol = (prob[:, :, None] * ctx[:, None]).permute(0, 1, 3, 4, 2)  # (M, D, fH, fW, C)
        pts = self.frustum_points(image_inputs["intrins"].reshape(M, 3, 3).to(prob.dtype),
                                  image_inputs["extrinsics"].reshape(M, 4, 4).to(prob.dtype), fH, fW, Hi, Wi)
        return {"camera_bev": self.voxel_pool(vol, pts, N, Ncam), "depth_prob": prob}
