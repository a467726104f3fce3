"""Losses; importing this package fills :data:`opencood_radar.registry.LOSSES`."""
from .point_pillar_depth_loss import PointPillarDepthLoss, depth_supervision_loss  # noqa: F401
from .point_pillar_loss import PointPillarLoss, RadarPointPillarLoss  # noqa: F401
from .point_pillar_loss_mdd import PointPillarLossMDD  # noqa: F401
