"""BM2CP-lite (point_pillar_bm2cp_lite_radar): the light CPU stand-in keeps building, training and communicating."""
import pytest
import torch

from opencood_radar.testing.synthetic_batch import make_batch
from opencood_radar.config import load_hypes
from opencood_radar.config.hypes_files import resolve_hypes_path
from opencood_radar.registry import MODELS, create_model


def hypes(v):
    return load_hypes(resolve_hypes_path(f"tiny/bm2cp_lite_{v}.yaml"))


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def test_lite_is_its_own_registered_model():
    assert MODELS.get_core_method("point_pillar_bm2cp_lite_radar") is not MODELS.get_core_method("point_pillar_bm2cp_radar")


@pytest.mark.parametrize("v", ["lc", "rc", "rca"])
def test_lite_tiny_recipe_builds_and_trains_one_step(v):
    torch.manual_seed(0)
    h = hypes(v)
    model = create_model(h).train()
    assert type(model).__name__ == "PointPillarBm2cpLiteRadar"
    out = model(make_batch(h, record_len=(2, 1), proj_first=False, n_pillars=40))
    assert out["psm"].shape[:2] == (2, 2) and 0.0 <= float(out["comm_rate"]) <= 1.0
    (out["psm"].pow(2).mean() + out["rm"].pow(2).mean()).backward()
    assert float(sum(p.grad.abs().sum() for p in model.camera.parameters() if p.grad is not None)) > 0
    assert float(sum(p.grad.abs().sum() for p in model.pillar.vfe.parameters() if p.grad is not None)) > 0


def test_lite_comm_rate_falls_as_its_fixed_threshold_rises():
    torch.manual_seed(0)
    h = hypes("rc")
    model = create_model(h).eval()
    batch = make_batch(h, record_len=(3,), proj_first=True)
    rates = []
    with torch.no_grad():
        for thre in (0.0, 0.45, 0.5, 0.55, 1.0):
            model.pipeline.fusion.communication.thre = thre
            rates.append(float(model(batch)["comm_rate"]))
    assert all(a >= b for a, b in zip(rates, rates[1:])), rates
    assert rates[0] == pytest.approx(1.0) and rates[-1] == 0.0


def test_lite_takes_the_lift_splat_options():
    """The lite's camera is the same LiftSplat: the released BM2CP rules by default, ours by option, bad values
    refused with the key."""
    from opencood_radar.errors import ModelConfigError

    h = hypes("lc")
    assert create_model(h).camera.options["index"] == "trunc"
    h["model"]["args"]["img_params"]["lift_splat"] = {"pixel_samples": "cell_centre"}
    assert create_model(h).camera.options["pixel_samples"] == "cell_centre"
    h["model"]["args"]["img_params"]["lift_splat"] = {"pixel_samples": "grid"}
    with pytest.raises(ModelConfigError, match=r"model\.args\.img_params\.lift_splat\.pixel_samples"):
        create_model(h)
