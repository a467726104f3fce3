"""Figures like the paper's, as PNG (matplotlib, Agg backend):

- :func:`fig_lidar_radar_weather` (Fig. 1): BEV scatter of one CAV frame, LiDAR (top) and radar (bottom,
  coloured by compensated radial velocity) in clear weather (left) and fog (right);
- :func:`fig_radar_history` (Fig. 3): radar history aggregation without and with the Doppler motion
  compensation of Eq. (2) (points coloured by their time lag);
- :func:`fig_doppler_attention` (Fig. 5): radar points, the Doppler mask and the detector's confidence /
  attention maps of one frame;
- :func:`fig_robustness` (Fig. 6): AP@0.5 against pose error (left) and communication delay (right).

Every function reads data through the package's own readers / dataset class (so the figure shows exactly
what the models see) and writes its PNG atomically.
"""
from __future__ import annotations

import copy
import os
from typing import Dict, List, Optional, Sequence

import numpy as np

from opencood_radar.config.radar_schema import radar_columns
from opencood_radar.config.validate import get_dotted
from opencood_radar.eval.tables import VARIANT_LABELS, WEATHER_LABELS
from opencood_radar.paper.presets import SWEEP_SET
from opencood_radar.paper.variants import variant_hypes
from opencood_radar.training import override_data_dirs
from opencood_radar.utils.atomic import atomic_path


def pyplot():
    """``matplotlib.pyplot`` on the headless Agg backend (the figures of the package and of ``scripts/``)."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def save_png(fig, path: str, dpi: int = 110, bbox_inches: Optional[str] = "tight") -> str:
    """Write ``fig`` to ``path`` as PNG atomically and close it; returns ``path``."""
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=dpi, bbox_inches=bbox_inches)
    pyplot().close(fig)
    return path


def first_frame(split_dir: str):
    """(scenario folder, ego cav id, first timestamp) of the first scenario of a split."""
    from opencood_radar.data.layout import index_split

    scens = index_split(split_dir)
    if not scens:
        raise FileNotFoundError(f"{split_dir}: no scenario found")
    s = scens[0]
    return s.path, s.cavs[0], s.timestamps[min(len(s.timestamps) - 1, len(s.timestamps) // 2)]


def _radar_points(cav_dir: str, ts: str) -> np.ndarray:
    """All ``<ts>_radar{i}.npy`` of one CAV frame stacked: (N, 4) [x, y, z, v_rel] in its LiDAR frame."""
    pts = []
    for i in range(16):
        p = os.path.join(cav_dir, f"{ts}_radar{i}.npy")
        if os.path.isfile(p):
            a = np.load(p, allow_pickle=False)
            if a.ndim == 2 and a.shape[1] >= 4:
                pts.append(a[:, :4])
    return np.concatenate(pts, 0) if pts else np.zeros((0, 4), np.float32)


def _bev_axes(ax, rng, title):
    ax.set_xlim(rng[0], rng[3])
    ax.set_ylim(rng[1], rng[4])
    ax.set_aspect("equal")
    ax.set_title(title, fontsize=9)
    ax.set_xlabel("x (m)", fontsize=8)
    ax.set_ylabel("y (m)", fontsize=8)
    ax.tick_params(labelsize=7)


def _radar_doppler(hypes: Optional[dict], split: str, rel: str, ts: str, doppler: str):
    """(N, 2) radar xy in the CAV's LiDAR frame and the Doppler speed drawn: ``compensated`` = v_r of Eq. (1)
    (ego motion removed, so static walls read 0; through the dataset's own reader, one scan, no history), or
    ``uncompensated`` = the raw v_rel as stored (the sensor's own motion included)."""
    if doppler == "uncompensated":
        rad = _radar_points(os.path.join(split, rel), ts)
        return rad[:, :2], rad[:, 3]
    scen, cav = os.path.dirname(rel), os.path.basename(rel)
    from opencood_radar.eval.runner import build_eval_dataset

    h = copy.deepcopy(hypes)
    h.setdefault("radar", {})["history_frames"] = 0
    ds = build_eval_dataset(h, split)
    s = next((x for x in ds.scenarios if os.path.basename(os.path.normpath(x.path)) == scen), None)
    if s is None or cav not in s.cavs or ts not in s.timestamps:
        raise FileNotFoundError(f"{split}: no frame {rel}/{ts} for the Doppler figure")
    f = ds.radar_features(s, cav, s.timestamps.index(ts))
    if f is None:
        return np.zeros((0, 2)), np.zeros(0)
    return f[:, :2], f[:, radar_columns()["v_r"]]


DOPPLER_TITLES = {"compensated": "compensated Doppler v_r (Eq. 1, m/s)",
                  "uncompensated": "v_rel as measured, UNcompensated (m/s)"}


def fig_lidar_radar_weather(clear_split: str, fog_split: str, path: str, bev_range=(-60, -30, -4, 60, 30, 4),
                            hypes: Optional[dict] = None, doppler: str = "compensated") -> str:
    """Fig. 1: the same CAV frame under clear weather and fog; LiDAR degrades, radar is untouched.

    LiDAR points are coloured by intensity, radar points by their Doppler speed: ``compensated`` (default; needs
    ``hypes`` of a radar variant, read through the dataset) or ``uncompensated`` (the raw v_rel, only when asked
    for, and titled so). Both colour maps have their colour bar."""
    from opencood_radar.data.io.lidar import read_lidar_pcd

    if doppler not in DOPPLER_TITLES:
        raise ValueError(f"fig_lidar_radar_weather: doppler must be one of {sorted(DOPPLER_TITLES)}, got {doppler!r}")
    if doppler == "compensated" and hypes is None:
        raise ValueError("fig_lidar_radar_weather: compensated Doppler needs the hypes of a radar variant (hypes=)")
    plt = pyplot()
    scen, cav, ts = first_frame(clear_split)
    rel = os.path.relpath(os.path.join(scen, cav), clear_split)
    fig, axes = plt.subplots(2, 2, figsize=(11, 6.4), layout="constrained")
    li = sc = None
    for col, (name, split) in enumerate((("clear", clear_split), ("fog", fog_split))):
        cdir = os.path.join(split, rel)
        lid = read_lidar_pcd(os.path.join(cdir, f"{ts}.pcd"))
        ax = axes[0, col]
        li = ax.scatter(lid[:, 0], lid[:, 1], s=0.3, c=lid[:, 3], cmap="viridis", vmin=0, vmax=1, rasterized=True)
        _bev_axes(ax, bev_range, f"LiDAR, {name}: {len(lid)} points")
        xy, v = _radar_doppler(hypes, split, rel, ts, doppler)
        ax = axes[1, col]
        sc = ax.scatter(xy[:, 0], xy[:, 1], s=3, c=v, cmap="coolwarm", vmin=-15, vmax=15)
        _bev_axes(ax, bev_range, f"4D radar, {name}: {len(xy)} points")
    fig.colorbar(li, ax=axes[0, :].tolist(), shrink=0.8, label="LiDAR intensity (0..1)")
    fig.colorbar(sc, ax=axes[1, :].tolist(), shrink=0.8, label=DOPPLER_TITLES[doppler])
    fig.suptitle(f"LiDAR vs 4D radar under fog ({os.path.basename(scen)}, CAV {cav}, frame {ts}); radar colour: "
                 f"{'compensated' if doppler == 'compensated' else 'UNCOMPENSATED'} Doppler")
    return save_png(fig, path)


def fig_radar_history(hypes: dict, split_dir: str, path: str, history_frames: int = 3) -> str:
    """Fig. 3: radar history aggregation before / after the motion compensation of Eq. (2).

    Both panels come from the dataset's own ``radar_features`` (current scan + ``history_frames`` earlier
    scans moved into the current LiDAR frame), with ``radar.history_compensation`` off (left) and on (right).
    """
    from opencood_radar.eval.runner import build_eval_dataset

    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    rng = hypes.get("preprocess", {}).get("cav_lidar_range", [-40, -20, -4, 40, 20, 4])
    for ax, comp in zip(axes, (False, True)):
        h = copy.deepcopy(hypes)
        h.setdefault("radar", {})
        h["radar"]["history_frames"] = int(history_frames)
        h["radar"]["history_compensation"] = comp
        ds = build_eval_dataset(h, split_dir)
        s = ds.scenarios[0]
        ti = min(len(s.timestamps) - 1, history_frames + 1)
        f = ds.radar_features(s, s.cavs[0], ti)
        if f is None:
            f = np.zeros((0, radar_columns().dim), np.float32)
        sc = ax.scatter(f[:, 0], f[:, 1], s=4, c=f[:, radar_columns()["dt"]], cmap="plasma", vmin=0, vmax=history_frames * ds.frame_dt)
        _bev_axes(ax, rng, ("with" if comp else "without") + f" Doppler compensation (Eq. 2): {len(f)} points")
    fig.colorbar(sc, ax=axes.tolist(), shrink=0.85, label="time lag (s)")
    fig.suptitle(f"Radar history aggregation, {history_frames} earlier scans (colour: time lag)")
    return save_png(fig, path)


def fig_doppler_attention(model, hypes: dict, split_dir: str, path: str, device="cpu") -> str:
    """Fig. 5: radar points (compensated v_r), the Doppler mask, the mask-guided spatial attention map A of
    Eq. (7) of every ``MaskSpatialAttention`` module (captured by a forward hook, first map of the batch),
    the confidence max over anchors of sigmoid(psm), and any output key with 'att' or 'mask' in its name."""
    import torch

    from opencood_radar.eval.runner import build_eval_dataset
    from opencood_radar.training import make_loader, to_device

    plt = pyplot()
    ds = build_eval_dataset(hypes, split_dir)
    loader = make_loader(ds, 1, train=False, collate="test")
    batch = to_device(next(iter(loader)), torch.device(device))
    model.eval()
    captured = {}

    def hook(name):
        def fn(module, inputs, output):  # the spatial attention map A of Eq. (7), recomputed from the inputs
            captured[name] = module.attention(*inputs)[0, 0]
        return fn

    handles = [m.register_forward_hook(hook(f"attention A (Eq. 7): {n}")) for n, m in model.named_modules()
               if type(m).__name__ == "MaskSpatialAttention" and callable(getattr(m, "attention", None))]
    try:
        with torch.no_grad():
            out = model(batch["ego"])
    finally:
        for h in handles:
            h.remove()
    panels = []
    rad = batch["ego"].get("processed_radar")
    if rad is not None:
        vf, vn, vc = rad["voxel_features"], rad["voxel_num_points"], rad["voxel_coords"]
        ego = vc[:, 0] == 0
        pts = vf[ego].reshape(-1, vf.shape[-1])
        valid = torch.arange(vf.shape[1], device=vf.device)[None, :] < vn[ego][:, None]
        pts = pts[valid.reshape(-1)].cpu().numpy()
        panels.append(("radar points (colour: v_r, m/s)", pts))
    maps = {}
    if "doppler_mask" in out:
        maps["Doppler mask M~"] = out["doppler_mask"][0, 0]
    if "psm" in out:
        maps["confidence max_a sigmoid(psm)"] = torch.sigmoid(out["psm"][0]).max(0).values
    maps.update(captured)
    for k, v in out.items():
        if k not in ("doppler_mask", "psm") and torch.is_tensor(v) and v.dim() >= 3 and ("att" in k or "mask" in k):
            maps[k] = v[0].float().mean(0) if v.dim() == 4 else v[0]
    n = len(panels) + len(maps)
    fig, axes = plt.subplots(1, max(n, 1), figsize=(5 * max(n, 1), 3.6), squeeze=False)
    axes = axes[0]
    rng = hypes.get("preprocess", {}).get("cav_lidar_range", [-40, -20, -4, 40, 20, 4])
    i = 0
    for title, pts in panels:
        iv = radar_columns()["v_r"]
        sc = axes[i].scatter(pts[:, 0], pts[:, 1], s=4, c=pts[:, iv] if pts.shape[1] > iv else None, cmap="coolwarm",
                             vmin=-15, vmax=15)
        _bev_axes(axes[i], rng, title)
        fig.colorbar(sc, ax=axes[i], shrink=0.8)
        i += 1
    for title, m in maps.items():
        im = axes[i].imshow(m.detach().cpu().numpy(), origin="lower", extent=(rng[0], rng[3], rng[1], rng[4]),
                            cmap="magma", aspect="equal")
        axes[i].set_title(title, fontsize=9)
        fig.colorbar(im, ax=axes[i], shrink=0.8)
        i += 1
    fig.suptitle(f"{hypes.get('name', 'model')}: Doppler mask and attention ({os.path.basename(split_dir)})")
    return save_png(fig, path)


def fig_robustness(pose: Dict[str, Dict[float, float]], latency: Dict[str, Dict[float, float]], path: str,
                   labels: Optional[Dict[str, str]] = None, title: str = "") -> str:
    """Fig. 6: AP@0.5 (%) vs pose error (deg / m, left) and vs communication delay (ms, right), a line per model.

    ``pose[variant] = {error: ap_50}``, ``latency[variant] = {ms: ap_50}`` (AP as fractions).
    """
    plt = pyplot()
    labels = labels or {}
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for ax, data, xl in ((axes[0], pose, "pose / localisation error (deg / m)"),
                         (axes[1], latency, "communication delay (ms)")):
        for v, curve in data.items():
            xs = sorted(curve)
            ax.plot(xs, [100.0 * curve[x] for x in xs], marker="o", label=labels.get(v, v))
        ax.set_xlabel(xl)
        ax.set_ylabel("AP@0.5 (%)")
        ax.grid(alpha=0.3)
        if data:
            ax.legend(fontsize=8)
    axes[0].set_title("pose error", fontsize=10)
    axes[1].set_title("latency", fontsize=10)
    fig.suptitle(title or "Robustness (fog + heavy rain)")
    return save_png(fig, path)


def fig_bars(table: Dict[str, Dict[str, float]], path: str, labels: Optional[Dict[str, str]] = None,
             ylabel: str = "AP@0.5 (%)", title: str = "") -> str:
    """Grouped bars: ``table[variant][condition] = AP`` (fractions) -> one group per condition."""
    plt = pyplot()
    labels = labels or {}
    variants = list(table)
    conds: Sequence[str] = []
    for v in variants:
        conds = list(dict.fromkeys(list(conds) + list(table[v])))
    fig, ax = plt.subplots(figsize=(max(5, 1.6 * len(conds)), 3.6))
    w = 0.8 / max(len(variants), 1)
    for i, v in enumerate(variants):
        ys = [100.0 * table[v].get(c, np.nan) for c in conds]
        ax.bar(np.arange(len(conds)) + i * w, ys, w, label=labels.get(v, v))
    ax.set_xticks(np.arange(len(conds)) + w * (len(variants) - 1) / 2)
    ax.set_xticklabels(conds)
    ax.set_ylabel(ylabel)
    ax.legend(fontsize=8)
    ax.set_title(title)
    return save_png(fig, path)


def paper_figures(rep, fig_dir, opv2v, wsets, runs, sweep, t3_res) -> List[str]:
    """The figures of a :class:`~opencood_radar.paper.reproduction.Reproduction` run (Fig. 1, 3, 5, 6 and
    the zero-shot bars) under ``fig_dir``; ``runs`` maps each variant to its first seed's run folder."""
    files = []
    fog = "fog" if "fog" in wsets else ("fog_rain" if "fog_rain" in wsets else None)
    radar_v = next((v for v in ("where2comm_lra", "bm2cp_rca", "where2comm_lr", "bm2cp_rc") if v in rep.hypes), None)
    rh = rep.hypes[radar_v] if radar_v else variant_hypes("where2comm_lra", rep.hypes_dir, rep.preset.geometry)
    rh = override_data_dirs(rh, opv2v)
    if "clear" in wsets and fog:
        files.append(fig_lidar_radar_weather(wsets["clear"], wsets[fog],
                                             os.path.join(fig_dir, "fig1_lidar_radar_fog.png"), hypes=rh))
    files.append(fig_radar_history(rh, os.path.join(opv2v, "test"), os.path.join(fig_dir, "fig3_radar_history.png"),
                                   history_frames=max(int(get_dotted(rh, "radar.history_frames", 3) or 3), 1)))
    if radar_v:
        hypes, model = rep.model(radar_v, runs[radar_v])
        files.append(fig_doppler_attention(model, hypes, wsets.get(fog, os.path.join(opv2v, "test")),
                                           os.path.join(fig_dir, "fig5_doppler_attention.png"), rep.device))
    if sweep:
        files.append(fig_robustness(sweep.get("pose", {}), sweep.get("latency", {}),
                                    os.path.join(fig_dir, "fig6_robustness.png"), VARIANT_LABELS,
                                    f"Robustness on the {SWEEP_SET} set ({rep.plan.preset} preset)"))
    bars = {v: {WEATHER_LABELS[w]: zero_c for w, zero_c in
                ((w, (t3_res.get(v, {}).get(w, {}) or {}).get("S")) for w in rep.plan.weathers) if zero_c is not None}
            for v in t3_res}
    if any(bars.values()):
        files.append(fig_bars(bars, os.path.join(fig_dir, "zero_shot_bars.png"), VARIANT_LABELS,
                              title="Zero-shot AP@0.5, sparse split"))
    return files
