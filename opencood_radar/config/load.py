"""Hypes YAML loading (OpenCOOD schema; docs/host.md, "OpenCOOD facts our code relies on").

* :func:`load_hypes` reads a YAML file with OpenCOOD's float rule (``1e-3`` is a float, as in
  OpenCOOD's own ``load_yaml``), validates the sections every pipeline needs
  (:func:`~opencood_radar.config.validate.validate_hypes`), then runs the ``yaml_parser`` hook *by
  registered name* (never ``eval``; the hooks live in :mod:`opencood_radar.config.grid`).
* Errors are :class:`ConfigError` naming the file and the key path.
* Our files are complete (no ``_base_``) so OpenCOOD's own ``load_yaml`` reads them too; shared
  geometry is written once with YAML anchors.
"""
from __future__ import annotations

import copy
import os
import re
from typing import Any, Optional

import numpy as np
import yaml

from opencood_radar.config.validate import validate_hypes
from opencood_radar.errors import ConfigError
from opencood_radar.registry import YAML_PARSERS
from opencood_radar.utils import safe_yaml
from opencood_radar.utils.atomic import atomic_write_text
from opencood_radar.utils.safe_yaml import dump_yaml


class _HypesLoader(yaml.SafeLoader):
    """SafeLoader that also reads ``1e-3`` / ``5e4`` as floats (PyYAML reads them as strings)."""


_HypesLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(
        r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
        |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
        |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
        |[-+]?\.(?:inf|Inf|INF)
        |\.(?:nan|NaN|NAN))$""",
        re.X,
    ),
    list("-+0123456789."),
)


def read_yaml(path: str) -> Any:
    """Parse a YAML file (OpenCOOD float rule); errors name the file. A non-regular file, a document over the
    size limit or one whose aliases expand past the node limit is refused before anything walks it
    (:mod:`opencood_radar.utils.safe_yaml`)."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise ConfigError(f"{path}: no such hypes file")
    return safe_yaml.load_file(path, loader=_HypesLoader, error=ConfigError)  # size + alias-expansion limits


def load_hypes(path: str, *, validate: bool = True, parse: bool = True) -> dict:
    """Load an OpenCOOD-style hypes YAML.

    Args:
        path: the YAML file.
        validate: check the common sections (see :func:`validate_hypes`).
        parse: run the ``yaml_parser`` hook named in the file (registered in ``YAML_PARSERS``).
    Returns:
        the hypes dict; ``hypes['__file__']`` holds the source path (used in error messages and
        dropped again by :func:`dump_hypes`).
    """
    hypes = read_yaml(path)
    if not isinstance(hypes, dict):
        raise ConfigError(f"{path}: expected a mapping at the top level, got {type(hypes).__name__}")
    return parse_hypes(hypes, source=os.fspath(path), validate=validate, parse=parse)


def parse_hypes(hypes: dict, source: str = "<hypes>", *, validate: bool = True, parse: bool = True) -> dict:
    """Validate and parse an already loaded hypes dict (a deep copy is returned)."""
    hypes = copy.deepcopy(hypes)
    hypes["__file__"] = source
    if validate:
        validate_hypes(hypes, source)
    if parse and hypes.get("yaml_parser"):
        name = hypes["yaml_parser"]
        if not isinstance(name, str):
            raise ConfigError(f"{source}: yaml_parser: expected a parser name, got {name!r}")
        if name not in YAML_PARSERS:
            raise ConfigError(
                f"{source}: yaml_parser: unknown parser {name!r}; registered: " + ", ".join(YAML_PARSERS.names())
            )
        hypes = YAML_PARSERS.get(name)(hypes)
    return hypes


def dump_hypes(hypes: dict, path: Optional[str] = None) -> str:
    """YAML text of ``hypes`` without private ``__x`` keys, numpy values made plain (a run folder's config.yaml).

    The package's one hypes writer: with ``path`` the text is also written there atomically
    (``training.run_folder.dump_hypes(hypes, path)`` is an alias).
    """

    def plain(v):
        if isinstance(v, dict):
            return {str(k): plain(x) for k, x in v.items() if not (isinstance(k, str) and k.startswith("__"))}
        if isinstance(v, (list, tuple)):
            return [plain(x) for x in v]
        if isinstance(v, np.ndarray):
            return plain(v.tolist())
        if isinstance(v, np.generic):
            return v.item()
        return v

    text = dump_yaml(plain(hypes), sort_keys=False)
    if path is not None:
        atomic_write_text(path, text)
    return text
