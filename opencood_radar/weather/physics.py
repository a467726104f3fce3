"""LISA physics (Kilic et al. 2021, "LiDAR Light Scattering Augmentation"), one named function per formula.

Units: drop diameters D in mm unless the name says otherwise, ranges in metres, drop-size
densities N(D) in m^-3 mm^-1, extinction coefficients alpha in m^-1, powers normalised as in
LISA (a Lambertian target of reflectivity rho at range R in clear air returns rho / R^2).
"""
from __future__ import annotations

import math
from functools import lru_cache
from typing import Dict, Tuple

import numpy as np

from .mie import qext

# LISA defaults
WAVELENGTH_M = 905e-9
WATER_INDEX = 1.328
R_MAX = 200.0           # m: a 90 % target at R_MAX is just visible
BEAM_DIVERGENCE = 3e-3  # rad
D_MIN_RAIN = 0.05       # mm, smallest drop counted
D_MAX_RAIN = 10.0       # mm, largest drop drawn (Marshall-Palmer is negligible beyond)
RANGE_ACCURACY = 0.09   # m

# Gamma fog models (LISA after Rasshofer et al.): rho [cm^-3], alpha [-], g [-], r_c [um]
FOG_MODELS: Dict[str, Tuple[float, float, float, float]] = {
    "strong_advection": (20.0, 3.0, 1.0, 10.0),
    "moderate_advection": (20.0, 3.0, 1.0, 8.0),
    "chu_hogg": (20.0, 2.0, 0.5, 1.0),
}

# How n(r) (a density per unit *radius*) becomes N(D) (a density per unit *diameter*):
#   "physical": N(D) = n(D/2) dr/dD = n(D/2) / 2, so that integral N(D) dD = rho (the number of drops);
#   "lisa":     N(D) = n(D/2), the reference LISA code's convention (no dr/dD factor), which doubles every
#               fog extinction coefficient. The paper's benchmark was made with LISA's code, hence the default.
FOG_CONVENTIONS = ("lisa", "physical")
DEFAULT_FOG_CONVENTION = "lisa"


def check_fog_convention(convention: str) -> str:
    """Validate a fog convention name (``lisa`` | ``physical``) and return it."""
    if convention not in FOG_CONVENTIONS:
        raise ValueError(f"fog_convention: unknown {convention!r}; known: {', '.join(FOG_CONVENTIONS)}")
    return convention


def _trapz(y: np.ndarray, x: np.ndarray) -> float:
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(x)))


def marshall_palmer_slope(rain_rate: float) -> float:
    """Marshall-Palmer slope Lambda = 4.1 R^-0.21 (mm^-1), R in mm/h. LISA (Kilic et al. 2021), rain model."""
    if not rain_rate > 0:
        raise ValueError(f"rain_rate: expected a positive rate in mm/h, got {rain_rate!r}")
    return 4.1 * float(rain_rate) ** -0.21


def marshall_palmer(diameter_mm, rain_rate: float) -> np.ndarray:
    """Marshall-Palmer drop-size density N(D) = N0 exp(-Lambda D), N0 = 8000 m^-3 mm^-1.

    LISA (Kilic et al. 2021), rain: D in mm, R in mm/h, returns m^-3 mm^-1.
    """
    return 8000.0 * np.exp(-marshall_palmer_slope(rain_rate) * np.asarray(diameter_mm, dtype=np.float64))


def rain_drop_density(rain_rate: float, d_min: float = D_MIN_RAIN, d_max: float = D_MAX_RAIN) -> float:
    """N_tot = integral_{Dmin}^{Dmax} N(D) dD (m^-3), the drops per cubic metre counted by LISA's
    rain Monte Carlo (Kilic et al. 2021; Marshall-Palmer integrated in closed form)."""
    lam = marshall_palmer_slope(rain_rate)
    return 8000.0 / lam * (math.exp(-lam * d_min) - math.exp(-lam * d_max))


def gamma_fog_distribution(diameter_mm, rho: float, alpha: float, g: float, r_c: float,
                           convention: str = DEFAULT_FOG_CONVENTION) -> np.ndarray:
    """Gamma (modified) drop-size distribution of fog, LISA (Kilic et al. 2021) after Rasshofer et al.

    n(r) = g rho b^((alpha+1)/g) / Gamma((alpha+1)/g) r^alpha exp(-b r^g), b = alpha / (g r_c^g),
    with r the radius in um, rho in cm^-3 (so that integral n(r) dr = rho), r_c the modal radius (um).
    Returned as a density per diameter, N(D) in m^-3 mm^-1, for D in mm:

    - ``convention="physical"``: N(D) = n(D/2 * 1e3) * (dr/dD = 1/2) * 1e3 (um per mm) * 1e6 (cm^3 per m^3),
      so that integral N(D) dD = rho * 1e6 m^-3;
    - ``convention="lisa"``: N(D) = n(D/2 * 1e3) * 1e9, as the reference LISA implementation evaluates it
      (without the dr/dD factor: integral N(D) dD = 2 rho * 1e6 m^-3, twice the extinction).
    """
    check_fog_convention(convention)
    r_um = np.asarray(diameter_mm, dtype=np.float64) * 1e3 / 2.0
    b = alpha / (g * r_c ** g)
    k = (alpha + 1.0) / g
    log_n = math.log(g * rho) + k * math.log(b) - math.lgamma(k) + alpha * np.log(np.clip(r_um, 1e-30, None)) - b * r_um ** g
    dr_dd = 0.5 if convention == "physical" else 1.0
    return np.exp(log_n) * dr_dd * 1e3 * 1e6


def extinction_coefficient(diameter_mm: np.ndarray, density: np.ndarray,
                           m: float = WATER_INDEX, wavelength_m: float = WAVELENGTH_M) -> float:
    """Extinction alpha = (pi/4) 1e-6 integral D^2 Q_ext(D) N(D) dD  (m^-1).

    LISA (Kilic et al. 2021): D in mm (the 1e-6 turns mm^2 into m^2), N(D) in m^-3 mm^-1, Q_ext from
    Mie theory at ``wavelength_m`` for index ``m``. Integrated by the trapezoid rule on the given grid.
    """
    d = np.asarray(diameter_mm, dtype=np.float64)
    q = qext(d * 1e-3, m, wavelength_m)
    return (math.pi / 4.0) * 1e-6 * _trapz(d ** 2 * q * np.asarray(density, dtype=np.float64), d)


@lru_cache(maxsize=256)
def rain_extinction(rain_rate: float, m: float = WATER_INDEX, wavelength_m: float = WAVELENGTH_M,
                    d_min: float = D_MIN_RAIN, d_max: float = D_MAX_RAIN) -> float:
    """alpha(R) (m^-1) of Marshall-Palmer rain of rate R mm/h: the LISA extinction integral
    (Kilic et al. 2021) over D in [d_min, d_max] mm."""
    d = np.linspace(d_min, d_max, 4000)
    return extinction_coefficient(d, marshall_palmer(d, rain_rate), m, wavelength_m)


@lru_cache(maxsize=16)
def fog_extinction(fog_model: str, m: float = WATER_INDEX, wavelength_m: float = WAVELENGTH_M,
                   convention: str = DEFAULT_FOG_CONVENTION) -> float:
    """alpha (m^-1) of a gamma fog model: LISA's extinction integral (Kilic et al. 2021) over radii 0.01-300 um,
    with N(D) in the given ``convention`` (see :func:`gamma_fog_distribution`; ``lisa`` = 2 x ``physical``)."""
    if fog_model not in FOG_MODELS:
        raise ValueError(f"fog_model: unknown {fog_model!r}; known: {', '.join(sorted(FOG_MODELS))}")
    check_fog_convention(convention)
    d_mm = np.logspace(np.log10(0.02e-3), np.log10(0.6), 3000)
    n_d = gamma_fog_distribution(d_mm, *FOG_MODELS[fog_model], convention=convention)
    return extinction_coefficient(d_mm, n_d, m, wavelength_m)


def visibility_to_extinction(visibility_m: float) -> float:
    """alpha = ln(20) / MOR (m^-1): meteorological optical range (5 % contrast), as LISA (Kilic et al. 2021)
    relates fog visibility to extinction."""
    if not visibility_m > 0:
        raise ValueError(f"visibility: expected a positive distance in metres, got {visibility_m!r}")
    return math.log(20.0) / float(visibility_m)


def extinction_to_visibility(alpha: float) -> float:
    """MOR = ln(20) / alpha (m), the inverse of :func:`visibility_to_extinction` (LISA, Kilic et al. 2021)."""
    return math.log(20.0) / float(alpha)


def ulbrich_atlas_db_per_km(rain_rate) -> np.ndarray:
    """Ulbrich-Atlas empirical rain attenuation k = 1.45 R^0.64 dB/km (reference used by LISA, Kilic et al. 2021)."""
    return 1.45 * np.asarray(rain_rate, dtype=np.float64) ** 0.64


def extinction_to_db_per_km(alpha) -> np.ndarray:
    """Convert alpha (m^-1) to one-way attenuation in dB/km: alpha * 1000 * 10 / ln 10 (as LISA, Kilic et al. 2021,
    compares its rain extinction with Ulbrich-Atlas)."""
    return np.asarray(alpha, dtype=np.float64) * 1000.0 * 10.0 / math.log(10.0)


def received_power(reflectivity, range_m, alpha) -> np.ndarray:
    """Hard-target return P0 = rho exp(-2 alpha R) / R^2 (LISA, Kilic et al. 2021; two-way attenuation)."""
    r = np.asarray(range_m, dtype=np.float64)
    return np.asarray(reflectivity, dtype=np.float64) * np.exp(-2.0 * alpha * r) / r ** 2


def detection_threshold(r_max: float = R_MAX) -> float:
    """P_min = 0.9 / r_max^2: a 90 % reflective target at r_max is just detected (LISA, Kilic et al. 2021)."""
    return 0.9 / float(r_max) ** 2


def range_noise_sigma(power, p_min: float, range_accuracy: float = RANGE_ACCURACY) -> np.ndarray:
    """Range noise sigma = dR / sqrt(2 SNR), SNR = P / P_min (LISA, Kilic et al. 2021), metres."""
    snr = np.maximum(np.asarray(power, dtype=np.float64) / p_min, 1e-12)
    return range_accuracy / np.sqrt(2.0 * snr)


def beam_cone_volume(range_m, beam_divergence: float = BEAM_DIVERGENCE) -> np.ndarray:
    """Volume of the beam cone up to R: (pi/3) R (tan(theta) R / 2)^2 (m^3) (LISA, Kilic et al. 2021)."""
    r = np.asarray(range_m, dtype=np.float64)
    return (math.pi / 3.0) * r * (math.tan(beam_divergence) * r / 2.0) ** 2


def water_reflectivity(m: float = WATER_INDEX) -> float:
    """Fresnel reflectivity of a water drop at normal incidence rho_w = |(m-1)/(m+1)|^2 (LISA, Kilic et al. 2021)."""
    return abs((m - 1.0) / (m + 1.0)) ** 2


def drop_power(diameter_m, range_m, alpha, beam_divergence: float = BEAM_DIVERGENCE,
               m: float = WATER_INDEX) -> np.ndarray:
    """Return of one drop: rho_w exp(-2 alpha r) min((D / D_beam(r))^2, 1) / r^2, D_beam(r) = r tan(theta).

    LISA (Kilic et al. 2021): the drop intercepts the fraction (D/D_beam)^2 of the beam (at most all of it).
    D and r in metres.
    """
    r = np.asarray(range_m, dtype=np.float64)
    frac = np.minimum((np.asarray(diameter_m, dtype=np.float64) / (r * math.tan(beam_divergence))) ** 2, 1.0)
    return water_reflectivity(m) * np.exp(-2.0 * alpha * r) * frac / r ** 2


def drop_critical_range(d_max_m: float, p_min: float, beam_divergence: float = BEAM_DIVERGENCE,
                        m: float = WATER_INDEX) -> float:
    """Largest range (m) at which a drop of diameter ``d_max_m`` can still return >= P_min (no attenuation).

    Follows from :func:`drop_power` (LISA, Kilic et al. 2021) with exp(-2 alpha r) <= 1: beyond it no drop of diameter <= d_max can be detected, so the
    Monte Carlo only needs the drops of the cone up to this range (an exact truncation, not an approximation).
    """
    rho_w = water_reflectivity(m)
    r_full = math.sqrt(rho_w / p_min)                # range where a beam-filling drop drops below P_min
    if r_full * math.tan(beam_divergence) <= d_max_m:  # still beam-filling there
        return r_full
    return (rho_w * d_max_m ** 2 / (math.tan(beam_divergence) ** 2 * p_min)) ** 0.25
