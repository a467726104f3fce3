"""BM2CP's ResNet BEV backbone: :class:`opencood_radar.models.bev.ResNetBEVBackbone` (the one implementation)
with BM2CP's stage names ``resnet.layer1`` .. ``layer{n}`` (its ``ResNetModified``, as Where2comm's) and
BM2CP's YAML section (``modality_fusion.bev_backbone``, with the optional ``inplanes``).

Level ``i`` is ``layer_nums[i]`` BasicBlocks of ``num_filters[i]`` channels, the first with stride
``layer_strides[i]`` (and a 1x1 projection); deblock ``i`` (ConvTranspose k = s = ``upsample_strides[i]``, or a
strided conv for strides < 1, + BN + ReLU) brings the level to the common resolution, the deblocked levels are
concatenated (one extra ``upsample_strides`` entry adds a final deblock).
"""
from __future__ import annotations

from opencood_radar.errors import ModelConfigError
from ..bev.resnet_bev_backbone import ResNetBEVBackbone as _ResNetBEVBackbone
from opencood_radar.config.model_args import check_args

RESNET_BEV_KEYS = ("layer_nums", "layer_strides", "num_filters", "upsample_strides", "num_upsample_filter", "inplanes")


class ResNetBEVBackbone(_ResNetBEVBackbone):
    """BM2CP's names (``resnet.layer1`` .., as the released ``ResNetModified``) and section; everything else is
    the shared implementation."""

    first_level = 1

    def __init__(self, input_channels: int, layer_nums, layer_strides, num_filters, upsample_strides=(),
                 num_upsample_filter=(), where: str = "modality_fusion.bev_backbone"):
        super().__init__(input_channels, layer_nums, layer_strides, num_filters, upsample_strides,
                         num_upsample_filter, where=where)

    @classmethod
    def from_config(cls, cfg: dict, input_channels: int, where: str = "model.args.modality_fusion.bev_backbone"):
        c = check_args(cfg, where, RESNET_BEV_KEYS, ("layer_nums", "layer_strides", "num_filters"))
        inplanes = c.pop("inplanes", None)
        if inplanes is not None and int(inplanes) != int(input_channels):
            raise ModelConfigError(f"{where}.inplanes: {inplanes} but the fused map has {input_channels} channels")
        return cls(int(input_channels), where=where, **c)
