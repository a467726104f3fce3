"""Doppler mask generation (paper §3.3): per-point motion saliency -> per-voxel -> BEV -> dilation.

The threshold: one key, one function. A point is dynamic when ``|v_r| > eps``
(:func:`opencood_radar.data.doppler.dynamic_mask`, the dataset's rule; the ``hard`` mask calls it, the ``soft`` mask
centres its logistic on the same ``eps``). ``eps`` is the dataset's ``radar.dynamic_eps`` (m/s) unless the YAML
sets its own ``model.args.doppler_mask.eps``: the hypes parser (``yaml_parser: load_radar_point_pillar_params``,
:mod:`opencood_radar.config.grid`) copies ``radar.dynamic_eps`` into every ``doppler_mask`` section that has no
``eps`` (models receive only ``model.args``, as OpenCOOD's); built without a parser, the
default is 0.5 m/s, the dataset's default. To change the threshold a user edits ``radar.dynamic_eps`` in the
hypes YAML (the rule itself lives in ``data/doppler.py``).
"""
from __future__ import annotations

from typing import Optional, Sequence, Tuple

import torch
import torch.nn.functional as F
from torch import nn

from opencood_radar.data.doppler import dynamic_mask
from opencood_radar.config.radar_schema import radar_columns
from opencood_radar.errors import ModelConfigError
from ..debug_mode import debug_checks
from opencood_radar.config.model_args import as_int_list, check_args
from ..vfe.pfn_layer import point_mask

DOPPLER_MASK_KEYS = ("mode", "tau", "eps", "reduce", "dilation", "v_r_index")


def motion_saliency(v_r: torch.Tensor, mode: str, tau: float, eps: float) -> torch.Tensor:
    """§3.3 per-point motion saliency from the ego-compensated radial velocity.

    soft: ``sigma(tau * (|v_r| - eps))`` (sigma the logistic function, ``tau`` in s/m the steepness,
    ``eps`` in m/s the dynamic threshold of §3.1, ``radar.dynamic_eps`` unless the YAML sets
    ``doppler_mask.eps``: module docstring); hard: ``1[|v_r| > eps]`` (:func:`~opencood_radar.data.doppler.dynamic_mask`).
    Reads ``v_r`` (...) m/s; writes (...) in [0, 1].
    """
    speed = v_r.abs()
    if mode == "soft":
        return torch.sigmoid(float(tau) * (speed - float(eps)))
    if mode == "hard":
        return dynamic_mask(v_r, float(eps)).to(v_r.dtype)
    raise ModelConfigError(f"doppler_mask.mode: expected 'soft' or 'hard', got {mode!r}")


def max_filter2d(x: torch.Tensor, k: int) -> torch.Tensor:
    """``F.max_pool2d(x, k, stride=1, padding=k // 2)`` (odd ``k``), bit for bit, as ``2 (k - 1)`` elementwise
    maxima of shifted views: a running max along x, then along y. Why not the library call: on the CPU,
    ``max_pool2d`` at stride 1 costs 15-18x this on a one-channel BEV mask (4.7 ms against 0.30 ms at the paper's
    704 x 200 grid, 2 agents; 106 us against 42 us at the tiny grid; ``docs/benchmarks.md``). Reads / writes
    (N, C, H, W); the border is padded with -inf as ``max_pool2d`` pads it."""
    r = int(k) // 2
    if r == 0:
        return x
    H, W = x.shape[-2:]
    p = F.pad(x, (r, r, r, r), value=float("-inf"))
    row = p[..., :, 0:W]
    for j in range(1, 2 * r + 1):
        row = torch.maximum(row, p[..., :, j: j + W])
    out = row[..., 0:H, :]
    for i in range(1, 2 * r + 1):
        out = torch.maximum(out, row[..., i: i + H, :])
    return out


class DopplerMask(nn.Module):
    """Dense BEV Doppler mask ``M~`` (§3.3), no learnable parameters; ``out_channels = 1``.

    ``dilation`` is the max-pool kernel size of the morphological dilation (odd; 0 or 1 = none).
    ``v_r_index`` is the column of v_r in the radar features; left out (None, the default) it is taken
    from the radar feature schema (``opencood_radar.config.radar_schema.radar_columns()["v_r"]``).
    Note: with ``mode='soft'`` a static point scores ``sigma(-tau * eps)`` > 0 (0.018 for the
    defaults tau = 8 s/m, eps = 0.5 m/s; a 1 m/s mover scores 0.98); ``hard`` gives exact zeros.
    Empty cells are 0 in both modes. (The paper gives no values for tau and eps: ours.)
    """

    def __init__(
        self,
        grid_size: Sequence[int],
        mode: str = "soft",
        tau: float = 8.0,
        eps: float = 0.5,
        reduce: str = "max",
        dilation: int = 0,
        v_r_index: Optional[int] = None,
    ):
        super().__init__()
        nx, ny, nz = as_int_list(grid_size, "doppler_mask.grid_size", 3)
        if mode not in ("soft", "hard"):
            raise ModelConfigError(f"doppler_mask.mode: expected 'soft' or 'hard', got {mode!r}")
        if reduce not in ("mean", "max"):
            raise ModelConfigError(f"doppler_mask.reduce: expected 'mean' or 'max', got {reduce!r}")
        dilation = int(dilation)
        if dilation < 0 or (dilation > 1 and dilation % 2 == 0):
            raise ModelConfigError(f"doppler_mask.dilation: expected 0, 1 or an odd kernel size >= 3, got {dilation}")
        if not float(tau) > 0:
            raise ModelConfigError(f"doppler_mask.tau: expected > 0 (s/m), got {tau}")
        if not float(eps) >= 0:
            raise ModelConfigError(f"doppler_mask.eps: expected >= 0 (m/s), got {eps}")
        self.nx, self.ny, self.nz = nx, ny, nz
        self.mode, self.reduce = mode, reduce
        self.tau, self.eps = float(tau), float(eps)
        self.dilation = dilation
        self.v_r_index = radar_columns()["v_r"] if v_r_index is None else int(v_r_index)
        self.out_channels = 1

    @classmethod
    def from_config(cls, cfg: dict, grid_size) -> "DopplerMask":
        """``doppler_mask`` section with keys ``DOPPLER_MASK_KEYS``; ``grid_size`` from the scatter."""
        return cls(grid_size, **check_args(cfg, "doppler_mask", DOPPLER_MASK_KEYS))

    def voxel_scores(self, radar_voxel_features: torch.Tensor, voxel_num_points: torch.Tensor,
                     voxel_dynamic: Optional[torch.Tensor] = None) -> torch.Tensor:
        """Per-voxel score in [0, 1]: point saliency reduced (mean or max) over the real points.

        Reads (M, P, C) radar features, (M,) counts; writes (M,). Padded points are excluded. ``voxel_dynamic``
        (M, P), when the data carry a dynamic flag instead of a speed (V2X-R), is the point saliency itself.
        """
        if radar_voxel_features.dim() != 3 or radar_voxel_features.shape[-1] <= self.v_r_index:
            raise ValueError(
                f"DopplerMask: radar_voxel_features expected (M, P, C>{self.v_r_index}), got "
                f"{tuple(radar_voxel_features.shape)}"
            )
        mask = point_mask(voxel_num_points, radar_voxel_features.shape[1])
        if voxel_dynamic is None and self.reduce == "max":
            # the saliency is a non-decreasing function of |v_r| (>= 0): its max over a voxel's points is the
            # saliency of their largest |v_r| (M values instead of M x P); a voxel without points scores 0
            speed = radar_voxel_features[..., self.v_r_index].abs().masked_fill_(~mask, 0.0).amax(dim=1)
            s = motion_saliency(speed, self.mode, self.tau, self.eps)
            return s.masked_fill_(voxel_num_points.reshape(-1) <= 0, 0.0)
        if voxel_dynamic is not None:
            s = voxel_dynamic.to(radar_voxel_features.dtype)
        else:
            s = motion_saliency(radar_voxel_features[..., self.v_r_index], self.mode, self.tau, self.eps)
        if self.reduce == "max":
            return s.masked_fill(~mask, 0.0).max(dim=1).values
        m = mask.to(s.dtype)
        return (s * m).sum(dim=1) / m.sum(dim=1).clamp(min=1.0)

    def forward(
        self,
        radar_voxel_features: torch.Tensor,
        voxel_num_points: torch.Tensor,
        voxel_coords: torch.Tensor,
        batch_size: int,
        voxel_dynamic: Optional[torch.Tensor] = None,
    ) -> torch.Tensor:
        """Reads ``radar_voxel_features`` (M, P, C) (``RADAR_FEATURES``, v_r m/s at ``v_r_index``),
        ``voxel_num_points`` (M,), ``voxel_coords`` (M, 4) int ``[cav_idx, z, y, x]``, ``batch_size``.
        Writes the mask (batch_size, 1, ny, nx) in [0, 1] (max over z slices, then dilation).
        ``voxel_dynamic`` (M, P) optional: the data's per-point dynamic flag (flag-encoded radar), used instead
        of the saliency of v_r (which is zero for such data).
        """
        scores = self.voxel_scores(radar_voxel_features, voxel_num_points, voxel_dynamic).detach()
        c = voxel_coords.long()
        cells = self.ny * self.nx
        canvas = scores.new_zeros(batch_size * cells)
        if c.numel():
            upper = c.new_tensor([int(batch_size), self.nz, self.ny, self.nx])
            if debug_checks() and bool(((c < 0) | (c >= upper)).any()):  # reads the device: debug mode only
                raise ValueError(
                    f"DopplerMask: voxel_coords outside (batch_size={batch_size}, nz={self.nz}, ny={self.ny}, nx={self.nx})"
                )
            flat = c[:, 0] * cells + c[:, 2] * self.nx + c[:, 3]
            canvas = canvas.scatter_reduce(0, flat, scores, reduce="amax", include_self=True)
        mask = canvas.view(batch_size, 1, self.ny, self.nx)
        return self.dilate(mask)

    def dilate(self, mask: torch.Tensor) -> torch.Tensor:
        """Morphological dilation by max-pooling with kernel ``dilation`` (stride 1, same size)."""
        if self.dilation <= 1:
            return mask
        return max_filter2d(mask, self.dilation)

    @staticmethod
    def resample(mask: torch.Tensor, size: Tuple[int, int]) -> torch.Tensor:
        """The mask at another stage's resolution ``size = (H, W)``.

        Downsampling uses max-pooling (a mover anywhere in a coarse cell marks it: exact kernel when
        the factors are integers, adaptive max-pool otherwise); upsampling uses nearest neighbour.
        Reads (N, 1, H0, W0); writes (N, 1, H, W).
        """
        H, W = int(size[0]), int(size[1])
        H0, W0 = mask.shape[-2:]
        if (H, W) == (H0, W0):
            return mask
        if H <= H0 and W <= W0:
            if H0 % H == 0 and W0 % W == 0:
                k = (H0 // H, W0 // W)
                return F.max_pool2d(mask, kernel_size=k, stride=k)
            return F.adaptive_max_pool2d(mask, (H, W))
        if H >= H0 and W >= W0:
            return F.interpolate(mask, size=(H, W), mode="nearest")
        # mixed: pool the shrinking axis, then stretch the growing one
        mask = F.adaptive_max_pool2d(mask, (min(H, H0), min(W, W0)))
        return F.interpolate(mask, size=(H, W), mode="nearest")
