"""Name -> class registries and OpenCOOD-compatible factories.

OpenCOOD resolves a model by importing ``opencood.models.<core_method>`` and picking the attribute
whose lower-cased name equals ``core_method`` without underscores (``point_pillar_where2comm`` ->
``PointPillarWhere2comm``); losses follow the same rule; datasets and pre-processors are looked up
by exact class name. Our factories apply the same rules to our registries, but raise a
:class:`RegistryError` listing the registered names instead of calling ``exit(0)``.
"""
from __future__ import annotations

import importlib
from typing import Any, Callable, Dict, Iterable, Optional


from opencood_radar.errors import RegistryError  # noqa: F401  (re-exported: old import path)


def normalise_core_method(name: str) -> str:
    """OpenCOOD's rule: lower-case and drop underscores (``point_pillar_x`` -> ``pointpillarx``)."""
    return str(name).replace("_", "").lower()


class Registry:
    """A plain ``name -> object`` dict filled by a decorator.

    ``modules`` lists the modules that, once imported, fill this registry; they are imported lazily
    on the first lookup so that ``import opencood_radar`` stays cheap.
    """

    def __init__(self, kind: str, modules: Iterable[str] = (), locations: Optional[Dict[str, str]] = None):
        self.kind = kind
        self._items: Dict[str, Any] = {}
        self._modules = list(modules)
        self._loaded = False
        self._locations: Dict[str, str] = {}
        self._tags: Dict[str, frozenset] = {}
        self._order: list = []
        for key, location in (locations or {}).items():
            self.register_location(key, location)

    # -- filling -----------------------------------------------------------------------------
    def register(self, name: Optional[str] = None) -> Callable[[Any], Any]:
        """Decorator: ``@MODELS.register()`` registers under the object's ``__name__``."""

        def deco(obj: Any) -> Any:
            key = name or obj.__name__
            old = self._items.get(key)
            if old is not None and old is not obj and getattr(old, "__qualname__", None) != getattr(
                obj, "__qualname__", None
            ):
                raise RegistryError(f"{self.kind} registry: name {key!r} is already registered to {old!r}")
            self._items[key] = obj
            if key not in self._order:
                self._order.append(key)
            return obj

        return deco

    def register_location(self, name: str, location: str, tags: Iterable[str] = ()) -> None:
        """Register ``name`` by its lazy location ``"package.module:Attr"`` (mmdetection3d style): the module
        is imported by importlib on the first :meth:`get` of that name, so listing names imports nothing.
        ``tags`` are plain words a caller can filter :meth:`ordered` by."""
        module, sep, attr = str(location).partition(":")
        if not sep or not module or not attr:
            raise RegistryError(f"{self.kind} registry: location of {name!r} must read 'package.module:Name', "
                                f"got {location!r}")
        old = self._locations.get(name)
        if old is not None and old != location:
            raise RegistryError(f"{self.kind} registry: name {name!r} is already registered at {old!r}")
        self._locations[name] = location
        self._tags[name] = frozenset(tags)
        if name not in self._order:
            self._order.append(name)

    def location(self, name: str) -> Optional[str]:
        """The lazy location ``"package.module:Attr"`` of ``name`` (None when registered by the decorator)."""
        return self._locations.get(name)

    def ordered(self, tag: Optional[str] = None) -> list:
        """Names in registration order (lazy locations included, nothing imported); only those tagged ``tag``
        when given."""
        self._load()
        return [n for n in self._order if tag is None or tag in self._tags.get(n, ())]

    def _resolve(self, name: str) -> Any:
        if name not in self._items:
            module, _, attr = self._locations[name].partition(":")
            self._items[name] = getattr(importlib.import_module(module), attr)
        return self._items[name]

    def add_module(self, module: str) -> None:
        if module not in self._modules:
            self._modules.append(module)
            self._loaded = False

    def _load(self) -> None:
        if self._loaded:
            return
        self._loaded = True
        for mod in self._modules:
            importlib.import_module(mod)

    # -- lookup ------------------------------------------------------------------------------
    def names(self) -> list:
        self._load()
        return sorted(set(self._items) | set(self._locations))

    def items(self) -> Dict[str, Any]:
        self._load()
        for name in self._locations:
            self._resolve(name)
        return dict(self._items)

    def __contains__(self, name: str) -> bool:
        self._load()
        return name in self._items or name in self._locations

    def __iter__(self):
        """Names in registration order (see :meth:`ordered`)."""
        return iter(self.ordered())

    def get(self, name: str, what: str = "name") -> Any:
        """Exact lookup; unknown names raise :class:`RegistryError` listing the known ones."""
        self._load()
        if name not in self._items and name not in self._locations:
            raise RegistryError(
                f"unknown {self.kind} {what} {name!r}; registered {self.kind} names: "
                + (", ".join(self.names()) or "(none)")
            )
        return self._resolve(name)

    def get_core_method(self, core_method: str) -> Any:
        """OpenCOOD's ``core_method`` rule: match class names case-insensitively without underscores."""
        self._load()
        want = normalise_core_method(core_method)
        for key in self.ordered():
            if normalise_core_method(key) == want:
                return self._resolve(key)
        raise RegistryError(
            f"unknown {self.kind} core_method {core_method!r} (looked for a class named like "
            f"{want!r} ignoring case and underscores); registered {self.kind} names: "
            + ", ".join(self.names())
        )


MODELS = Registry("model", ["opencood_radar.models"])
LOSSES = Registry("loss", ["opencood_radar.loss"])
DATASETS = Registry("dataset", ["opencood_radar.data.fusion.intermediate", "opencood_radar.data.sources.truckscenes"])
PREPROCESSORS = Registry("preprocessor", ["opencood_radar.data"])
POSTPROCESSORS = Registry("postprocessor", ["opencood_radar.postprocess"])
RADAR_READERS = Registry("radar reader", ["opencood_radar.data.io.radar"])
YAML_PARSERS = Registry("yaml parser", ["opencood_radar.config.grid"])
#: functions of higher layers that ``config/`` calls by name, never importing them (lazy locations): the hypes
#: converter keeps and checks a source's ``data_augment`` list with the augmentations of ``data/``
CONFIG_HOOKS = Registry("config hook")
CONFIG_HOOKS.register_location("augmentation_schema", "opencood_radar.data.augment:augmentation_schema")
CONFIG_HOOKS.register_location("check_data_augment", "opencood_radar.data.augment:check_data_augment")
#: agent fusers of the cooperative models (``model.args.fusion_args.fuser.core_method``); contract in
#: docs/extending.md, checked by :func:`opencood_radar.testing.check_fuser`
FUSERS = Registry("fuser", ["opencood_radar.models.fusion.fusers"])
#: weather conditions (``--condition`` of the converter, ``lisa_weather``, the weather test sets): the one list of
#: weather names, in display order, each the lazy location of its class (one file per condition in
#: ``weather/conditions/``). Tag ``split``: a fixed condition that names a weather copy of a dataset (the paper's
#: test sets; ``rain`` takes a free rate and names none). A new effect: one file + one line here.
CONDITIONS = Registry("weather condition")
_WEATHER = "opencood_radar.weather.conditions."
CONDITIONS.register_location("clear", _WEATHER + "clear:Clear", tags=("split",))
CONDITIONS.register_location("soft_rain", _WEATHER + "soft_rain:SoftRain", tags=("split",))
CONDITIONS.register_location("heavy_rain", _WEATHER + "heavy_rain:HeavyRain", tags=("split",))
CONDITIONS.register_location("rain", _WEATHER + "rain:Rain")
CONDITIONS.register_location("fog", _WEATHER + "fog:Fog", tags=("split",))
CONDITIONS.register_location("fog_rain", _WEATHER + "fog_rain:FogRain", tags=("split",))


def _section(hypes: dict, key: str) -> dict:
    sec = hypes.get(key)
    if not isinstance(sec, dict) or "core_method" not in sec:
        src = hypes.get("__file__", "hypes")
        raise RegistryError(f"{src}: {key}.core_method: expected a section with a core_method, got {sec!r}")
    return sec


def create_model(hypes: dict):
    """Build ``hypes['model']`` by OpenCOOD's rule: ``cls(hypes['model']['args'])``."""
    sec = _section(hypes, "model")
    cls = MODELS.get_core_method(sec["core_method"])
    return cls(sec.get("args", {}))


def model_code_revision(hypes: dict) -> int:
    """The code revision of ``hypes['model']``'s class: its ``CODE_REVISION`` (1 when it has none), bumped by the
    developers whenever the model computes something else at the same hypes (e.g. a default rule changed). The
    reproduction's step cache keys its trainings with it, so a cached training of older model code is not reused
    (``tests/test_models/test_model_fingerprints.py`` fails when a shipped model's numerics change without a bump)."""
    sec = _section(hypes, "model")
    return int(getattr(MODELS.get_core_method(sec["core_method"]), "CODE_REVISION", 1))


def create_loss(hypes: dict):
    """Build ``hypes['loss']`` by OpenCOOD's rule: ``cls(hypes['loss']['args'])``."""
    sec = _section(hypes, "loss")
    cls = LOSSES.get_core_method(sec["core_method"])
    return cls(sec.get("args", {}))


def build_dataset(hypes: dict, visualize: bool = False, train: bool = True):
    """``DATASETS[hypes['fusion']['core_method']](params=hypes, visualize=..., train=...)`` (exact name)."""
    sec = _section(hypes, "fusion")
    cls = DATASETS.get(sec["core_method"], "fusion.core_method")
    return cls(params=hypes, visualize=visualize, train=train)


def build_preprocessor(preprocess_params: dict, train: bool):
    """``PREPROCESSORS[preprocess.core_method](preprocess_params, train)`` (exact name)."""
    if not isinstance(preprocess_params, dict) or "core_method" not in preprocess_params:
        raise RegistryError(f"preprocess.core_method: expected a section with a core_method, got {preprocess_params!r}")
    cls = PREPROCESSORS.get(preprocess_params["core_method"], "preprocess.core_method")
    return cls(preprocess_params, train)


def build_postprocessor(postprocess_params: dict, train: bool):
    """``POSTPROCESSORS[postprocess.core_method](postprocess_params, train)`` (exact name)."""
    if not isinstance(postprocess_params, dict) or "core_method" not in postprocess_params:
        raise RegistryError(
            f"postprocess.core_method: expected a section with a core_method, got {postprocess_params!r}"
        )
    cls = POSTPROCESSORS.get(postprocess_params["core_method"], "postprocess.core_method")
    return cls(postprocess_params, train)
