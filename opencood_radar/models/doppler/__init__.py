"""Doppler mask (§3.3) and the three mask-guided gates (§3.4)."""
from .doppler_mask import DopplerMask  # noqa: F401
from .gates import ChannelGate, MaskSpatialAttention, PreFusionGate, nonneg_gain  # noqa: F401
