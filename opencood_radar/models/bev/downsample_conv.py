"""Where2comm's ``shrink_header``: a chain of double convolutions (conv k/s/p + ReLU, conv 3x3 + ReLU)."""
from __future__ import annotations

from typing import Sequence

import torch
from torch import nn

from opencood_radar.errors import ModelConfigError
from opencood_radar.config.model_args import as_int_list, check_args


class DoubleConv(nn.Module):
    """``Conv(k, stride, padding) -> ReLU -> Conv3x3(pad 1) -> ReLU``."""

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int, stride: int, padding: int):
        super().__init__()
        self.net = nn.Sequential(
            nn.Conv2d(in_channels, out_channels, kernel_size, stride=stride, padding=padding),
            nn.ReLU(inplace=True),
            nn.Conv2d(out_channels, out_channels, 3, padding=1),
            nn.ReLU(inplace=True),
        )
        self.out_channels = int(out_channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Reads (N, Cin, H, W); writes (N, Cout, H', W')."""
        return self.net(x)


class DownsampleConv(nn.Module):
    """Stack of :class:`DoubleConv`; ``dim``, ``kernal_size``, ``stride``, ``padding`` are per-stage lists
    (Where2comm key spelling ``kernal_size`` kept); ``out_channels = dim[-1]``."""

    def __init__(self, input_dim: int, dim: Sequence[int], kernal_size, stride, padding):
        super().__init__()
        dim = as_int_list(dim, "shrink_header.dim")
        n = len(dim)
        if n == 0:
            raise ModelConfigError("shrink_header.dim: expected at least one stage, got []")
        ks = as_int_list(kernal_size, "shrink_header.kernal_size")
        st = as_int_list(stride, "shrink_header.stride")
        pd = as_int_list(padding, "shrink_header.padding")
        for name, lst in (("kernal_size", ks), ("stride", st), ("padding", pd)):
            if len(lst) != n:
                raise ModelConfigError(f"shrink_header.{name}: expected {n} values (one per dim), got {lst}")
        layers = []
        c = int(input_dim)
        for i in range(n):
            layers.append(DoubleConv(c, dim[i], ks[i], st[i], pd[i]))
            c = dim[i]
        self.layers = nn.ModuleList(layers)
        self.input_dim = int(input_dim)
        self.out_channels = int(dim[-1])

    @classmethod
    def from_config(cls, cfg: dict, input_dim: int = None) -> "DownsampleConv":
        """Where2comm's ``shrink_header`` keys ``{kernal_size, stride, padding, dim, input_dim}``.

        ``input_dim`` given here (from the previous part's ``out_channels``) wins; if the section also
        has one, they must agree.
        """
        c = check_args(
            cfg, "shrink_header", ("kernal_size", "stride", "padding", "dim", "input_dim"),
            ("kernal_size", "stride", "padding", "dim"),
        )
        cfg_in = c.pop("input_dim", None)
        if input_dim is None:
            if cfg_in is None:
                raise ModelConfigError("shrink_header.input_dim: missing (and not given by the previous part)")
            input_dim = cfg_in
        elif cfg_in is not None and int(cfg_in) != int(input_dim):
            raise ModelConfigError(
                f"shrink_header.input_dim: {cfg_in} disagrees with the previous part's out_channels {input_dim}"
            )
        return cls(int(input_dim), **c)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Reads (N, input_dim, H, W) BEV features; writes (N, dim[-1], H', W')."""
        for layer in self.layers:
            x = layer(x)
        return x
