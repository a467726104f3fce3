"""The config checker of every model part and loss: strict checking of the ``args`` dicts built from a hypes YAML.

:func:`check_args` is :func:`opencood_radar.config.validate.check_keys` in the form the model parts write it
(``where`` first, as each part names its section) raising :class:`~opencood_radar.errors.ModelConfigError`.
"""
from __future__ import annotations

import warnings
from typing import Any, Iterable, Mapping, Optional

from opencood_radar.config.validate import check_keys
from opencood_radar.errors import ModelConfigError

#: legacy ``fusion_args.agg_operator.mode`` -> the registered fuser of the same fusion (``FUSERS``); read by the
#: fusers and by the hypes converter
LEGACY_AGG_MODES = {"ATTEN": "where2comm", "MAX": "fcooper"}


def check_args(
    cfg: Any,
    where: str,
    allowed: Iterable[str],
    required: Iterable[str] = (),
) -> dict:
    """Return ``dict(cfg)`` after checking that every key is allowed and every required key present.

    ``where`` names the section (e.g. ``"model.args.pillar_vfe"``) and appears in every message;
    ``None`` reads as ``{}``; errors are :class:`ModelConfigError`.
    """
    return check_keys(cfg, allowed, where, required, error=ModelConfigError)


def as_int_list(value: Any, where: str, length: Optional[int] = None) -> list:
    """``value`` as a list of ints (a scalar becomes ``[value]``), optionally of a fixed length."""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        value = [value]
    try:
        out = [int(v) for v in value]
        if any(float(v) != int(v) for v in value):
            raise ValueError
    except (TypeError, ValueError):
        raise ModelConfigError(f"{where}: expected a list of integers, got {value!r}") from None
    if length is not None and len(out) != length:
        raise ModelConfigError(f"{where}: expected {length} integers, got {value!r}")
    return out


def as_float_list(value: Any, where: str, length: Optional[int] = None) -> list:
    """``value`` as a list of floats, optionally of a fixed length."""
    try:
        out = [float(v) for v in value]
    except (TypeError, ValueError):
        raise ModelConfigError(f"{where}: expected a list of numbers, got {value!r}") from None
    if length is not None and len(out) != length:
        raise ModelConfigError(f"{where}: expected {length} numbers, got {value!r}")
    return out


def rename_deprecated_keys(cfg: Any, renames: Mapping[str, str], where: str) -> Any:
    """Return ``cfg`` with old key names replaced by the new ones, warning (``FutureWarning``) for each.

    ``renames`` maps old -> new. Giving both the old and the new name of one key is an error. A non-mapping
    ``cfg`` is returned unchanged (the caller's check reports it).
    """
    if not isinstance(cfg, Mapping):
        return cfg
    out = dict(cfg)
    for old, new in renames.items():
        if old in out:
            if new in out:
                raise ModelConfigError(f"{where}: both {old!r} (old name) and {new!r} given; keep only {new!r}")
            warnings.warn(f"{where}.{old} is deprecated; rename it to {where}.{new}", FutureWarning, stacklevel=3)
            out[new] = out.pop(old)
    return out
