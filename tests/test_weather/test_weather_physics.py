import math
import os

import numpy as np
import pytest

from opencood_radar.weather import physics as ph
from opencood_radar.weather.mie import qext

RATES = [1, 2, 5, 10, 12, 20, 30, 40, 50]


def _trapz(y, x):
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(x)))


def test_rain_extinction_matches_ulbrich_atlas_within_25_percent():
    model = ph.extinction_to_db_per_km([ph.rain_extinction(r) for r in RATES])
    ref = ph.ulbrich_atlas_db_per_km(RATES)
    ratio = model / ref
    print("R mm/h, model dB/km, Ulbrich-Atlas dB/km:", list(zip(RATES, model.round(2), ref.round(2))))
    assert np.all(np.abs(ratio - 1) < 0.25), ratio
    assert np.all(np.diff(model) > 0)  # more rain, more extinction


def test_rain_extinction_geometric_limit_closed_form():
    # with Q_ext = 2, alpha = (pi/2) 1e-6 N0 * int D^2 e^{-Lambda D} dD; Mie Q_ext ~ 2 for mm drops -> within 2 %
    for r in (5.0, 40.0):
        lam = ph.marshall_palmer_slope(r)
        d = np.linspace(ph.D_MIN_RAIN, ph.D_MAX_RAIN, 20001)
        ref = (math.pi / 2) * 1e-6 * 8000 * _trapz(d ** 2 * np.exp(-lam * d), d)
        assert ph.rain_extinction(r) == pytest.approx(ref, rel=0.02)


def test_marshall_palmer_drop_density_closed_form():
    d = np.linspace(ph.D_MIN_RAIN, ph.D_MAX_RAIN, 20001)
    assert ph.rain_drop_density(12.0) == pytest.approx(_trapz(ph.marshall_palmer(d, 12.0), d), rel=1e-4)


@pytest.mark.parametrize("model", sorted(ph.FOG_MODELS))
def test_gamma_fog_normalised_and_extinction_vs_moment(model):
    rho, a, g, rc = ph.FOG_MODELS[model]
    d = np.logspace(np.log10(0.02e-3), np.log10(0.6), 20000)
    n = ph.gamma_fog_distribution(d, rho, a, g, rc, convention="physical")
    assert _trapz(n, d) == pytest.approx(rho * 1e6, rel=1e-3)          # rho cm^-3 -> m^-3
    n_lisa = ph.gamma_fog_distribution(d, rho, a, g, rc, convention="lisa")
    assert _trapz(n_lisa, d) == pytest.approx(2 * rho * 1e6, rel=1e-3)  # LISA's N(D) lacks dr/dD = 1/2
    # geometric-optics estimate alpha ~ 2 pi rho E[r^2], E[r^2] of the generalised gamma in closed form
    b = a / (g * rc ** g)
    k = (a + 1) / g
    er2 = math.exp(math.lgamma(k + 2 / g) - math.lgamma(k)) * b ** (-2 / g) * 1e-12   # m^2
    alpha_geo = 2 * math.pi * rho * 1e6 * er2
    alpha = ph.fog_extinction(model, convention="physical")
    tol = 0.05 if model != "chu_hogg" else 0.35   # chu_hogg drops are ~1 um: Q_ext departs from 2
    assert alpha == pytest.approx(alpha_geo, rel=tol)
    mor = ph.extinction_to_visibility(alpha)
    assert ph.visibility_to_extinction(mor) == pytest.approx(alpha, rel=1e-12)
    assert mor == pytest.approx(math.log(20) / alpha)


def test_fog_model_order_and_unknown():
    assert ph.fog_extinction("strong_advection") > ph.fog_extinction("moderate_advection") > ph.fog_extinction("chu_hogg")
    with pytest.raises(ValueError, match="chu_hogg"):
        ph.fog_extinction("pea_soup")


def test_qext_limits_and_interpolation():
    import miepython
    assert qext(5e-3) == pytest.approx(2.0, abs=0.02)        # 5 mm drop
    assert qext(0.05e-6) < 0.01                               # Rayleigh regime
    for d in (0.7e-6, 3.3e-6, 21e-6):
        direct = miepython.efficiencies(1.328, d, 905e-9)[0]
        assert float(qext(d)) == pytest.approx(float(direct), rel=0.03)


def test_threshold_received_power_and_noise():
    p_min = ph.detection_threshold(200.0)
    assert ph.received_power(0.9, 200.0, 0.0) == pytest.approx(p_min)
    assert ph.received_power(0.9, 201.0, 0.0) < p_min
    assert float(ph.range_noise_sigma(p_min, p_min)) == pytest.approx(0.09 / math.sqrt(2))
    assert float(ph.range_noise_sigma(100 * p_min, p_min)) == pytest.approx(0.009 / math.sqrt(2))


def test_drop_power_and_critical_range():
    p_min = ph.detection_threshold()
    rc = ph.drop_critical_range(10e-3, p_min)
    assert float(ph.drop_power(10e-3, rc, 0.0)) == pytest.approx(p_min, rel=1e-9)
    assert float(ph.drop_power(10e-3, rc * 1.01, 0.0)) < p_min
    # a drop larger than the beam returns rho_w / r^2
    assert float(ph.drop_power(1e-2, 1.0, 0.0)) == pytest.approx(ph.water_reflectivity() / 1.0)
    assert ph.water_reflectivity() == pytest.approx((0.328 / 2.328) ** 2)
    assert float(ph.beam_cone_volume(10.0)) == pytest.approx(math.pi / 3 * 10 * (math.tan(3e-3) * 5) ** 2)


def test_bad_rates():
    with pytest.raises(ValueError, match="rain_rate"):
        ph.marshall_palmer_slope(0.0)
    with pytest.raises(ValueError, match="visibility"):
        ph.visibility_to_extinction(-5)


def test_qext_disk_cache_written_atomically_and_corrupt_cache_rebuilt(tmp_path, monkeypatch):
    from opencood_radar.weather import mie
    monkeypatch.setenv("OPENCOOD_RADAR_CACHE", str(tmp_path))
    monkeypatch.setattr(mie, "N_TABLE", 40)      # a coarse table keeps the test fast
    monkeypatch.setattr(mie, "_MEMORY", {})
    d1, q1 = mie.qext_table(1.33, 905e-9)
    files = [f for f in os.listdir(tmp_path) if f.endswith(".npz")]
    assert len(files) == 1 and not [f for f in os.listdir(tmp_path) if f.endswith(".tmp")]
    (tmp_path / files[0]).write_bytes(b"broken")
    monkeypatch.setattr(mie, "_MEMORY", {})
    d2, q2 = mie.qext_table(1.33, 905e-9)
    assert np.array_equal(q1, q2)
    monkeypatch.setattr(mie, "_MEMORY", {})
    d3, q3 = mie.qext_table(1.33, 905e-9)      # now read back from the rebuilt file
    assert np.array_equal(q1, q3) and len(q3) == 40
