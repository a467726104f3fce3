"""Pillar feature encoders: LiDAR :class:`PillarVFE`, radar :class:`RadarPillarVFE` (§3.2)."""
from .pillar_vfe import PillarVFE  # noqa: F401
from .radar_pillar_vfe import RadarPillarVFE, VelocityMLP  # noqa: F401
