"""Collaboration and modality fusion: Where2comm communication, warping, agent fusion, modality gate."""
from .agent_fusion import AttentionFusion, MaxFusion, build_agg_operator, scaled_dot_product_agent_attention  # noqa: F401
from .communication import Communication, confidence_map, gaussian_kernel, regroup  # noqa: F401
from .modality_gate_fusion import ModalityGateFusion  # noqa: F401
from .warping import is_identity, normalize_pairwise_tfm, warp_affine  # noqa: F401
from .where2comm_fusion import Where2commFusion  # noqa: F401
