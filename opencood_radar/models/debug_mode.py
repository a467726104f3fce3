"""The models' debug mode (used by the scatter, the Doppler mask and the fusion): checks that read device values
(one host sync each) run only when ``OPENCOOD_RADAR_DEBUG=1``.

Shape checks are free and always run; value checks (coordinates inside the grid, ``record_len`` agreeing
with the features) need the GPU to finish its queue first, so a training run on a GPU does them only in
debug mode. Set the variable before the first forward (it is read at every call; cheap).
"""
from __future__ import annotations

import os


def debug_checks() -> bool:
    """True when the environment variable ``OPENCOOD_RADAR_DEBUG`` is ``1`` (or ``true``/``yes``)."""
    return os.environ.get("OPENCOOD_RADAR_DEBUG", "").strip().lower() in ("1", "true", "yes")
