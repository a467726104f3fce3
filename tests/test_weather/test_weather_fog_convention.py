"""fog_convention: lisa | physical. The lisa alpha is checked against LISA's published fog model definition
(gamma drop-size constants, its N(D) evaluated as n(r = D/2) without dr/dD), integrated here independently
with Mie efficiencies computed directly by miepython (not the package's cached table)."""
import math

import numpy as np
import pytest

from opencood_radar.weather import LOST, augment_camera, augment_lidar
from opencood_radar.weather import physics as ph
from opencood_radar.weather.conditions import resolve
from opencood_radar.weather.report import fog_convention_table, fog_table

from weather_helpers import synthetic_scan

# Rasshofer et al. / LISA constants: rho (cm^-3), alpha, g, r_c (um), written out here on purpose
LISA_FOG = {"strong_advection": (20.0, 3.0, 1.0, 10.0), "moderate_advection": (20.0, 3.0, 1.0, 8.0),
            "chu_hogg": (20.0, 2.0, 0.5, 1.0)}


def _lisa_reference_alpha(rho, a, g, rc):
    import miepython
    d_mm = np.logspace(-5, np.log10(0.25), 700)                   # 10 nm .. 0.25 mm: all of the fog's drops
    d_um = d_mm * 1e3
    b = a / (g * rc ** g)
    n_r = g * rho * b ** ((a + 1) / g) * (d_um / 2) ** a * np.exp(-b * (d_um / 2) ** g) / math.gamma((a + 1) / g)
    n_d = 1e9 * n_r                                                # cm^-3 um^-1 -> m^-3 mm^-1, no dr/dD
    q = np.asarray(miepython.efficiencies(complex(1.328), d_mm * 1e-3, 905e-9)[0], dtype=np.float64)
    y = d_mm ** 2 * q * n_d
    return 1e-6 * math.pi / 4 * float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(d_mm)))


@pytest.mark.parametrize("model", sorted(LISA_FOG))
def test_lisa_convention_reproduces_lisa_alpha_within_2_percent(model):
    ref = _lisa_reference_alpha(*LISA_FOG[model])
    assert resolve("fog", fog_model=model, fog_convention="lisa")["alpha_fog"] == pytest.approx(ref, rel=0.02)
    assert ph.fog_extinction(model, convention="lisa") == pytest.approx(ref, rel=0.02)
    # the physical convention is half of it (dr/dD = 1/2), to the same precision
    assert ph.fog_extinction(model, convention="physical") == pytest.approx(ref / 2, rel=0.02)


def test_default_is_lisa_and_unknown_convention_is_refused():
    assert ph.DEFAULT_FOG_CONVENTION == "lisa"
    cfg = resolve("fog")
    assert cfg["fog_convention"] == "lisa"
    assert cfg["alpha_fog"] == ph.fog_extinction("moderate_advection", convention="lisa")
    with pytest.raises(ValueError, match="fog_convention"):
        resolve("fog", fog_convention="half")
    with pytest.raises(ValueError, match="fog_convention"):
        augment_lidar(np.ones((3, 4)), "fog", fog_convention="Lisa")


def test_visibility_does_not_depend_on_the_convention():
    a, b = resolve("fog", visibility=70.0, fog_convention="lisa"), resolve("fog", visibility=70.0,
                                                                          fog_convention="physical")
    assert a["alpha_fog"] == b["alpha_fog"] == pytest.approx(math.log(20) / 70.0)
    assert a["fog_convention"] is None        # recorded only where it changes alpha


@pytest.mark.parametrize("convention", ph.FOG_CONVENTIONS)
def test_rain_and_ulbrich_atlas_unchanged_under_both_conventions(convention):
    """Rain has no convention: fog_rain's rain part and the Ulbrich-Atlas agreement are the same for both."""
    cfg = resolve("fog_rain", fog_convention=convention)
    assert cfg["alpha_rain"] == ph.rain_extinction(40.0)
    for r in (1, 12, 40, 50):
        model = float(ph.extinction_to_db_per_km(ph.rain_extinction(float(r))))
        assert model == pytest.approx(float(ph.ulbrich_atlas_db_per_km(r)), rel=0.25)


@pytest.mark.parametrize("convention", ph.FOG_CONVENTIONS)
@pytest.mark.parametrize("model", ["strong_advection", "moderate_advection"])
def test_fog_removes_returns_beyond_its_visibility_under_both_conventions(convention, model):
    pts = synthetic_scan(20000, seed=4, r_max=200.0)
    mor = ph.extinction_to_visibility(ph.fog_extinction(model, convention=convention))
    _, lab = augment_lidar(pts, "fog", fog_model=model, fog_convention=convention, seed=1)
    r = np.linalg.norm(pts[:, :3], axis=1)
    assert (r > mor).sum() > 1000
    assert np.mean(lab[r > mor] != LOST) < 0.05
    assert np.mean(lab[r < 0.1 * mor] != LOST) > 0.5


def test_lisa_fog_is_denser_on_lidar_and_camera():
    pts = synthetic_scan(20000, seed=5, r_max=150.0)
    kept = {c: int((augment_lidar(pts, "fog", fog_model="moderate_advection", fog_convention=c)[1] != LOST).sum())
            for c in ph.FOG_CONVENTIONS}
    assert kept["lisa"] < kept["physical"]
    img = np.full((4, 6, 3), 30, np.uint8)
    out = {c: augment_camera(img, "fog", depth=60.0, fog_model="moderate_advection", fog_convention=c).mean()
           for c in ph.FOG_CONVENTIONS}
    assert out["lisa"] > out["physical"] > 30          # closer to the (bright) airlight


def test_convention_table_lists_both_conventions():
    text = fog_convention_table()
    for name in ph.FOG_MODELS:
        assert name in text
    rows = {r["model"]: r for r in fog_table("lisa")}
    assert f"{rows['strong_advection']['mor']:.1f}" in text
    assert rows["strong_advection"]["alpha"] == pytest.approx(2 * fog_table("physical")[0]["alpha"], rel=1e-9)


def test_converter_records_the_convention_and_defaults_to_lisa(source, tmp_path):
    import os
    import yaml
    from opencood_radar.tools.cli import main
    for conv, args in (("lisa", []), ("physical", ["--fog-convention", "physical"]),
                       ("lisa", ["--fog_convention", "lisa"])):
        dst = str(tmp_path / f"d_{conv}_{len(args)}")
        assert main(["weather", "--src", source, "--dst", dst, "--condition", "fog", "--no-progress", *args]) == 0
        p = yaml.safe_load(open(os.path.join(dst, "weather_manifest.yaml")))["parameters"]
        assert p["fog_convention"] == conv
        assert p["alpha_fog_per_m"] == pytest.approx(ph.fog_extinction("moderate_advection", convention=conv))
    with pytest.raises(SystemExit):                       # argparse refuses an unknown convention
        main(["weather", "--src", source, "--dst", str(tmp_path / "bad"), "--condition", "fog",
              "--fog-convention", "half"])
