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
DOPPLER_LABEL = "radar Doppler v_r (m/s, ego-compensated)"
DPI = 100
SCORE_FONT = 6.0
#: map layers: one plain colour each (none of them red or blue, so that a layer is never read as the radar's Doppler
#: colours), drawn with opacity growing with the value, each with its own colour bar and legend entry
LAYER_STYLES = {
    "doppler": ((0.95, 0.75, 0.0), "Doppler mask (ego): P(dynamic)"),
    "fused_doppler": ((0.0, 0.62, 0.62), "Doppler mask (fused map): P(dynamic)"),
    "confidence": ((0.55, 0.0, 0.75), "confidence: max sigmoid score"),
    "comm": ((0.55, 0.33, 0.08), "communication mask (collaborators)"),
}
LAYER_MAX_ALPHA = {"confidence": 0.5}  # a score map covers the whole grid: lighter, under the masks
MASK_ALPHA = 0.7
#: drawing order: the score map lowest, masks above it (each mask also outlined where P = 0.5)
LAYER_ORDER = ("confidence", "comm", "fused_doppler", "doppler")


@dataclass
class LayerMap:
    """A (H, W) map over the BEV extent ``[xmin, xmax, ymin, ymax]`` (metres, ego frame), drawn translucent in the
    colour of :data:`LAYER_STYLES` (``cmap`` is used only for a name that has no style)."""
    name: str
    values: np.ndarray
    extent: Tuple[float, float, float, float]
    cmap: str = "viridis"
    vmax: Optional[float] = None  # value drawn opaque; None: layer_vmax of the values (share_layer_scales sets it)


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


def _layer_names(views: Sequence[FrameView]) -> List[str]:
    return list(dict.fromkeys(layer.name for v in views for layer in v.layers))


def _figure(ncols: int, extent, width_in: float = 9.0, n_layers: int = 0):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    xmin, xmax, ymin, ymax = extent
    aspect = max(0.2, (ymax - ymin) / max(1e-6, xmax - xmin))
    fig = Figure(figsize=(width_in * ncols + 1.5, width_in * aspect + 2.2 + 0.7 * n_layers), dpi=DPI,
                 layout="constrained")  # room for the legend and one horizontal colour bar per layer
    FigureCanvasAgg(fig)
    axes = [fig.add_subplot(1, ncols, i + 1) for i in range(ncols)]
    return fig, axes


def layer_style(layer: LayerMap):
    """(rgb, label, cmap) of a layer: its plain colour, its legend / colour-bar label and a white-to-colour map."""
    from matplotlib.colors import LinearSegmentedColormap, to_rgb

    rgb, label = LAYER_STYLES.get(layer.name, (None, layer.name))
    if rgb is None:
        import matplotlib

        rgb = tuple(matplotlib.colormaps[layer.cmap](0.8)[:3])
    cmap = LinearSegmentedColormap.from_list(f"layer_{layer.name}", [(1.0, 1.0, 1.0), to_rgb(rgb)])
    return rgb, label, cmap


def layer_vmax(layer: LayerMap) -> float:
    """Value drawn fully opaque: 1 for masks (probabilities), the map's own maximum for ``confidence`` (a tiny
    model's scores may stay far below 1 and would be invisible on a 0..1 scale)."""
    if layer.vmax is not None:
        return float(layer.vmax)
    v = np.asarray(layer.values, np.float32)
    top = float(np.nanmax(v)) if v.size and np.isfinite(v).any() else 0.0
    if layer.name == "confidence":
        return top if top > 0 else 1.0
    return max(1.0, top)


def _draw_layer(ax, layer: LayerMap, z: float = 0.0) -> None:
    rgb, _, _ = layer_style(layer)
    v = np.nan_to_num(np.asarray(layer.values, np.float32))
    a = np.clip(v / layer_vmax(layer), 0.0, 1.0) * LAYER_MAX_ALPHA.get(layer.name, MASK_ALPHA)
    rgba = np.empty(v.shape + (4,), np.float32)
    rgba[..., :3] = rgb
    rgba[..., 3] = a
    ax.imshow(rgba, origin="lower", extent=layer.extent, zorder=z, interpolation="nearest", aspect="auto")
    if layer.name != "confidence" and v.ndim == 2 and min(v.shape) > 1 and v.min() < 0.5 < v.max():
        xmin, xmax, ymin, ymax = layer.extent
        xs = np.linspace(xmin, xmax, v.shape[1])
        ys = np.linspace(ymin, ymax, v.shape[0])
        ax.contour(xs, ys, v, levels=[0.5], colors=[rgb], linewidths=1.0, zorder=z + 0.5)


def share_layer_scales(views: Sequence[FrameView]) -> None:
    """One scale per layer name over ``views`` (panels side by side, frames of an animation), so that one colour
    bar per layer is true for every panel and frame."""
    tops: Dict[str, float] = {}
    for v in views:
        for layer in v.layers:
            layer.vmax = None
            tops[layer.name] = max(tops.get(layer.name, 0.0), layer_vmax(layer))
    for v in views:
        for layer in v.layers:
            layer.vmax = tops[layer.name]


def _px_per_m(ax, extent) -> float:
    """Pixels per metre of an equal-aspect BEV axes, from its current box (the final one once the layout is
    frozen; the subplot's default box, a close estimate, before)."""
    w_in, h_in = ax.figure.get_size_inches()
    pos = ax.get_position()
    xmin, xmax, ymin, ymax = extent
    return min(pos.width * w_in * DPI / max(1e-6, xmax - xmin), pos.height * h_in * DPI / max(1e-6, ymax - ymin))


def place_labels(boxes: Sequence[np.ndarray], scores: Sequence[float], extent, px_per_m: float,
                 font_pt: float = SCORE_FONT) -> Tuple[List[Tuple[float, float, str]], int]:
    """Score labels that do not overlap: the highest scores first, each tried above, below, right and left of its
    box; one that fits nowhere free is left out. Returns ``([(x, y, text)], number left out)`` (metres)."""
    xmin, xmax, ymin, ymax = extent
    h = font_pt * 1.25 * DPI / 72.0 / px_per_m
    placed: List[Tuple[float, float, float, float]] = []
    out, hidden = [], 0
    for k in np.argsort(-np.asarray(scores, np.float64), kind="stable"):
        c, text = np.asarray(boxes[k])[:4, :2], f"{float(scores[k]):.2f}"
        w = font_pt * 0.62 * len(text) * DPI / 72.0 / px_per_m
        (x0, y0), (x1, y1) = c.min(axis=0), c.max(axis=0)
        cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
        if not (xmin <= cx <= xmax and ymin <= cy <= ymax):
            continue
        gap = 0.3 * h
        for x, y in ((cx, y1 + gap + h / 2), (cx, y0 - gap - h / 2), (x1 + gap + w / 2, cy), (x0 - gap - w / 2, cy)):
            r = (x - w / 2, y - h / 2, x + w / 2, y + h / 2)
            inside = r[0] >= xmin and r[2] <= xmax and r[1] >= ymin and r[3] <= ymax
            if inside and not any(r[0] < q[2] and q[0] < r[2] and r[1] < q[3] and q[1] < r[3] for q in placed):
                placed.append(r)
                out.append((float(x), float(y), text))
                break
        else:
            hidden += 1
    return out, hidden


def draw_bev(ax, view: FrameView, point_size: float = 0.6, radar_size: float = 7.0, vr_limit: float = 10.0):
    """Draw ``view`` on a matplotlib Axes; returns the radar scatter (for a colour bar) or None. The keys (legend,
    colour bars) are figure-level: :func:`add_keys`."""
    from matplotlib.patches import Circle, Polygon

    xmin, xmax, ymin, ymax = view.extent
    order = {n: k for k, n in enumerate(LAYER_ORDER)}
    for k, layer in enumerate(sorted(view.layers, key=lambda m: order.get(m.name, -1))):
        _draw_layer(ax, layer, z=0.1 * k)
    if len(view.lidar):
        ax.scatter(view.lidar[:, 0], view.lidar[:, 1], s=point_size, c=[LIDAR_COLOUR], linewidths=0, zorder=1)
    sc = None
    if len(view.radar):
        sc = ax.scatter(view.radar[:, 0], view.radar[:, 1], s=radar_size, c=view.radar_vr, cmap=DOPPLER_CMAP,
                        vmin=-vr_limit, vmax=vr_limit, edgecolors="k", linewidths=0.2, zorder=3)
    for c in view.gt_corners:
        ax.add_patch(Polygon(c[:4, :2], closed=True, facecolor=GT_COLOUR + (0.35,), edgecolor=GT_COLOUR,
                             linewidth=1.2, zorder=4))
    for c in view.pred_corners:
        ax.add_patch(Polygon(c[:4, :2], closed=True, fill=False, edgecolor=PRED_COLOUR, linewidth=1.2, zorder=5))
    labels, hidden = place_labels(view.pred_corners, view.pred_scores, view.extent, _px_per_m(ax, view.extent))
    for x, y, text in labels:
        ax.text(x, y, text, color=PRED_COLOUR, fontsize=SCORE_FONT, ha="center", va="center", zorder=6,
                bbox=dict(facecolor="white", alpha=0.6, edgecolor="none", pad=0.3))
    for (x, y), cid in zip(view.cav_xy, view.cav_ids):
        ax.plot([x], [y], marker="^", color=CAV_COLOUR, markersize=8, zorder=7)
        ax.text(x + 1.0, y + 1.0, str(cid), color=CAV_COLOUR, fontsize=7, zorder=7)
        if view.comm_range:
            ax.add_patch(Circle((x, y), view.comm_range, fill=False, linestyle="--", edgecolor=CAV_COLOUR,
                                linewidth=0.6, alpha=0.6, zorder=2))
    note = view.note
    if hidden:
        note = (note + "\n" if note else "") + f"{hidden} score label(s) left out where they would overlap"
    if note:
        ax.text(0.01, 0.99, note, transform=ax.transAxes, va="top", ha="left", fontsize=8,
                bbox=dict(facecolor="white", alpha=0.8, edgecolor="none"), zorder=8)
    ax.set_xlim(xmin, xmax)
    ax.set_ylim(ymin, ymax)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m, ego)")
    ax.set_ylabel("y (m, ego)")
    n_pred = len(view.pred_corners)
    ax.set_title(f"{view.title}\nGT {len(view.gt_corners)} (green), predictions {n_pred} (red)", fontsize=9)
    return sc


def legend_handles(views: Sequence[FrameView]):
    """Legend entries for every symbol and layer present in ``views``."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    hs = []
    if any(len(v.lidar) for v in views):
        hs.append(Line2D([], [], ls="", marker="o", ms=3, color=LIDAR_COLOUR, label="LiDAR points"))
    if any(len(v.radar) for v in views):
        hs.append(Line2D([], [], ls="", marker="o", ms=5, mfc=(0.75, 0.75, 0.75), mec="k", mew=0.4,
                         label="radar points (colour: Doppler v_r, bar)"))
    hs.append(Patch(facecolor=GT_COLOUR + (0.35,), edgecolor=GT_COLOUR, label="ground-truth box"))
    hs.append(Patch(facecolor="none", edgecolor=PRED_COLOUR, label="prediction (label: its score)"))
    if any(len(v.cav_xy) for v in views):
        hs.append(Line2D([], [], ls="", marker="^", ms=8, color=CAV_COLOUR, label="CAV (number: its id)"))
        rng = next((v.comm_range for v in views if v.comm_range), None)
        if rng:
            hs.append(Line2D([], [], ls="--", lw=0.8, color=CAV_COLOUR, label=f"communication range ({rng:g} m)"))
    seen = {}
    for v in views:
        for layer in v.layers:
            seen.setdefault(layer.name, layer)
    for layer in seen.values():
        rgb, label, _ = layer_style(layer)
        hs.append(Patch(facecolor=rgb + (0.6,), edgecolor="none", label=f"layer: {label}"))
    return hs


def add_keys(fig, axes, views: Sequence[FrameView], vr_limit: float = 10.0) -> None:
    """The figure's keys: a legend of every symbol and layer below the panels, the Doppler colour bar whenever a
    view has radar points, and one colour bar per layer (0 .. the value drawn opaque). Drawn once per figure, so
    an animation keeps them on every frame."""
    import matplotlib
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize

    if any(len(v.radar) for v in views):
        sm = ScalarMappable(Normalize(-vr_limit, vr_limit), matplotlib.colormaps[DOPPLER_CMAP])
        fig.colorbar(sm, ax=axes, fraction=0.025, pad=0.01).set_label(DOPPLER_LABEL, fontsize=8)
    seen = {}
    for v in views:
        for layer in v.layers:
            seen.setdefault(layer.name, layer)
    for layer in seen.values():
        _, label, cmap = layer_style(layer)
        vmax = layer_vmax(layer)
        cb = fig.colorbar(ScalarMappable(Normalize(0.0, vmax), cmap), ax=axes, location="bottom", fraction=0.035,
                          pad=0.01, shrink=0.35, aspect=40)
        cb.set_label(label + (f" (0 .. its max {vmax:.2f})" if layer.name == "confidence" else ""), fontsize=8)
    hs = legend_handles(views)
    fig.legend(handles=hs, loc="outside lower center", ncol=min(len(hs), 4), fontsize=8, frameon=False)


def render_views(views: Sequence[FrameView], path: str, vr_limit: float = 10.0) -> Dict:
    """One PNG with the views side by side, with its keys (:func:`add_keys`); returns ``{path, size, gt_pixels}``
    where ``gt_pixels[i]`` are the pixel positions (x right, y down) of view i's GT box centres in the picture."""
    from opencood_radar.utils.atomic import atomic_path

    fig, axes = _figure(len(views), views[0].extent, n_layers=len(_layer_names(views)))
    share_layer_scales(views)
    for ax, v in zip(axes, views):
        draw_bev(ax, v, vr_limit=vr_limit)
    add_keys(fig, axes, views, vr_limit)
    fig.canvas.draw()
    fig.set_layout_engine("none")  # freeze the layout, then redraw the panels: score labels placed at the final scale
    for ax, v in zip(axes, views):
        ax.clear()
        draw_bev(ax, v, vr_limit=vr_limit)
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
    every = [v for views in frames for v in views]
    fig, axes = _figure(len(frames[0]), frames[0][0].extent, n_layers=len(_layer_names(every)))
    share_layer_scales(every)
    for ax, v in zip(axes, frames[0]):
        draw_bev(ax, v, vr_limit=vr_limit)
    add_keys(fig, axes, every, vr_limit)  # once: the keys stay on every frame of the animation
    fig.canvas.draw()
    fig.set_layout_engine("none")  # the same layout on every frame (the panels do not jump)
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
