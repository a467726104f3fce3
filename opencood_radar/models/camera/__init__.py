"""Camera branch: image trunks, depth bins, lift-splat with point-cloud-guided depth."""
from .depth_bins import depth_bin_edges, depth_to_bin  # noqa: F401
from .image_trunk import SmallImageTrunk, TimmImageTrunk, build_image_trunk  # noqa: F401
from .lift_splat import LiftSplat, guide_depth_distribution, sparse_depth_to_cells  # noqa: F401
