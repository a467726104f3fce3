"""Data pipeline: readers (io), Doppler equations (doppler), voxeliser (voxelize), wild setting (wild),
folder index (layout) and :class:`RadarIntermediateFusionDataset`. Importing this package fills the
DATASETS, PREPROCESSORS and RADAR_READERS registries."""
from opencood_radar.data import io, doppler, voxelize, wild, layout  # noqa: F401
from opencood_radar.data.doppler import RADAR_FEATURES, compensate_doppler, estimate_ego_velocity  # noqa: F401
from opencood_radar.data.radar_fusion_dataset import RadarIntermediateFusionDataset  # noqa: F401
from opencood_radar.data.voxelize import RadarVoxelPreprocessor, voxelize_torch  # noqa: F401

__all__ = ["RADAR_FEATURES", "compensate_doppler", "estimate_ego_velocity", "RadarIntermediateFusionDataset",
           "RadarVoxelPreprocessor", "voxelize_torch"]
