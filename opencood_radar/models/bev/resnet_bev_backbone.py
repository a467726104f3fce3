"""ResNet BEV backbone: residual stages instead of plain conv stacks; the one implementation behind
Where2comm's ``base_bev_backbone.resnet: true`` and BM2CP's fused-map backbone.

Structure (Where2comm's ``ResNetBEVBackbone`` over ``ResNetModified``, HEAL's / BM2CP's the same): stage ``i`` =
``layer_nums[i]`` BasicBlocks of ``num_filters[i]`` channels, the first with stride ``layer_strides[i]`` and a
1x1-conv + BN shortcut when the stride or width changes; the deblocks, the concatenation and the optional
extra deblock are those of :class:`BaseBEVBackbone`. Where2comm's and BM2CP's released code both name the stages
``resnet.layer1`` .. ``layer3`` (``first_level=1``, the default; ``first_level=0`` gives ``layer0`` ..); inside a
stage the names are torchvision's (``0.conv1.weight``, ``0.bn1``, ``0.downsample.0``), so checkpoints of either
map by name. Written in plain torch (torchvision is not required).
"""
from __future__ import annotations

from typing import List, Sequence

from torch import nn

from opencood_radar.errors import ModelConfigError
from .base_bev_backbone import BaseBEVBackbone
from .deblocks import BEVLevels
from .resblock import BasicBlock, init_resnet_, make_res_layer


class _ResNetStages(nn.Module):
    """``layer{first_level}`` .. (one residual stage each), no stem, no pooling."""

    def __init__(self, inplanes: int, layer_nums: Sequence[int], layer_strides: Sequence[int], num_filters: Sequence[int],
                 first_level: int = 1, where: str = "base_bev_backbone"):
        super().__init__()
        self.num_layers = len(layer_nums)
        self.first_level = int(first_level)
        c = int(inplanes)
        for i, (n, s, f) in enumerate(zip(layer_nums, layer_strides, num_filters)):
            if n < 1:
                raise ModelConfigError(f"{where}.layer_nums[{i}]: a ResNet stage needs >= 1 block, got {n}")
            setattr(self, f"layer{i + self.first_level}", make_res_layer(BasicBlock, c, f, n, s))
            c = f
        init_resnet_(self)

    def stages(self) -> List[nn.Module]:
        return [getattr(self, f"layer{i + self.first_level}") for i in range(self.num_layers)]

    def level(self, i: int) -> nn.Module:
        return getattr(self, f"layer{i + self.first_level}")


class ResNetBEVBackbone(BaseBEVBackbone):
    """ResNet BEV backbone; the same interface as :class:`BaseBEVBackbone` (``blocks``, ``forward_levels``,
    ``upsample_and_concat``, ``stride``, ``level_channels``), so multi-scale fusion runs each residual stage as
    a level. Where2comm's and BM2CP's configs: ``layer_nums [3, 4, 5]``, ``layer_strides [2, 2, 2]``,
    ``num_filters [64, 128, 256]``, ``upsample_strides [1, 2, 4]``, ``num_upsample_filter [128, 128, 128]``.
    ``first_level``: the index of the first stage's name (module docstring); ``where``: the YAML section named
    in errors. The constructor, the checks and the deblocks are :class:`BaseBEVBackbone`'s; only the levels
    differ (:meth:`_build_levels`)."""

    first_level = 1

    def _build_levels(self, lv: BEVLevels, where: str) -> None:
        """``self.resnet`` (the residual stages), then ``self.deblocks`` (one per level when upsampling)."""
        self.resnet = _ResNetStages(self.input_channels, lv.layer_nums, lv.layer_strides, lv.num_filters,
                                    self.first_level, where)
        self.deblocks = nn.ModuleList(lv.level_deblock(i) for i in range(lv.n) if lv.upsample_strides)

    @property
    def blocks(self) -> List[nn.Module]:
        """The residual stages, one per level (``resnet.layer1`` ...)."""
        return self.resnet.stages()
