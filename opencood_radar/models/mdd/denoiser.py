"""MDD's conditional diffusion denoiser (V2X-R, "Masked Diffusion Denoising" conditioned on 4D radar): the LiDAR
BEV map of each agent is noised to the last step of the forward process and carried back through the whole
reverse chain by the UNet, which reads the agent's radar BEV map as its condition and predicts x_0 at every step.

V2X-R runs this same chain in training (gradients flow through every step) and at inference; the clean-weather
LiDAR map supervises the result (the feature loss, :mod:`opencood_radar.loss.point_pillar_loss_mdd`).
"""
from __future__ import annotations

import torch
from torch import nn

from opencood_radar.errors import ModelConfigError
from opencood_radar.config.model_args import as_int_list, check_args
from .schedule import DEFAULT_BETA_END, DEFAULT_BETA_START, DiffusionSchedule
from .unet import DiffusionUNet

MDD_BLOCK_KEYS = ("model", "diffusion")
UNET_KEYS = ("in_channels", "out_ch", "ch", "ch_mult", "num_res_blocks", "attn_resolutions", "dropout",
             "resamp_with_conv", "resolution")
DIFFUSION_KEYS = ("beta_schedule", "beta_start", "beta_end", "num_diffusion_timesteps")


class CondDiffDenoise(nn.Module):
    """x_0 estimate of the LiDAR BEV map, conditioned on the radar BEV map (x_0 parameterisation, no clipping).

    ``forward(lidar (N, C, H, W), radar (N, C_r, H, W))`` -> (N, C, H, W): x_{T-1} = q_sample(lidar, T-1, eps), then
    for t = T-1 .. 1 one :meth:`p_sample`, then at t = 0 the UNet's x_0 estimate itself (no noise). The noise is
    drawn from the global torch generator (``torch.manual_seed`` makes a forward repeatable).
    """

    def __init__(self, unet: DiffusionUNet, schedule: DiffusionSchedule):
        super().__init__()
        self.denoiser = unet
        self.schedule = schedule
        self.num_timesteps = schedule.num_steps

    @classmethod
    def from_config(cls, cfg: dict, lidar_channels: int, radar_channels: int,
                    where: str = "model.args.mdd_block") -> "CondDiffDenoise":
        """``{model: {in_channels, out_ch, ch, ch_mult, num_res_blocks, attn_resolutions, dropout, resamp_with_conv,
        resolution}, diffusion: {beta_schedule, beta_start, beta_end, num_diffusion_timesteps}}`` (V2X-R's
        ``mdd_block``); ``in_channels`` and ``out_ch`` must equal the LiDAR BEV channels (C * nz), the condition
        width is the radar BEV's."""
        c = check_args(cfg, where, MDD_BLOCK_KEYS, MDD_BLOCK_KEYS)
        m = check_args(c["model"], f"{where}.model", UNET_KEYS, ("in_channels", "out_ch", "ch", "ch_mult", "num_res_blocks"))
        d = check_args(c["diffusion"], f"{where}.diffusion", DIFFUSION_KEYS, ("num_diffusion_timesteps",))
        for key in ("in_channels", "out_ch"):
            if int(m[key]) != int(lidar_channels):
                raise ModelConfigError(f"{where}.model.{key}: {m[key]} but the LiDAR BEV map has {lidar_channels} "
                                       "channels (point_pillar_scatter.num_features x nz)")
        for key in ("resamp_with_conv",):
            if key in m and not isinstance(m[key], bool):
                raise ModelConfigError(f"{where}.model.{key}: expected true or false, got {m[key]!r}")
        try:
            unet = DiffusionUNet(
                in_channels=int(m["in_channels"]), cond_channels=int(radar_channels), out_ch=int(m["out_ch"]),
                ch=int(m["ch"]), ch_mult=as_int_list(m["ch_mult"], f"{where}.model.ch_mult"),
                num_res_blocks=int(m["num_res_blocks"]),
                attn_resolutions=as_int_list(m.get("attn_resolutions", []) or [], f"{where}.model.attn_resolutions"),
                dropout=float(m.get("dropout", 0.0)), resamp_with_conv=bool(m.get("resamp_with_conv", True)),
                resolution=int(m.get("resolution", 128)))
            schedule = DiffusionSchedule(int(d["num_diffusion_timesteps"]),
                                         float(d.get("beta_start", DEFAULT_BETA_START)),
                                         float(d.get("beta_end", DEFAULT_BETA_END)),
                                         str(d.get("beta_schedule", "linear")))
        except ModelConfigError as exc:
            raise ModelConfigError(f"{where}: {exc}") from exc
        except (TypeError, ValueError) as exc:
            raise ModelConfigError(f"{where}: expected numbers in model / diffusion, got {cfg!r} ({exc})") from exc
        return cls(unet, schedule)

    @property
    def size_multiple(self) -> int:
        """H and W of the maps must be multiples of this (the UNet's downsampling)."""
        return self.denoiser.size_multiple

    def predict_x0(self, cond: torch.Tensor, x_t: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """The UNet's estimate of x_0 from cat([radar condition, x_t]) and t (x_0 parameterisation)."""
        return self.denoiser(torch.cat([cond, x_t], dim=1), t)

    def p_sample(self, cond: torch.Tensor, x_t: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """One reverse step t -> t-1 for t >= 1: x_{t-1} = mu~_t(x0_hat, x_t) + exp(log beta~_t / 2) z, z ~ N(0, I),
        with x0_hat = :meth:`predict_x0` and (mu~, beta~) the posterior of :meth:`DiffusionSchedule.q_posterior`."""
        x0 = self.predict_x0(cond, x_t, t)
        mean, _, logvar = self.schedule.q_posterior(x0, x_t, t)
        return mean + torch.exp(0.5 * logvar).to(x_t.dtype) * torch.randn_like(x_t)

    def forward(self, lidar: torch.Tensor, radar: torch.Tensor) -> torch.Tensor:
        if lidar.dim() != 4 or radar.dim() != 4 or lidar.shape[0] != radar.shape[0] or lidar.shape[-2:] != radar.shape[-2:]:
            raise ValueError(f"CondDiffDenoise: expected lidar (N, C, H, W) and radar (N, C_r, H, W) on one grid, got "
                             f"{tuple(lidar.shape)} and {tuple(radar.shape)}")
        n, T = lidar.shape[0], self.num_timesteps

        def step(s: int) -> torch.Tensor:
            return torch.full((n,), s, dtype=torch.long, device=lidar.device)

        x = self.schedule.q_sample(lidar, step(T - 1), torch.randn_like(lidar))
        for s in range(T - 1, 0, -1):
            x = self.p_sample(radar, x, step(s))
        return self.predict_x0(radar, x, step(0))
