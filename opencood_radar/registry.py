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

    def __init__(self, kind: str, modules: Iterable[str] = ()):  # noqa: D401
        self.kind = kind
        self._items: Dict[str, Any] = {}
        self._modules = list(modules)
        self._loaded = False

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
            return obj

        return deco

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
        return sorted(self._items)

    def items(self) -> Dict[str, Any]:
        self._load()
        return dict(self._items)

    def __contains__(self, name: str) -> bool:
        self._load()
        return name in self._items

    def get(self, name: str, what: str = "name") -> Any:
        """Exact lookup; unknown names raise :class:`RegistryError` listing the known ones."""
        self._load()
        if name not in self._items:
            raise RegistryError(
                f"unknown {self.kind} {what} {name!r}; registered {self.kind} names: "
                + (", ".join(sorted(self._items)) or "(none)")
            )
        return self._items[name]

    def get_core_method(self, core_method: str) -> Any:
        """OpenCOOD's ``core_method`` rule: match class names case-insensitively without underscores."""
        self._load()
        want = normalise_core_method(core_method)
        for key, obj in self._items.items():
            if normalise_core_method(key) == want:
                return obj
        raise RegistryError(
            f"unknown {self.kind} core_method {core_method!r} (looked for a class named like "
            f"{want!r} ignoring case and underscores); registered {self.kind} names: "
            + ", ".join(sorted(self._items))
        )


MODELS = Registry("model", ["opencood_radar.models"])
LOSSES = Registry("loss", ["opencood_radar.loss", "opencood_radar.models.bm2cp.depth_loss"])
DATASETS = Registry("dataset", ["opencood_radar.data", "opencood_radar.data.truckscenes_dataset"])
PREPROCESSORS = Registry("preprocessor", ["opencood_radar.data"])
POSTPROCESSORS = Registry("postprocessor", ["opencood_radar.postprocess"])
RADAR_READERS = Registry("radar reader", ["opencood_radar.data"])
YAML_PARSERS = Registry("yaml parser", ["opencood_radar.config"])
#: agent fusers of the cooperative models (``model.args.fusion_args.fuser.core_method``); contract in
#: docs/extending.md, checked by :func:`opencood_radar.testing.check_fuser`
FUSERS = Registry("fuser", ["opencood_radar.models.fusion.fusers"])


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
