"""Physics checks of the weather models as printed tables and a retention-vs-range figure.

``python -m opencood_radar.weather.report [OUT_DIR]`` (default docs/figures) prints the tables and writes
``weather_retention.png`` (and ``weather_camera.png``) there. Numbers in docs/weather.md come from it.
"""
from __future__ import annotations

import math
import os
import sys
from typing import Dict, List

import numpy as np

import opencood_radar.weather.physics as ph
from opencood_radar.utils.atomic import atomic_path

from .camera import augment_camera
from .files import publish
from .lidar import KEPT, LOST, MOVED, augment_lidar, fog_lidar

RAIN_RATES = (1, 2, 5, 10, 12, 20, 25, 30, 40, 50)
RANGE_BINS = (0, 5, 10, 20, 30, 40, 50, 60, 80, 100, 120, 150, 200)
REPORT_CONDITIONS = (
    ("soft_rain", {}), ("heavy_rain", {}),
    ("fog", {"fog_model": "chu_hogg"}), ("fog", {"fog_model": "moderate_advection"}),
    ("fog", {"fog_model": "strong_advection"}), ("fog_rain", {}),
)


def _label(cond, kw):
    return cond + ("" if not kw else " (" + ", ".join(f"{v}" for v in kw.values()) + ")")


def rain_table() -> List[dict]:
    rows = []
    for r in RAIN_RATES:
        a = ph.rain_extinction(float(r))
        model, ref = float(ph.extinction_to_db_per_km(a)), float(ph.ulbrich_atlas_db_per_km(r))
        rows.append(dict(rate=r, alpha=a, db_km=model, ulbrich_atlas=ref, ratio=model / ref,
                         mor=ph.extinction_to_visibility(a)))
    return rows


def fog_table(convention: str = ph.DEFAULT_FOG_CONVENTION) -> List[dict]:
    """Per fog model: alpha (Mie), its Q_ext = 2 estimate 2 pi rho E[r^2] (x2 under ``lisa``), MOR, dB/km."""
    ph.check_fog_convention(convention)
    rows = []
    for name, (rho, a, g, rc) in ph.FOG_MODELS.items():
        alpha = ph.fog_extinction(name, convention=convention)
        b = a / (g * rc ** g)
        k = (a + 1) / g
        er2 = math.exp(math.lgamma(k + 2 / g) - math.lgamma(k)) * b ** (-2 / g) * 1e-12
        alpha_geo = 2 * math.pi * rho * 1e6 * er2 * (2.0 if convention == "lisa" else 1.0)
        rows.append(dict(model=name, convention=convention, rho=rho, alpha_shape=a, g=g, rc=rc, alpha=alpha,
                         alpha_q2=alpha_geo, mor=ph.extinction_to_visibility(alpha),
                         db_km=float(ph.extinction_to_db_per_km(alpha))))
    return rows


def fog_convention_table() -> str:
    """The table of docs/weather.md: alpha (1/m) and visibility MOR = ln 20 / alpha (m) of every fog model under
    both fog conventions (``lisa``: the reference LISA code; ``physical``: with dr/dD = 1/2)."""
    rows = []
    lisa = {r["model"]: r for r in fog_table("lisa")}
    phys = {r["model"]: r for r in fog_table("physical")}
    for name in ph.FOG_MODELS:
        a, b = lisa[name], phys[name]
        rows.append([name, f"{a['alpha']:.4e}", f"{a['mor']:.1f}", f"{b['alpha']:.4e}", f"{b['mor']:.1f}",
                     f"{a['alpha'] / b['alpha']:.3f}"])
    return _fmt_table(["fog model", "lisa alpha 1/m", "lisa MOR m", "physical alpha 1/m", "physical MOR m",
                       "lisa/physical"], rows)


def retention_curves(n_points: int = 60000, seed: int = 0) -> Dict[str, dict]:
    """Fraction of true returns kept (label KEPT) and of returns moved to a drop per range bin, for a scan with ranges uniform in 1-200 m and
    reflectivity uniform in [0.05, 1]; also the 'clear + threshold' curve (alpha = 0) as the sensor baseline."""
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n_points, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    r = rng.uniform(1.0, 200.0, n_points)
    pts = np.c_[d * r[:, None], rng.uniform(0.05, 1.0, n_points)]
    bins = np.asarray(RANGE_BINS, dtype=float)
    idx = np.digitize(r, bins) - 1
    out = {}

    def curve(labels):
        keep = labels == KEPT
        return dict(kept=np.array([keep[idx == i].mean() for i in range(len(bins) - 1)]),
                    moved=np.array([(labels[idx == i] == MOVED).mean() for i in range(len(bins) - 1)]),
                    total_kept=float(keep.mean()))

    out["clear (threshold only)"] = curve(fog_lidar(pts, 0.0, np.random.default_rng(seed))[1])
    for cond, kw in REPORT_CONDITIONS:
        out[_label(cond, kw)] = curve(augment_lidar(pts, cond, seed=seed, **kw)[1])
    vis = {}
    for name in ph.FOG_MODELS:
        mor = ph.extinction_to_visibility(ph.fog_extinction(name))
        lab = augment_lidar(pts, "fog", fog_model=name, seed=seed)[1]
        far = r > mor
        vis[name] = (mor, float((lab[far] != LOST).mean()) if far.any() else float("nan"), int(far.sum()))
    for v in (50.0, 100.0, 150.0):
        lab = augment_lidar(pts, "fog", visibility=v, seed=seed)[1]
        far = r > v
        vis[f"visibility {v:.0f} m"] = (v, float((lab[far] != LOST).mean()), int(far.sum()))
    return {"curves": out, "beyond_visibility": vis, "bins": bins}


def _fmt_table(header, rows):
    widths = [max(len(str(h)), *(len(str(r[i])) for r in rows)) for i, h in enumerate(header)]
    line = lambda cells: "| " + " | ".join(str(c).rjust(w) for c, w in zip(cells, widths)) + " |"
    return "\n".join([line(header), "|" + "|".join("-" * (w + 2) for w in widths) + "|"] + [line(r) for r in rows])


def camera_example(out_path: str) -> None:
    """A synthetic road-like image with a depth ramp, shown clear / soft_rain / heavy_rain / fog / fog_rain."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    h, w = 120, 200
    yy, xx = np.mgrid[0:h, 0:w]
    horizon = h // 3
    depth = np.where(yy > horizon, 2.0 * (h - horizon) / np.maximum(yy - horizon, 1) * 5.0, 0.0)
    img = np.zeros((h, w, 3), np.uint8)
    img[yy <= horizon] = (120, 160, 220)
    img[yy > horizon] = (70, 70, 75)
    stripes = (yy > horizon) & (np.abs(xx - w / 2) < 2 + (yy - horizon) * 0.05) & ((yy // 6) % 2 == 0)
    img[stripes] = (230, 230, 230)
    for cx in (40, 150):   # two 'cars' at 15 m and 60 m
        dd = 15.0 if cx == 40 else 60.0
        y0 = horizon + int(10 * 15 / dd * 2)
        sz = int(300 / dd)
        img[y0:y0 + sz, cx:cx + 2 * sz] = (200, 30, 30)
        depth[y0:y0 + sz, cx:cx + 2 * sz] = dd
    conds = ["clear", "soft_rain", "heavy_rain", "fog", "fog_rain"]
    fig, axes = plt.subplots(1, len(conds), figsize=(3.2 * len(conds), 2.4))
    for ax, c in zip(axes, conds):
        ax.imshow(augment_camera(img, c, depth=depth, seed=0))
        ax.set_title(c)
        ax.axis("off")
    fig.tight_layout()
    with atomic_path(out_path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)


def make_report(out_dir: str = "docs/figures", n_points: int = 60000, seed: int = 0, camera: bool = True) -> dict:
    """Print the physics tables, save ``weather_retention.png`` (and ``weather_camera.png``) in ``out_dir``.

    Returns dict(rain=rows, fog=rows, retention=..., text=the printed text, figures=[paths]).
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    os.makedirs(out_dir, exist_ok=True)
    lines = []
    rain = rain_table()
    lines.append("Rain extinction alpha(R) (Marshall-Palmer + Mie, 905 nm) vs Ulbrich-Atlas k = 1.45 R^0.64 dB/km")
    lines.append(_fmt_table(["R mm/h", "alpha 1/m", "model dB/km", "U-A dB/km", "model/U-A", "MOR m"],
                            [[r["rate"], f"{r['alpha']:.3e}", f"{r['db_km']:.2f}", f"{r['ulbrich_atlas']:.2f}",
                              f"{r['ratio']:.3f}", f"{r['mor']:.0f}"] for r in rain]))
    worst = max(abs(r["ratio"] - 1) for r in rain)
    lines.append(f"largest deviation from Ulbrich-Atlas over 1-50 mm/h: {100 * worst:.1f} %")
    fog = fog_table("lisa") + fog_table("physical")
    lines.append("")
    lines.append("Fog models (gamma drop sizes, Mie at 905 nm): alpha, MOR = ln(20)/alpha, and the Q_ext = 2 estimate")
    lines.append(_fmt_table(["model", "convention", "rho cm^-3", "alpha", "g", "r_c um", "alpha 1/m",
                             "alpha(Q=2) 1/m", "MOR m"],
                            [[f["model"], f["convention"], f["rho"], f["alpha_shape"], f["g"], f["rc"],
                              f"{f['alpha']:.4e}", f"{f['alpha_q2']:.4e}", f"{f['mor']:.0f}"] for f in fog]))
    lines.append("")
    lines.append("Fog conventions side by side (docs/weather.md)")
    lines.append(fog_convention_table())
    ret = retention_curves(n_points, seed)
    bins = ret["bins"]
    lines.append("")
    lines.append(f"Share of true target returns kept (label kept; moved-to-drop and lost excluded) per range bin [m]; scan of {n_points} points, ranges U(1, 200) m, "
                 "reflectivity U(0.05, 1)")
    hdr = ["condition"] + [f"{int(bins[i])}-{int(bins[i + 1])}" for i in range(len(bins) - 1)] + ["all"]
    lines.append(_fmt_table(hdr, [[k] + [f"{x:.2f}" for x in v["kept"]] + [f"{v['total_kept']:.3f}"]
                                  for k, v in ret["curves"].items()]))
    lines.append("")
    lines.append("Share of returns moved to a rain drop (spurious near-range returns) per range bin")
    lines.append(_fmt_table(hdr[:-1], [[k] + [f"{x:.3f}" for x in v["moved"]] for k, v in ret["curves"].items()
                                       if "rain" in k]))
    lines.append("")
    lines.append("Fog: share of returns beyond the visibility (MOR) that survive")
    lines.append(_fmt_table(["fog", "MOR m", "points beyond", "kept beyond MOR"],
                            [[k, f"{v[0]:.0f}", v[2], f"{v[1]:.4f}" if v[2] else "n/a (MOR > 200 m)"]
                             for k, v in ret["beyond_visibility"].items()]))
    text = "\n".join(lines)
    print(text)

    centres = 0.5 * (bins[1:] + bins[:-1])
    fig, ax = plt.subplots(figsize=(7.5, 4.5))
    for k, v in ret["curves"].items():
        ax.plot(centres, v["kept"], marker="o", ms=3, label=k, ls="--" if "clear" in k else "-")
    ax.set_xlabel("range [m]")
    ax.set_ylabel("share of true LiDAR returns kept")
    ax.set_title("LISA-style weather: LiDAR retention vs range (905 nm, rmax 200 m)")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    figures = [os.path.join(out_dir, "weather_retention.png")]
    with atomic_path(figures[0]) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    publish(figures[0])
    if camera:
        figures.append(os.path.join(out_dir, "weather_camera.png"))
        camera_example(figures[-1])
        publish(figures[-1])
    return dict(rain=rain, fog=fog, retention=ret, text=text, figures=figures)


if __name__ == "__main__":  # pragma: no cover
    make_report(sys.argv[1] if len(sys.argv) > 1 else "docs/figures")
