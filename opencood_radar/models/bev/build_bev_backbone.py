"""``build_bev_backbone``: the one builder of the ``base_bev_backbone`` YAML section (OpenPCDet's ``build_backbone_2d``
role): plain PointPillars/SECOND stacks (:class:`~.base_bev_backbone.BaseBEVBackbone`) or, with ``resnet: true``,
Where2comm's residual stages (:class:`~.resnet_bev_backbone.ResNetBEVBackbone`)."""
from __future__ import annotations

from opencood_radar.errors import ModelConfigError
from opencood_radar.config.model_args import check_args
from .base_bev_backbone import BASE_BEV_BACKBONE_KEYS, BaseBEVBackbone
from .resnet_bev_backbone import ResNetBEVBackbone


def build_bev_backbone(cfg: dict, input_channels: int, where: str = "base_bev_backbone") -> BaseBEVBackbone:
    """OpenCOOD's ``base_bev_backbone`` section (keys ``BASE_BEV_BACKBONE_KEYS`` + ``resnet``) -> the backbone on
    ``input_channels`` BEV channels. ``resnet`` (default false) picks :class:`ResNetBEVBackbone`."""
    c = check_args(cfg, where, BASE_BEV_BACKBONE_KEYS + ("resnet",), ("layer_nums", "layer_strides", "num_filters"))
    resnet = c.pop("resnet", False)
    if not isinstance(resnet, bool):
        raise ModelConfigError(f"{where}.resnet: expected true or false, got {resnet!r}")
    cls = ResNetBEVBackbone if resnet else BaseBEVBackbone
    return cls(int(input_channels), where=where, **c)
