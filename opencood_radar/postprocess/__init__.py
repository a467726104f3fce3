"""Anchor post-processing (OpenCOOD semantics): :class:`.voxel_postprocessor.VoxelPostprocessor` holds the anchor
configuration and the decode / NMS flow; the kernels (box coding, rotated IoU, NMS) are in :mod:`opencood_radar.ops`.
Importing this package fills the POSTPROCESSORS registry."""
from opencood_radar.postprocess.voxel_postprocessor import VoxelPostprocessor  # noqa: F401

__all__ = ["VoxelPostprocessor"]
