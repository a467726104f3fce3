"""Mixed-sensor fleets in the dataset: the hypes ``fleet`` section (fixed per agent id, ``ego``, random with
probabilities seeded per sample or per agent, RSUs LiDAR-only by default), the per-agent availability mask
``modality_available`` in the batch, blanked sensors (no voxels, no augmentation ghosts), and the validation
of the section (a typo is a ConfigError naming the key)."""
import copy
import shutil

import numpy as np
import pytest

from opencood_radar.config import load_hypes, validate_hypes
from opencood_radar.config.fleet import FleetSpec, check_fleet
from opencood_radar.errors import ConfigError
from opencood_radar.config.hypes_files import resolve_hypes_path
from opencood_radar.registry import build_dataset


def _hypes(root, fleet=None, **extra):
    h = load_hypes(resolve_hypes_path("tiny/where2comm_lra.yaml"))
    h["root_dir"] = str(root)
    h["validate_dir"] = str(root)
    if fleet is not None:
        h["fleet"] = fleet
    h.update(extra)
    return h


def _ds(h, train=False):
    return build_dataset(h, visualize=False, train=train)


def _agents(sample):
    e = sample["ego"]
    return e["cav_ids"], {k: v.tolist() for k, v in e["modality_available"].items()}


def _voxel_agents(batch, key):
    return set(batch[key]["voxel_coords"][:, 0].tolist())


def test_no_fleet_every_agent_has_every_sensor(tiny_opv2v):
    ds = _ds(_hypes(tiny_opv2v / "train"))
    ids, avail = _agents(ds[0])
    assert avail == {"lidar": [True] * len(ids), "radar": [True] * len(ids)}
    b = ds.collate_batch_train([ds[0], ds[1]])["ego"]
    assert str(b["modality_available"]["radar"].dtype) == "torch.bool"
    assert b["modality_available"]["lidar"].shape == (int(b["record_len"].sum()),)


def test_fixed_per_agent_id_and_ego(tiny_opv2v):
    ds0 = _ds(_hypes(tiny_opv2v / "train"))
    ego, collab = ds0[0]["ego"]["cav_ids"]
    ds = _ds(_hypes(tiny_opv2v / "train", {"agents": {"ego": {"lidar": False}, collab: {"radar": False}}}))
    for idx in range(len(ds)):
        s = ds[idx]
        ids, avail = _agents(s)
        assert ids == [ego, collab]
        assert avail == {"lidar": [False, True], "radar": [True, False]}
        b = ds.collate_batch_test([s])["ego"]
        assert _voxel_agents(b, "processed_lidar") == {1}
        assert _voxel_agents(b, "processed_radar") == {0}
    # the agent id beats the ego rule
    ds = _ds(_hypes(tiny_opv2v / "train", {"agents": {"ego": {"radar": False}, ego: {"radar": True}}}))
    assert _agents(ds[0])[1]["radar"] == [True, True]


def test_modality_switch_beats_the_fleet(tiny_opv2v):
    h = _hypes(tiny_opv2v / "train", {"default": {"radar": True}})
    h["modality"] = dict(h["modality"], radar=False)
    ds = _ds(h)
    assert _agents(ds[0])[1]["radar"] == [False, False]


def test_random_draws_are_seeded_per_sample(tiny_opv2v):
    fleet = {"random": {"radar": 0.5}, "seed": 3}
    a, b = _ds(_hypes(tiny_opv2v / "train", fleet)), _ds(_hypes(tiny_opv2v / "train", fleet))
    draws = [_agents(a[i])[1] for i in range(len(a))]
    assert draws == [_agents(b[i])[1] for i in range(len(b))]  # same sample -> same fleet
    assert [_agents(a[i])[1] for i in range(len(a))] == draws  # read again: same (no hidden state)
    assert all(d["lidar"] == [True, True] for d in draws)
    for p, want in ((0.0, False), (1.0, True)):
        d = _ds(_hypes(tiny_opv2v / "train", {"random": {"radar": p}}))
        assert all(_agents(d[i])[1]["radar"] == [want, want] for i in range(len(d)))
    # many agents: the share follows the probability; another seed gives other draws
    spec = FleetSpec({"random": {"radar": 0.3}, "seed": 1})
    got = np.array([spec.assign(str(k), False, False, "scene", i)["radar"] for i in range(50) for k in range(20)])
    assert 0.25 < got.mean() < 0.35
    other = FleetSpec({"random": {"radar": 0.3}, "seed": 2})
    got2 = np.array([other.assign(str(k), False, False, "scene", i)["radar"] for i in range(50) for k in range(20)])
    assert (got != got2).any()


def test_draw_per_agent_keeps_a_vehicles_sensors():
    spec = FleetSpec({"random": {"radar": 0.5}, "draw": "agent"})
    for agent in map(str, range(30)):
        per_frame = {spec.assign(agent, False, False, "scene_a", i)["radar"] for i in range(10)}
        assert len(per_frame) == 1
    per_sample = FleetSpec({"random": {"radar": 0.5}})
    assert any(len({per_sample.assign(str(a), False, False, "scene_a", i)["radar"] for i in range(10)}) == 2
               for a in range(30))


def test_rsu_lidar_only_by_default(tiny_opv2v, tmp_path):
    """A collaborator folder renamed to a negative id is an RSU: LiDAR only unless the fleet says otherwise."""
    src = tiny_opv2v / "train"
    dst = tmp_path / "train"
    shutil.copytree(src, dst)
    scen = sorted(p for p in dst.iterdir() if p.is_dir())[0]
    cavs = sorted(p.name for p in scen.iterdir() if p.is_dir())
    (scen / cavs[1]).rename(scen / "-1")
    ds = _ds(_hypes(dst, {}))  # an empty fleet section: the defaults
    ids, avail = _agents(ds[0])
    assert "-1" in ids
    k = ids.index("-1")
    assert avail["radar"][k] is False and avail["lidar"][k] is True
    assert all(avail["radar"][i] for i in range(len(ids)) if i != k)
    b = ds.collate_batch_test([ds[0]])["ego"]
    assert k not in _voxel_agents(b, "processed_radar")
    ds = _ds(_hypes(dst, {"rsu": {"radar": True}}))
    assert _agents(ds[0])[1]["radar"][k] is True
    ds = _ds(_hypes(dst))  # no fleet section at all: every agent keeps every sensor (the former behaviour)
    assert _agents(ds[0])[1]["radar"][k] is True


def test_blanked_radar_gets_no_augmentation_ghosts(tiny_opv2v):
    """radar_artefacts adds ghost points to every agent's radar; an agent without radar still has none."""
    aug = [{"NAME": "radar_artefacts", "GHOST_RATE": 0.5, "DOPPLER_NOISE_STD": 0.3}]
    ds0 = _ds(_hypes(tiny_opv2v / "train"))
    collab = ds0[0]["ego"]["cav_ids"][1]
    ds = _ds(_hypes(tiny_opv2v / "train", {"agents": {collab: {"radar": False}}}, data_augment=aug), train=True)
    b = ds.collate_batch_train([ds[0]])["ego"]
    assert _voxel_agents(b, "processed_radar") == {0}
    assert b["modality_available"]["radar"].tolist() == [True, False]


@pytest.mark.parametrize("fleet, key", [
    ({"agent": {}}, "fleet.agent"),
    ({"random": {"radr": 0.5}}, "fleet.random.radr"),
    ({"random": {"radar": 1.5}}, "fleet.random.radar"),
    ({"default": {"lidar": "false"}}, "fleet.default.lidar"),
    ({"rsu": {"lida": True}}, "fleet.rsu.lida"),
    ({"agents": {"641": {"camera": False}}}, "fleet.agents.641.camera"),
    ({"agents": {"641": {"radar": 1}}}, "fleet.agents.641.radar"),
    ({"draw": "frame"}, "fleet.draw"),
    ({"seed": -1}, "fleet.seed"),
    (["radar"], "fleet"),
])
def test_fleet_validation_names_the_key(fleet, key, tiny_opv2v):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        check_fleet(fleet, "h.yaml")
    h = _hypes(tiny_opv2v / "train", fleet)
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        validate_hypes(copy.deepcopy(h), "h.yaml")
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        _ds(h)


def test_fleet_typo_did_you_mean():
    with pytest.raises(ConfigError, match="did you mean 'agents'"):
        check_fleet({"agent": {"1": {"radar": False}}})
    with pytest.raises(ConfigError, match="did you mean 'fleet'"):
        validate_hypes({"flet": {}, "name": "x"}, "h.yaml")


def test_valid_fleet_passes_the_validator(tiny_opv2v):
    h = _hypes(tiny_opv2v / "train", {"draw": "agent", "seed": 2, "default": {"lidar": True, "radar": False},
                                      "rsu": {"radar": False}, "random": {"radar": 0.5},
                                      "agents": {"ego": {"radar": True}, "-1": {"lidar": True}}})
    validate_hypes(h, "h.yaml")
    assert _ds(h)[0]["ego"]["modality_available"]["radar"].tolist()[0] is True
