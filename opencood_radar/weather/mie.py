"""Mie extinction efficiency Q_ext(D) of water spheres, tabulated once and cached.

LISA (Kilic et al. 2021) computes the extinction coefficient of rain and fog from Mie theory
at the LiDAR wavelength (905 nm) with the refractive index of water m = 1.328. Mie series are
slow for large size parameters, so Q_ext is tabulated once over log-spaced diameters with
``miepython`` and interpolated (in log D). Above size parameter x = pi D / lambda = 3000
(D > 0.86 mm at 905 nm) Q_ext is set to its geometric-optics limit 2 (the Mie values there
oscillate around 2 by < 1 %).

The table is cached in memory per (m, wavelength) and, optionally, on disk under
``~/.cache/opencood_radar`` (``OPENCOOD_RADAR_CACHE`` overrides the folder; written atomically;
a corrupt or mismatching cache file is ignored and rebuilt).
"""
from __future__ import annotations

import os
from typing import Dict, Tuple

import numpy as np

from opencood_radar.utils.atomic import atomic_path

X_MAX_MIE = 3000.0          # above this size parameter Q_ext := 2
D_MIN_TABLE_M = 0.02e-6     # 20 nm, far below any fog droplet
N_TABLE = 400

_MEMORY: Dict[Tuple[float, float], Tuple[np.ndarray, np.ndarray]] = {}


def _cache_dir() -> str:
    return os.environ.get("OPENCOOD_RADAR_CACHE", os.path.join(os.path.expanduser("~"), ".cache", "opencood_radar"))


def _compute_table(m: float, wavelength_m: float) -> Tuple[np.ndarray, np.ndarray]:
    import miepython  # listed dependency; imported lazily so importing the package stays fast

    d_max = X_MAX_MIE * wavelength_m / np.pi
    d = np.logspace(np.log10(D_MIN_TABLE_M), np.log10(d_max), N_TABLE)
    qext = np.asarray(miepython.efficiencies(complex(m), d, wavelength_m)[0], dtype=np.float64)
    if not np.all(np.isfinite(qext)):
        raise RuntimeError("miepython returned non-finite Q_ext values")
    return d, qext


def qext_table(m: float = 1.328, wavelength_m: float = 905e-9, disk_cache: bool = True):
    """(diameters in metres, Q_ext) table for water of index ``m`` at ``wavelength_m``."""
    key = (float(m), float(wavelength_m))
    if key in _MEMORY:
        return _MEMORY[key]
    fname = os.path.join(_cache_dir(), f"qext_m{m:.4f}_l{wavelength_m * 1e9:.1f}nm_n{N_TABLE}_x{X_MAX_MIE:.0f}.npz")
    table = None
    if disk_cache and os.path.isfile(fname):
        try:
            with np.load(fname, allow_pickle=False) as z:
                d, q = z["d"], z["q"]
            if d.shape == (N_TABLE,) and q.shape == (N_TABLE,) and np.all(np.isfinite(q)):
                table = (d, q)
        except Exception:  # corrupt cache: rebuild below
            table = None
    if table is None:
        table = _compute_table(m, wavelength_m)
        if disk_cache:
            try:
                with atomic_path(fname) as tmp:
                    with open(tmp, "wb") as fh:
                        np.savez(fh, d=table[0], q=table[1])
            except OSError:
                pass  # read-only home: the in-memory cache still works
    _MEMORY[key] = table
    return table


def qext(diameter_m, m: float = 1.328, wavelength_m: float = 905e-9) -> np.ndarray:
    """Mie extinction efficiency Q_ext (dimensionless) of water spheres of diameter ``diameter_m`` (metres).

    LISA (Kilic et al. 2021): Q_ext from Mie theory at the LiDAR wavelength; Q_ext -> 2 for large drops.
    """
    d_tab, q_tab = qext_table(m, wavelength_m)
    dm = np.asarray(diameter_m, dtype=np.float64)
    out = np.interp(np.log(np.clip(dm, d_tab[0], None)), np.log(d_tab), q_tab)
    out = np.where(dm > d_tab[-1], 2.0, out)
    return out
