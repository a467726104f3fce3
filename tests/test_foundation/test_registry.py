import pytest

from opencood_radar.registry import Registry, RegistryError, normalise_core_method


def make_registry():
    reg = Registry("model")

    @reg.register()
    class PointPillarWhere2commRadar:
        def __init__(self, args):
            self.args = args

    @reg.register()
    class PointPillarRadar:
        def __init__(self, args):
            self.args = args

    return reg


def test_core_method_rule_matches_opencood():
    reg = make_registry()
    assert normalise_core_method("point_pillar_where2comm_radar") == "pointpillarwhere2commradar"
    cls = reg.get_core_method("point_pillar_where2comm_radar")
    assert cls.__name__ == "PointPillarWhere2commRadar"
    # OpenCOOD's rule is case-insensitive and ignores underscores only
    assert reg.get_core_method("PointPillar_Radar").__name__ == "PointPillarRadar"
    with pytest.raises(RegistryError):
        reg.get_core_method("point_pillar_radar2")


def test_unknown_name_lists_registered_names():
    reg = make_registry()
    with pytest.raises(RegistryError) as exc:
        reg.get_core_method("point_pillar_where3comm")
    msg = str(exc.value)
    assert "point_pillar_where3comm" in msg
    assert "PointPillarRadar" in msg and "PointPillarWhere2commRadar" in msg
    with pytest.raises(RegistryError) as exc:
        reg.get("Nope", "fusion.core_method")
    assert "fusion.core_method" in str(exc.value) and "PointPillarRadar" in str(exc.value)


def test_duplicate_name_refused():
    reg = make_registry()

    class Other:
        pass

    with pytest.raises(RegistryError):
        reg.register("PointPillarRadar")(Other)


def test_factories_use_sections():
    from opencood_radar import registry

    with pytest.raises(RegistryError) as exc:
        registry.create_model({"__file__": "x.yaml"})
    assert "x.yaml: model.core_method" in str(exc.value)
