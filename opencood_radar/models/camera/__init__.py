"""Camera branch: image trunks, depth bins, lift-splat with point-cloud-guided depth."""
from .depth_bins import depth_bin_edges, depth_to_bin, depth_to_level  # noqa: F401
from .image_trunk import SmallImageTrunk, TimmImageTrunk, build_image_trunk  # noqa: F401
from .lift_splat import (LIFT_SPLAT_OPTIONS, LiftSplat, check_voxel_grid, guide_depth_distribution,  # noqa: F401
                         lift_splat_options, sparse_depth_to_cells)
