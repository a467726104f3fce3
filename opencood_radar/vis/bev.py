"""Bird's-eye-view pictures of one frame: LiDAR, radar coloured by compensated Doppler, GT and predicted boxes,
each CAV's position and communication range, and optional map layers (Doppler mask, confidence, communication).

Headless: the figures are drawn with matplotlib's Agg canvas directly (``matplotlib.figure.Figure``), never
through ``pyplot``, so no display, no GUI backend and no global state are involved. Sequences are written as
animated GIFs with matplotlib's ``PillowWriter`` (Pillow is a dependency already); MP4 needs ffmpeg on the PATH
(matplotlib's ``FFMpegWriter``) and is refused with a clear message when it is missing.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

GT_COLOUR = (0.0, 0.6, 0.0)
PRED_COLOUR = (0.85, 0.0, 0.0)
LIDAR_COLOUR = (0.45, 0.45, 0.45)
CAV_COLOUR = (0.1, 0.2, 0.9)
DOPPLER_CMAP = "coolwarm"
DPI = 100


@dataclass
class LayerMap:
    """A (H, W) map over the BEV extent ``[xmin, xmax, ymin, ymax]`` (metres, ego frame), drawn translucent."""
    name: str
    values: np.ndarray
    extent: Tuple[float, float, float, float]
    cmap: str = "viridis"


@dataclass
class FrameView:
    """Everything one BEV picture shows, in the ego frame (metres). Boxes are (N, 8, 3) corners."""
    title: str
    extent: Tuple[float, float, float, float]  # xmin, xmax, ymin, ymax
    lidar: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.float32))
    radar: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.float32))
    radar_vr: np.ndarray = field(default_factory=lambda: np.zeros((0,), np.float32))
    gt_corners: np.ndarray = field(default_factory=lambda: np.zeros((0, 8, 3), np.float32))
    pred_corners: np.ndarray = field(default_factory=lambda: np.zeros((0, 8, 3), np.float32))
    pred_scores: np.ndarray = field(default_factory=lambda: np.zeros((0,), np.float32))
    cav_xy: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.float32))
    cav_ids: Sequence = ()
    comm_range: Optional[float] = None
    layers: List[LayerMap] = field(default_factory=list)
    note: str = ""


def _figure(ncols: int, extent, width_in: float = 9.0):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    xmin, xmax, ymin, ymax = extent
    aspect = max(0.2, (ymax - ymin) / max(1e-6, xmax - xmin))
    fig = Figure(figsize=(width_in * ncols, width_in * aspect + 1.2), dpi=DPI)
    FigureCanvasAgg(fig)
    axes = [fig.add_subplot(1, ncols, i + 1) for i in range(ncols)]
    return fig, axes


def draw_bev(ax, view: FrameView, point_size: float = 0.6, radar_size: float = 7.0, vr_limit: float = 10.0):
    """Draw ``view`` on a matplotlib Axes; returns the radar scatter (for a colour bar) or None."""
    from matplotlib.patches import Circle, Polygon

    xmin, xmax, ymin, ymax = view.extent
    for layer in view.layers:
        v = np.asarray(layer.values, np.float32)
        ax.imshow(v, origin="lower", extent=layer.extent, cmap=layer.cmap, alpha=0.45, zorder=0,
                  interpolation="nearest", vmin=0.0, vmax=max(1.0, float(np.nanmax(v)) if v.size else 1.0))
    if len(view.lidar):
        ax.scatter(view.lidar[:, 0], view.lidar[:, 1], s=point_size, c=[LIDAR_COLOUR], linewidths=0, zorder=1)
    sc = None
    if len(view.radar):
        sc = ax.scatter(view.radar[:, 0], view.radar[:, 1], s=radar_size, c=view.radar_vr, cmap=DOPPLER_CMAP,
                        vmin=-vr_limit, vmax=vr_limit, edgecolors="k", linewidths=0.2, zorder=3)
    for c in view.gt_corners:
        ax.add_patch(Polygon(c[:4, :2], closed=True, facecolor=GT_COLOUR + (0.35,), edgecolor=GT_COLOUR,
                             linewidth=1.2, zorder=4))
    for c, s in zip(view.pred_corners, view.pred_scores):
        ax.add_patch(Polygon(c[:4, :2], closed=True, fill=False, edgecolor=PRED_COLOUR, linewidth=1.2, zorder=5))
        cx, cy = c[:4, :2].mean(axis=0)
        if xmin <= cx <= xmax and ymin <= cy <= ymax:
            ax.text(cx, cy + 1.5, f"{float(s):.2f}", color=PRED_COLOUR, fontsize=6, ha="center", zorder=6)
    for (x, y), cid in zip(view.cav_xy, view.cav_ids):
        ax.plot([x], [y], marker="^", color=CAV_COLOUR, markersize=8, zorder=7)
        ax.text(x + 1.0, y + 1.0, str(cid), color=CAV_COLOUR, fontsize=7, zorder=7)
        if view.comm_range:
            ax.add_patch(Circle((x, y), view.comm_range, fill=False, linestyle="--", edgecolor=CAV_COLOUR,
                                linewidth=0.6, alpha=0.6, zorder=2))
    if view.note:
        ax.text(0.01, 0.99, view.note, transform=ax.transAxes, va="top", ha="left", fontsize=8,
                bbox=dict(facecolor="white", alpha=0.8, edgecolor="none"), zorder=8)
    ax.set_xlim(xmin, xmax)
    ax.set_ylim(ymin, ymax)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m, ego)")
    ax.set_ylabel("y (m, ego)")
    n_pred = len(view.pred_corners)
    ax.set_title(f"{view.title}\nGT {len(view.gt_corners)} (green), predictions {n_pred} (red)", fontsize=9)
    return sc


def render_views(views: Sequence[FrameView], path: str, vr_limit: float = 10.0) -> Dict:
    """One PNG with the views side by side; returns ``{path, size, gt_pixels}`` where ``gt_pixels[i]`` are the
    pixel positions (x right, y down) of view i's GT box centres in the saved picture."""
    from opencood_radar.utils.atomic import atomic_path

    fig, axes = _figure(len(views), views[0].extent)
    scatter = None
    for ax, v in zip(axes, views):
        scatter = draw_bev(ax, v, vr_limit=vr_limit) or scatter
    if scatter is not None:
        cb = fig.colorbar(scatter, ax=axes, fraction=0.025, pad=0.01)
        cb.set_label("radar: compensated Doppler v_r (m/s)")
    fig.canvas.draw()
    width, height = fig.canvas.get_width_height()
    gt_pixels = []
    for ax, v in zip(axes, views):
        pts = [c[:4, :2].mean(axis=0) for c in v.gt_corners]
        disp = ax.transData.transform(np.asarray(pts).reshape(-1, 2)) if pts else np.zeros((0, 2))
        gt_pixels.append([(float(x), float(height - y)) for x, y in disp])
    os.makedirs(os.path.dirname(os.path.abspath(path)) or ".", exist_ok=True)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=DPI)
    return {"path": path, "size": (width, height), "gt_pixels": gt_pixels}


def write_sequence(frames: Sequence[Sequence[FrameView]], path: str, fps: float = 2.0, vr_limit: float = 10.0) -> Dict:
    """An animation over frames (each entry: the views of one frame, side by side): ``.gif`` with matplotlib's
    PillowWriter, ``.mp4`` with its FFMpegWriter (needs ffmpeg). Returns ``{path, frames}``."""
    from matplotlib import animation

    from opencood_radar.utils.atomic import atomic_path

    if not frames:
        raise ValueError(f"{path}: no frames to animate")
    ext = os.path.splitext(path)[1].lower()
    if ext == ".gif":
        writer = animation.PillowWriter(fps=fps)
    elif ext == ".mp4":
        if not animation.FFMpegWriter.isAvailable():
            raise RuntimeError(f"{path}: MP4 needs ffmpeg on the PATH (matplotlib's FFMpegWriter); write a .gif instead")
        writer = animation.FFMpegWriter(fps=fps)
    else:
        raise ValueError(f"{path}: expected a .gif or .mp4 file name")
    fig, axes = _figure(len(frames[0]), frames[0][0].extent)
    os.makedirs(os.path.dirname(os.path.abspath(path)) or ".", exist_ok=True)
    with atomic_path(path) as tmp:
        tmp_named = tmp + ext  # the writers pick the format from the file name
        with writer.saving(fig, tmp_named, DPI):
            for views in frames:
                for ax in axes:
                    ax.clear()
                for ax, v in zip(axes, views):
                    draw_bev(ax, v, vr_limit=vr_limit)
                writer.grab_frame()
        os.replace(tmp_named, tmp)
    return {"path": path, "frames": len(frames)}
