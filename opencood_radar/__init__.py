"""opencood_radar: 4D imaging radar for OpenCOOD-style cooperative 3D detection.

Drop-in radar dataset, velocity-conditioned PillarVFE, Doppler mask and attention gates for
Where2comm (LiDAR-radar) and BM2CP (radar-camera) pipelines; LISA-style LiDAR weather; a synthetic
OPV2V-R generator. Importing the package is cheap: parts register themselves when first used.
"""
from opencood_radar.version import __version__


def register_opencood(*args, **kwargs):
    """Register every radar part into an installed OpenCOOD (see :mod:`opencood_radar.host`)."""
    from .host.opencood import register_opencood as _register

    return _register(*args, **kwargs)


__all__ = ["__version__", "register_opencood"]
