"""Lift-splat camera branch with LiDAR/radar-guided depth (BM2CP's camera branch, vectorised voxel pooling).

By default every rule is the released BM2CP code's (github.com/byzhaoAI/BM2CP, ``opencood/models/
point_pillar_bm2cp.py``, class ``PointPillarBM2CP``, and its dataset); each departure of ours is a named
option of ``img_params.lift_splat`` (:data:`LIFT_SPLAT_OPTIONS`, first value = default = released):

* ``depth_samples: bin_start`` -- the frustum's depths are the bin starts (``create_frustum`` takes
  ``depth_discretization`` of ``camera_utils.py``: ``d_min`` + the cumulated widths of the bins below);
  ``bin_centre``: the middle of each bin (ours before);
* ``pixel_samples: linspace`` -- the frustum's pixel positions are ``linspace(0, W - 1, fW)`` and
  ``linspace(0, H - 1, fH)`` of the image (``create_frustum``): the first and last feature columns sit on the
  image's first and last pixel; ``cell_centre``: the centre of the pixels each feature cell covers (ours before);
* ``index: trunc`` -- the voxel index of a frustum point is ``((p - lower) / step).long()`` (``voxel_pooling``):
  truncation toward zero, so points up to one cell below / left of the grid land in cell 0; ``floor``: those
  points are dropped (ours before);
* ``depth_guidance: dataset_levels`` -- the released dataset (``lidar_camera_intermediate_fusion_dataset_v2.py``,
  ``generate_depth_map``) keeps the projected points with ``depth >= d_min`` and writes per pixel the smallest
  level ``bisect_left(starts, d) - 1`` (-1 = none; a depth on ``d_min`` itself is level -1); the model
  (``bm2cp_modules/sensor_blocks.py``, ``ImgCamEncode.forward``) min-pools the levels to the feature cells and
  replaces the predicted distribution by the one-hot level where ``depth_map > 0``: level 0 (the first bin)
  never guides, a depth at or beyond ``d_max`` guides to the last bin. Here: the nearest point beyond ``d_min``
  per cell, :func:`~.depth_bins.depth_to_level`, guided where the level is >= 1. ``nearest_bin`` (ours before):
  the nearest point of any depth per cell, its bin by :func:`~.depth_bins.depth_to_bin` (floor; -1, no
  guidance, when that point is nearer than ``d_min`` or at / beyond ``d_max``), every bin guides.

``depth_target`` (for our optional depth supervision) is the guiding bin under either rule, -1 = none.

Precision and caching: the pixel frustum (depth samples x pixel samples) is built once per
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
from .depth_bins import depth_bin_edges, depth_to_bin, depth_to_level
from .image_trunk import build_image_trunk

GRID_CONF_KEYS = ["xbound", "ybound", "zbound", "ddiscr", "mode"]
#: ``img_params.lift_splat``: option -> its values, the first the default (the released BM2CP code's rule)
LIFT_SPLAT_OPTIONS = {"depth_samples": ("bin_start", "bin_centre"), "pixel_samples": ("linspace", "cell_centre"),
                      "index": ("trunc", "floor"), "depth_guidance": ("dataset_levels", "nearest_bin")}
LIFT_SPLAT_WHERE = "model.args.img_params.lift_splat"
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


def lift_splat_options(cfg: Optional[dict], where: str = LIFT_SPLAT_WHERE) -> Dict[str, str]:
    """The ``img_params.lift_splat`` section with its defaults filled (:data:`LIFT_SPLAT_OPTIONS`); an unknown
    key or value is a :class:`ModelConfigError` naming it."""
    c = check_args(cfg, where, list(LIFT_SPLAT_OPTIONS))
    out = {}
    for key, values in LIFT_SPLAT_OPTIONS.items():
        v = c.get(key, values[0])
        if v not in values:
            raise ModelConfigError(f"{where}.{key}: expected one of {', '.join(values)} (default {values[0]}: the "
                                   f"released BM2CP code's rule), got {v!r}")
        out[key] = v
    return out


def check_voxel_grid(grid_conf: dict, lidar_range, voxel_size, where: str = "model.args.img_params.grid_conf") -> None:
    """The camera grid of voxel-level fusion (BM2CP): ``xbound`` / ``ybound`` must be the point-cloud voxel
    grid's x / y (``lidar_range`` bounds, ``voxel_size`` steps); ``zbound`` may span another height but must give
    as many slices as the point-cloud grid (the released BM2CP fuses the two grids slice by slice: its OPV2V
    YAML lifts into one 20 m slab ``[-10, 10, 20]`` over a point-cloud grid of one 4 m slice over [-3, 1]).
    Each violation is a :class:`ModelConfigError` naming the key and what was expected."""
    r = as_float_list(lidar_range, "model.args.lidar_range", 6)
    v = as_float_list(voxel_size, "model.args.voxel_size", 3)
    for i, key in enumerate(("xbound", "ybound")):
        want = [r[i], r[i + 3], v[i]]
        b = as_float_list(grid_conf.get(key, []), f"{where}.{key}", 3)
        if any(abs(x - y) > 1e-6 for x, y in zip(b, want)):
            raise ModelConfigError(f"{where}.{key}: expected {want} (the point-cloud voxel grid: lidar_range and "
                                   f"voxel_size; voxel-level fusion), got {b}")
    zb = as_float_list(grid_conf.get("zbound", []), f"{where}.zbound", 3)
    nz_pc, nz_cam = int(round((r[5] - r[2]) / v[2])), (int(round((zb[1] - zb[0]) / zb[2])) if zb[2] > 0 else 0)
    if nz_cam != nz_pc:
        raise ModelConfigError(f"{where}.zbound: {zb} gives {nz_cam} height slice(s), the point-cloud voxel grid has "
                               f"{nz_pc} (voxel-level fusion fuses slice by slice); expected [zmin, zmax, step] with "
                               f"(zmax - zmin) / step = {nz_pc}, e.g. [{r[2]}, {r[5]}, {v[2]}]")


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
        options: ``img_params.lift_splat`` (module docstring; None = the released BM2CP rules);
            options_where: its name in error messages.
    """

    def __init__(self, grid_conf: dict, out_channels: int, img_downsample: int = 8, backbone: str = "small_cnn",
                 trunk_channels: int = 64, encoder: Optional[nn.Module] = None, voxel_output: bool = False,
                 options: Optional[dict] = None, options_where: str = LIFT_SPLAT_WHERE):
        super().__init__()
        self.options = lift_splat_options(options, options_where)
        g = check_args(grid_conf, "img_params.grid_conf", GRID_CONF_KEYS, GRID_CONF_KEYS)
        self.xb = as_float_list(g["xbound"], "img_params.grid_conf.xbound", 3)
        self.yb = as_float_list(g["ybound"], "img_params.grid_conf.ybound", 3)
        self.zb = as_float_list(g["zbound"], "img_params.grid_conf.zbound", 3)
        dd = as_float_list(g["ddiscr"], "img_params.grid_conf.ddiscr", 3)
        self.d_min, self.d_max, self.D = dd[0], dd[1], int(dd[2])
        self.mode = g["mode"]
        edges = depth_bin_edges(self.d_min, self.d_max, self.D, self.mode)
        self.register_buffer("depth_centres", 0.5 * (edges[1:] + edges[:-1]), persistent=False)
        self.register_buffer("depth_starts", edges[:-1].clone(), persistent=False)
        self.first_start = float(edges[0])  # d_min in fp32: the released levels start above it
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
    def frustum_depths(self) -> torch.Tensor:
        """(D,) the frustum's depth samples: the bin starts (``depth_samples: bin_start``) or centres."""
        return self.depth_starts if self.options["depth_samples"] == "bin_start" else self.depth_centres

    def pixel_samples(self, n: int, size: int, device) -> torch.Tensor:
        """(n,) fp32 pixel positions (pixel centres at integers) of n feature rows / columns over ``size`` pixels:
        ``linspace(0, size - 1, n)`` (``pixel_samples: linspace``) or the centres of the cells."""
        if self.options["pixel_samples"] == "linspace":
            return torch.linspace(0, size - 1, n, device=device, dtype=torch.float32)
        return (torch.arange(n, device=device, dtype=torch.float32) + 0.5) * (size / n) - 0.5

    def pixel_frustum(self, fH: int, fW: int, Hi: int, Wi: int, device) -> torch.Tensor:
        """(D, fH, fW, 3) fp32 ``(u d, v d, d)`` of every (depth sample d, pixel sample (u, v)) pair (module
        docstring: ``depth_samples``, ``pixel_samples``), pixel centres at integers of the Hi x Wi image. Built once
        per (fH, fW, Hi, Wi, device), then cached."""
        key = (int(fH), int(fW), int(Hi), int(Wi), str(device))
        fr = self._frustum_cache.get(key)
        if fr is None:
            with _fp32_region(torch.device(device)):
                v = self.pixel_samples(int(fH), int(Hi), device)
                u = self.pixel_samples(int(fW), int(Wi), device)
                d = self.frustum_depths().to(device=device, dtype=torch.float32)
                dd, vv, uu = torch.meshgrid(d, v, u, indexing="ij")  # (D, fH, fW)
                fr = torch.stack([uu * dd, vv * dd, dd], -1).contiguous()
            if len(self._frustum_cache) >= _CACHE_MAX:
                self._frustum_cache.clear()
            self._frustum_cache[key] = fr
        return fr

    def frustum_points(self, intrins: torch.Tensor, extrinsics: torch.Tensor, fH: int, fW: int, Hi: int, Wi: int) -> torch.Tensor:
        """LiDAR-frame xyz (M, D, fH, fW, 3) metres, fp32, of every (depth sample, pixel sample) pair.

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
        points outside the grid go to a discarded slot). Cell index ``(p - lower) / step`` truncated toward zero
        (``index: trunc``, BM2CP's ``.long()``: up to one cell below the lower bound lands in cell 0) or floored.

        Reads feats (M, D, fH, fW, C), pts (M, D, fH, fW, 3) LiDAR frame metres, M = n_cav * n_cam.
        Returns (n_cav, C, ny, nx), or (n_cav, C, nz, ny, nx) with ``keep_z`` (default: ``voxel_output``).
        """
        keep_z = self.voxel_output if keep_z is None else bool(keep_z)
        C = feats.shape[-1]
        rnd = torch.trunc if self.options["index"] == "trunc" else torch.floor
        with _fp32_region(pts.device):
            p = pts.to(torch.float32)
            ix = rnd((p[..., 0] - self.xb[0]) / self.xb[2]).long()
            iy = rnd((p[..., 1] - self.yb[0]) / self.yb[2]).long()
            iz = rnd((p[..., 2] - self.zb[0]) / self.zb[2]).long()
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
        """Guiding bin (M, fH, fW) long per feature cell, -1 = none (None without a map), by ``depth_guidance``
        (module docstring): ``dataset_levels``: the level of the nearest point beyond ``d_min``, kept where >= 1;
        ``nearest_bin``: the bin of the nearest point (-1 outside [d_min, d_max))."""
        if depth_map is None:
            return None
        d = depth_map.reshape(M, 1, Hi, Wi).to(torch.float32)
        if self.options["depth_guidance"] == "nearest_bin":
            cells = sparse_depth_to_cells(d, (fH, fW))[:, 0]
            return depth_to_bin(cells, self.d_min, self.d_max, self.D, self.mode)
        # the released dataset keeps only points with a level (d > the first bin start); the nearest of them
        # has the cell's smallest level (levels grow with depth); `depth_map > 0`: level 0 does not guide
        d = torch.where(d > self.first_start, d, torch.zeros_like(d))
        cells = sparse_depth_to_cells(d, (fH, fW))[:, 0]
        lvl = depth_to_level(cells, self.d_min, self.d_max, self.D, self.mode, starts=self.depth_starts)
        return torch.where(lvl >= 1, lvl, torch.full_like(lvl, -1))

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
        o = self.options
        return (f"D={self.D}, C={self.C}, grid=({self.nx}, {self.ny}, {self.nz}), downsample={self.downsample}, "
                f"{', '.join(f'{k}={v}' for k, v in o.items())}")


def grid_shape(grid_conf: dict) -> Tuple[int, int, int]:
    """(nx, ny, nz) of an ``img_params.grid_conf``."""
    xb = as_float_list(grid_conf["xbound"], "img_params.grid_conf.xbound", 3)
    yb = as_float_list(grid_conf["ybound"], "img_params.grid_conf.ybound", 3)
    zb = as_float_list(grid_conf["zbound"], "img_params.grid_conf.zbound", 3)
    return (int(round((xb[1] - xb[0]) / xb[2])), int(round((yb[1] - yb[0]) / yb[2])), int(round((zb[1] - zb[0]) / zb[2])))
