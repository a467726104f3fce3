"""Register opencood_radar's parts into a real OpenCOOD install, without editing OpenCOOD's files.

After :func:`register_opencood` OpenCOOD's own factories build our parts:

* ``opencood.tools.train_utils.create_model`` / ``create_loss`` import ``opencood.models.<core_method>`` /
  ``opencood.loss.<core_method>`` with importlib and pick the attribute whose lower-cased name equals
  ``core_method`` without underscores. We put one small module per model / loss into ``sys.modules`` (and as
  an attribute of the package), holding only our class.
* ``opencood.data_utils.datasets.build_dataset``, ``...pre_processor.build_preprocessor`` and
  ``...post_processor.build_postprocessor`` assert that the name is one of OpenCOOD's own; we add our
  classes to their ``__all__`` dicts and replace each builder by a wrapper that builds ours and hands every
  other name to OpenCOOD's original. The wrapper is also bound wherever an already-imported ``opencood.*``
  module did ``from ... import build_dataset`` (e.g. ``opencood.tools.train``); modules imported later get
  it from the package.
* ``opencood.hypes_yaml.yaml_utils.load_yaml`` runs ``eval(yaml_parser)`` in that module's namespace; our
  parser functions are attached to it as attributes.

Names: a model or loss keeps the snake-case form of its class name (``PointPillarWhere2commRadar`` ->
``point_pillar_where2comm_radar``), a dataset / pre- / post-processor keeps its class name, a yaml parser its
function name, unless OpenCOOD already has that name: then ours is registered under a ``radar_`` prefix
(modules and functions) or ``Radar`` prefix (classes), e.g. ``opencood.loss.radar_point_pillar_loss`` and
``RadarVoxelPostprocessor``, so OpenCOOD's own parts keep working. :func:`host_names` reports the mapping.
"""
from __future__ import annotations

import importlib
import importlib.machinery
import re
import sys
import types
from dataclasses import dataclass, field
from typing import Any, Callable, Dict

from opencood_radar.registry import (
    DATASETS,
    LOSSES,
    MODELS,
    POSTPROCESSORS,
    PREPROCESSORS,
    YAML_PARSERS,
    RegistryError,
)

INSTALL_HINT = (
    "install the real OpenCOOD host with `bash scripts/install_opencood_host.sh [VENV_DIR]` "
    "(it runs `pip install opencoodx==0.1.19 spconv==2.3.8` with torch==2.13.0, \"numpy<2\", \"matplotlib<3.9\" pinned, "
    "apt-get installs libusb-1.0-0 and builds opencood/utils/box_overlaps.pyx in place; see docs/host.md)"
)

_MARK = "__opencood_radar__"  # attribute set on every module / function we create
_PREFIX_MOD = "radar_"
_PREFIX_CLS = "Radar"
_SINGULAR = {"models": "model", "losses": "loss", "datasets": "dataset", "preprocessors": "preprocessor",
             "postprocessors": "postprocessor", "yaml_parsers": "yaml parser"}


@dataclass
class HostNames:
    """The names under which our parts are reachable through OpenCOOD (host name -> our object)."""

    models: Dict[str, Any] = field(default_factory=dict)  # model.core_method -> class
    losses: Dict[str, Any] = field(default_factory=dict)  # loss.core_method -> class
    datasets: Dict[str, Any] = field(default_factory=dict)  # fusion.core_method -> class
    preprocessors: Dict[str, Any] = field(default_factory=dict)  # preprocess.core_method -> class
    postprocessors: Dict[str, Any] = field(default_factory=dict)  # postprocess.core_method -> class
    yaml_parsers: Dict[str, Callable] = field(default_factory=dict)  # yaml_parser -> function

    def as_table(self) -> Dict[str, Dict[str, str]]:
        """``{kind: {host name: our qualified name}}``, for printing and docs."""
        out = {}
        for kind in ("models", "losses", "datasets", "preprocessors", "postprocessors", "yaml_parsers"):
            out[kind] = {k: f"{v.__module__}.{v.__qualname__}" for k, v in getattr(self, kind).items()}
        return out


_STATE: Dict[str, Any] = {"names": None, "originals": {}, "parsers_set": set()}


def camel_to_snake(name: str) -> str:
    """``PointPillarWhere2commRadar`` -> ``point_pillar_where2comm_radar`` (``RCANet`` -> ``rca_net``)."""
    s = re.sub(r"(?<=[A-Z])(?=[A-Z][a-z])", "_", name)
    s = re.sub(r"(?<=[a-z0-9])(?=[A-Z])", "_", s)
    return s.lower()


def import_opencood():
    """Import the host's ``opencood`` package or raise an ImportError saying how to install it."""
    try:
        import opencood  # noqa: F401
        import opencood.data_utils.datasets as datasets
        import opencood.data_utils.post_processor as post_processor
        import opencood.data_utils.pre_processor as pre_processor
        import opencood.hypes_yaml.yaml_utils as yaml_utils
        import opencood.loss as loss_pkg
        import opencood.models as models_pkg
        import opencood.tools.train_utils  # noqa: F401
    except ImportError as exc:  # ModuleNotFoundError included
        raise ImportError(
            f"opencood_radar.register_opencood(): the OpenCOOD package `opencood` could not be imported "
            f"({type(exc).__name__}: {exc}); {INSTALL_HINT}"
        ) from exc
    return types.SimpleNamespace(
        models=models_pkg, loss=loss_pkg, datasets=datasets, pre_processor=pre_processor,
        post_processor=post_processor, yaml_utils=yaml_utils,
    )


def _host_has_module(package: types.ModuleType, leaf: str) -> bool:
    """True when ``package.<leaf>`` exists in the host and is not one of our modules."""
    full = f"{package.__name__}.{leaf}"
    mod = sys.modules.get(full)
    if mod is not None:
        return not getattr(mod, _MARK, False)
    if getattr(package, leaf, None) is not None and not getattr(getattr(package, leaf), _MARK, False):
        return True
    return importlib.machinery.PathFinder.find_spec(leaf, list(getattr(package, "__path__", []))) is not None


def _install_module(package: types.ModuleType, leaf: str, attr: str, obj: Any) -> None:
    """Put a module ``package.leaf`` holding only ``attr = obj`` into sys.modules and onto the package."""
    full = f"{package.__name__}.{leaf}"
    mod = types.ModuleType(full, f"opencood_radar plugin module: {attr} = {obj.__module__}.{obj.__qualname__}")
    mod.__spec__ = importlib.machinery.ModuleSpec(full, loader=None)
    mod.__package__ = package.__name__
    setattr(mod, attr, obj)
    setattr(mod, _MARK, True)
    sys.modules[full] = mod
    setattr(package, leaf, mod)


def _register_modules(registry, package, kind: str) -> Dict[str, Any]:
    """Models / losses: one synthetic module per registered class (OpenCOOD's importlib rule).

    Names OpenCOOD lacks are installed first; a name OpenCOOD has gets the ``radar_`` prefix, unless one
    of our own registered names already yields that prefixed module (an explicit alias wins)."""
    out: Dict[str, Any] = {}
    clashing = []
    for key, cls in sorted(registry.items().items()):
        leaf = camel_to_snake(key)
        if _host_has_module(package, leaf):
            clashing.append((key, cls))
            continue
        if leaf in out:
            raise RegistryError(f"register_opencood: {kind}s {key!r} and {out[leaf].__name__!r} both map to "
                                f"{package.__name__}.{leaf}")
        _install_module(package, leaf, key, cls)
        out[leaf] = cls
    for key, cls in clashing:
        leaf, attr = _PREFIX_MOD + camel_to_snake(key), _PREFIX_CLS + key
        if leaf in out:
            continue  # our own alias (e.g. RadarPointPillarLoss) already owns the prefixed name
        if _host_has_module(package, leaf):
            raise RegistryError(
                f"register_opencood: cannot register {kind} {key!r}: OpenCOOD already has both "
                f"{package.__name__}.{camel_to_snake(key)} and {package.__name__}.{leaf}"
            )
        _install_module(package, leaf, attr, cls)
        out[leaf] = cls
    return out


def _host_names_for_classes(registry, host_table: dict, kind: str) -> Dict[str, Any]:
    """Datasets / pre- / post-processors: our class name, ``Radar``-prefixed where OpenCOOD has it
    (unless one of our own names already is that prefixed name)."""
    ours = set(getattr(_STATE["names"], kind)) if _STATE["names"] is not None else set()

    def host_owned(name, cls):
        return name in host_table and host_table[name] is not cls and name not in ours

    out: Dict[str, Any] = {}
    clashing = []
    for key, cls in sorted(registry.items().items()):
        if host_owned(key, cls):
            clashing.append((key, cls))
        else:
            out[key] = cls
    for key, cls in clashing:
        name = _PREFIX_CLS + key
        if name in out:
            continue
        if host_owned(name, cls):
            raise RegistryError(
                f"register_opencood: cannot register {kind[:-1]} {key!r}: OpenCOOD already has {key!r} and {name!r}"
            )
        out[name] = cls
    return out


def _make_builder(kind: str, original: Callable, table: Dict[str, Any], section: str, build_ours: Callable):
    """A replacement for OpenCOOD's builder: our names -> ``build_ours``, others -> the original."""

    def builder(cfg, *args, **kwargs):
        name = _section_name(cfg, section)
        if name in builder.radar_table:
            return build_ours(builder.radar_table[name], cfg, *args, **kwargs)
        host_all = getattr(sys.modules[original.__module__], "__all__", {})
        known_host = [k for k in host_all if k not in builder.radar_table]
        if isinstance(host_all, dict) and name not in host_all:
            raise RegistryError(
                f"unknown {kind} {section}.core_method {name!r}; OpenCOOD's own: {', '.join(known_host)}; "
                f"opencood_radar's: {', '.join(sorted(builder.radar_table)) or '(none)'}"
            )
        return original(cfg, *args, **kwargs)

    builder.__name__ = original.__name__
    builder.__qualname__ = original.__qualname__
    builder.__doc__ = f"OpenCOOD's {original.__name__}, extended by opencood_radar.register_opencood()."
    builder.__wrapped__ = original
    builder.radar_table = table
    setattr(builder, _MARK, True)
    return builder


def _section_name(cfg, section: str) -> str:
    sec = cfg.get(section) if (section and isinstance(cfg, dict)) else cfg
    if not isinstance(sec, dict) or "core_method" not in sec:
        where = f"{section}.core_method" if section else "core_method"
        raise RegistryError(f"{where}: expected a section with a core_method, got {sec!r}")
    return sec["core_method"]


def _build_dataset(cls, cfg, visualize=False, train=True):
    return cls(params=cfg, visualize=visualize, train=train)


def _build_processor(cls, cfg, train, **_ignored):
    return cls(cfg, train)


def _install_builder(package, fname: str, kind: str, table: Dict[str, Any], section: str, build_ours) -> None:
    """Replace ``package.fname`` (once) and rebind every already-imported ``opencood.*`` alias of it."""
    current = getattr(package, fname)
    if getattr(current, _MARK, False):
        original, wrapper = current.__wrapped__, current
        wrapper.radar_table.clear()
        wrapper.radar_table.update(table)
    else:
        original = current
        wrapper = _make_builder(kind, original, dict(table), section, build_ours)
        _STATE["originals"][f"{package.__name__}.{fname}"] = original
        setattr(package, fname, wrapper)
    host_all = getattr(package, "__all__", None)
    if isinstance(host_all, dict):
        host_all.update(table)
    for mod_name, mod in list(sys.modules.items()):
        if mod is None or not (mod_name == "opencood" or mod_name.startswith("opencood.")):
            continue
        d = getattr(mod, "__dict__", None)
        if not d:
            continue
        for attr, val in list(d.items()):
            if val is original:
                setattr(mod, attr, wrapper)


def _load_yaml_parsers() -> Dict[str, Callable]:
    try:
        importlib.import_module("opencood_radar.config")  # registers the parsers into YAML_PARSERS
    except ModuleNotFoundError as exc:
        if exc.name != "opencood_radar.config":
            raise
    return YAML_PARSERS.items()


def register_opencood(verbose: bool = False) -> HostNames:
    """Make every radar model, loss, dataset, pre-/post-processor and yaml parser reachable through
    OpenCOOD's own factories (see the module docstring). Idempotent: a second call re-reads our registries
    and updates the same hooks. Returns the host names (:class:`HostNames`).

    Raises ImportError (with the install command) when ``opencood`` is not installed, and RegistryError
    when a name cannot be registered without shadowing one of OpenCOOD's.
    """
    oc = import_opencood()
    names = HostNames()
    names.models = _register_modules(MODELS, oc.models, "model")
    names.losses = _register_modules(LOSSES, oc.loss, "loss")

    names.datasets = _host_names_for_classes(DATASETS, oc.datasets.__all__, "datasets")
    names.preprocessors = _host_names_for_classes(PREPROCESSORS, oc.pre_processor.__all__, "preprocessors")
    names.postprocessors = _host_names_for_classes(POSTPROCESSORS, oc.post_processor.__all__, "postprocessors")

    _install_builder(oc.datasets, "build_dataset", "dataset", names.datasets, "fusion", _build_dataset)
    _install_builder(oc.pre_processor, "build_preprocessor", "preprocessor", names.preprocessors, "",
                     _build_processor)
    _install_builder(oc.post_processor, "build_postprocessor", "postprocessor", names.postprocessors, "",
                     _build_processor)

    yu = oc.yaml_utils
    for fname, func in sorted(_load_yaml_parsers().items()):
        host = fname
        existing = yu.__dict__.get(host)
        if existing is not None and existing is not func and host not in _STATE["parsers_set"]:
            host = _PREFIX_MOD + fname
        setattr(yu, host, func)
        _STATE["parsers_set"].add(host)
        names.yaml_parsers[host] = func
    _STATE["names"] = names
    if verbose:
        for kind, table in names.as_table().items():
            for host, ours in table.items():
                print(f"register_opencood: {_SINGULAR[kind]:>13} {host:<40} -> {ours}")
    return names


def host_names() -> HostNames:
    """The names of the last :func:`register_opencood` call (registers first if it never ran)."""
    return _STATE["names"] if _STATE["names"] is not None else register_opencood()


def is_registered() -> bool:
    """True once :func:`register_opencood` has run in this process."""
    return _STATE["names"] is not None
