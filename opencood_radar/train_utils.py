"""Old home of the training engine, kept so that ``from opencood_radar import train_utils`` keeps working.

The engine lives in :mod:`opencood_radar.training` (split by role); this module re-exports its names.
"""
from opencood_radar.training import *  # noqa: F401,F403
from opencood_radar.training import __all__ as _all
from opencood_radar.training.ddp import barrier as _barrier  # noqa: F401
from opencood_radar.training.ddp import unwrap as _unwrap  # noqa: F401
from opencood_radar.training.loop import _tb_writer  # noqa: F401
from opencood_radar.training.params import require as _require  # noqa: F401
from opencood_radar.training.params import src as _src  # noqa: F401
from opencood_radar.training.run_folder import plain as _plain  # noqa: F401

__all__ = list(_all)
