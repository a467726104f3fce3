"""BM2CP's sub-modules (Zhao et al., CoRL 2023), written for opencood_radar: ResNet image encoder with
point-cloud-guided depth, voxel-level multi-modal fusion with modality masks and the adaptive threshold map,
ResNet BEV backbone, adaptive communication and per-level attention fusion over agents."""
from .collaboration import Bm2cpCollaboration  # noqa: F401
from .communication import AdaptiveCommunication, adaptive_send_mask  # noqa: F401
from .img_cam_encode import ImgCamEncode, Up  # noqa: F401
from .modality_fusion import ImgModalFusion, MultiModalFusion, adaptive_threshold_map, channel_cross_attention  # noqa: F401
from .resnet import ResNetTrunk, load_resnet_weights  # noqa: F401
from .resnet_bev_backbone import ResNetBEVBackbone  # noqa: F401
