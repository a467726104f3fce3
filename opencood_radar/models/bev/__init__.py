"""BEV parts: pillar scatter, 2D backbone, shrink (downsample) conv."""
from .base_bev_backbone import BaseBEVBackbone  # noqa: F401
from .downsample_conv import DownsampleConv  # noqa: F401
from .point_pillar_scatter import PointPillarScatter  # noqa: F401
from .resnet_bev_backbone import ResNetBEVBackbone  # noqa: F401
