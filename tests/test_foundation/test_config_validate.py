"""The one section-key checker, the one dotted get/set and the lazy hooks of ``opencood_radar.config``."""
from __future__ import annotations

import pytest

from opencood_radar.config.model_args import LEGACY_AGG_MODES, check_args
from opencood_radar.config.validate import (check_keys, delete_dotted, dotted_leaves, get_dotted, has_dotted,
                                            set_dotted)
from opencood_radar.errors import (ConfigError, ConfigKeyError, ModelConfigError, PostprocessConfigError,
                                   RegistryError)
from opencood_radar.registry import CONFIG_HOOKS, FUSERS


def test_check_keys_one_message_form():
    assert check_keys(None, {"a"}, "sec") == {}
    assert check_keys({"a": 1}, ("a", "b"), "sec", ("a",)) == {"a": 1}
    with pytest.raises(ConfigError, match=r"^sec: unknown key\(s\) c, d; allowed keys: a, b$"):
        check_keys({"a": 1, "d": 2, "c": 3}, ("b", "a"), "sec")
    with pytest.raises(ConfigError, match=r"sec: missing required key\(s\) b"):
        check_keys({"a": 1}, ("a", "b"), "sec", ("b",))
    with pytest.raises(ConfigError, match="sec: expected a mapping, got list"):
        check_keys([1], ("a",), "sec")


def test_check_keys_error_family():
    with pytest.raises(PostprocessConfigError, match="expected a mapping, got NoneType"):
        check_keys(None, ("a",), "postprocess", error=PostprocessConfigError, allow_none=False)
    with pytest.raises(ModelConfigError, match=r"model.args.x: unknown key\(s\) z"):
        check_args({"z": 1}, "model.args.x", ("y",))
    with pytest.raises(ValueError):  # every ConfigError is a ValueError
        check_keys({"z": 1}, (), "data section")


def test_get_dotted():
    h = {"__file__": "h.yaml", "a": {"b": {"c": 1}, "n": None}}
    assert get_dotted(h, "a.b.c") == 1
    assert get_dotted(h, "a.x", None) is None
    assert has_dotted(h, "a.n") and not has_dotted(h, "a.b.x")
    with pytest.raises(ConfigKeyError, match=r"^h.yaml: a.b.x: missing \(no key 'x' under a.b\)$"):
        get_dotted(h, "a.b.x")
    with pytest.raises(KeyError):
        get_dotted(h, "q", where="other.yaml")


def test_set_dotted_strict_and_create():
    h = {"model": {"args": {"k": 1}}}
    set_dotted(h, "model.args.k", 2)
    assert h["model"]["args"]["k"] == 2
    with pytest.raises(KeyError, match=r"^f.yaml: model.argz: key not found \(override\)$"):
        set_dotted(h, "model.argz.x", 1, "f.yaml", note="override")
    with pytest.raises(ConfigKeyError, match="model.args.q: key not found"):
        set_dotted(h, "model.args.q", 1, "f.yaml")
    value = [1, 2]
    set_dotted(h, "model.args.k.deep", value, create=True)  # a scalar parent becomes a mapping
    value.append(3)
    assert h["model"]["args"]["k"] == {"deep": [1, 2]}  # a deep copy was written


def test_delete_dotted_and_leaves():
    h = {"a": {"b": 1, "c": {}}, "l": [1]}
    assert dotted_leaves(h) == {"a.b": 1, "a.c": {}, "l": [1]}
    delete_dotted(h, "a.x")  # missing: ignored
    with pytest.raises(ConfigKeyError, match="x.yaml: a.x: key not found"):
        delete_dotted(h, "a.x", "x.yaml")
    delete_dotted(h, "a.b")
    assert h == {"a": {"c": {}}, "l": [1]}


def test_config_hooks_are_lazy_locations():
    # config/ sits below data/: the converter names data's augmentation helpers by location only
    assert CONFIG_HOOKS.location("augmentation_schema").endswith(":augmentation_schema")
    schema = CONFIG_HOOKS.get("augmentation_schema")()
    assert "random_world_flip" in schema
    with pytest.raises(ConfigError):
        CONFIG_HOOKS.get("check_data_augment")([{"NAME": "random_world_scaling", "WORLD_SCALE_RANGE": [-1, 2]}])
    with pytest.raises(RegistryError):
        CONFIG_HOOKS.get("nope")


def test_legacy_agg_modes_name_registered_fusers():
    assert set(LEGACY_AGG_MODES.values()) <= set(FUSERS.names())
