"""Models: parts (vfe, bev, doppler, fusion, camera, heads) composed by detectors.

Importing this package imports every detector module, which fills :data:`opencood_radar.registry.MODELS`.
"""
from . import detectors  # noqa: F401
