"""BEV parts: pillar scatter, 2D backbones (:func:`build_bev_backbone` for the ``base_bev_backbone`` section),
their shared deblock stage, shrink (downsample) conv."""
from .base_bev_backbone import BaseBEVBackbone  # noqa: F401
from .build_bev_backbone import build_bev_backbone  # noqa: F401
from .downsample_conv import DownsampleConv  # noqa: F401
from .point_pillar_scatter import PointPillarScatter  # noqa: F401
from .resnet_bev_backbone import ResNetBEVBackbone  # noqa: F401
