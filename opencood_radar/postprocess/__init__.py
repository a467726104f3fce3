"""Anchor generation, target assignment, box coding, decoding and rotated NMS (OpenCOOD semantics)."""
from opencood_radar.postprocess.voxel_postprocessor import (  # noqa: F401
    PostprocessConfigError,
    VoxelPostprocessor,
    decode_boxes,
    encode_boxes,
)
