"""Data pipeline: readers (io/), sources (sources/: how each dataset is read), fusion strategies (fusion/:
:class:`RadarIntermediateFusionDataset`), Doppler equations (doppler), voxel pre-processor, wild setting (wild)
and folder index (layout). Importing this package fills the
DATASETS, PREPROCESSORS and RADAR_READERS registries."""
from opencood_radar.data import doppler, voxel_preprocessor, wild, layout  # noqa: F401
from opencood_radar.data.io import radar as _radar_readers  # noqa: F401  (fills RADAR_READERS)
from opencood_radar.data.doppler import RADAR_FEATURES, compensate_doppler, estimate_ego_velocity  # noqa: F401
from opencood_radar.data.fusion.intermediate import RadarIntermediateFusionDataset  # noqa: F401
from opencood_radar.data.voxel_preprocessor import RadarVoxelPreprocessor  # noqa: F401

__all__ = ["RADAR_FEATURES", "compensate_doppler", "estimate_ego_velocity", "RadarIntermediateFusionDataset",
           "RadarVoxelPreprocessor"]
