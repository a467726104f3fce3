"""Collaboration and modality fusion: Where2comm communication, warping, the registered agent fusers, modality gate."""
from .communication import Communication, confidence_map, gaussian_kernel, regroup  # noqa: F401
from .fusers import FuserInputs, build_fuser, fuser_spec_from_config  # noqa: F401
from .modality_gate_fusion import ModalityGateFusion  # noqa: F401
from .warping import is_identity, normalize_pairwise_tfm, warp_affine  # noqa: F401
from .where2comm_fusion import Where2commFusion  # noqa: F401
