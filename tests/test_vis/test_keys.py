"""The keys of the BEV pictures (fast, synthetic views): a legend entry for every symbol and layer, the Doppler
colour bar plus one per layer, on every GIF frame too; a low-valued confidence layer that still shows; score
labels that never overlap."""
from __future__ import annotations

import numpy as np
from PIL import Image, ImageSequence

from opencood_radar.vis import bev

EXTENT = (-32.0, 32.0, -16.0, 16.0)


def _box(x, y, l=4.0, w=2.0):
    c = np.array([[x - l / 2, y - w / 2, 0], [x + l / 2, y - w / 2, 0], [x + l / 2, y + w / 2, 0],
                  [x - l / 2, y + w / 2, 0]], np.float32)
    return np.concatenate([c, c], 0)


def _view(layers=(), n_pred=40, seed=0):
    rng = np.random.default_rng(seed)
    preds = np.stack([_box(*rng.uniform((-28, -12), (28, 12))) for _ in range(n_pred)]) if n_pred else \
        np.zeros((0, 8, 3), np.float32)
    return bev.FrameView(
        "synthetic", EXTENT, lidar=rng.uniform(-30, 30, (500, 3)).astype(np.float32),
        radar=rng.uniform(-30, 30, (80, 3)).astype(np.float32), radar_vr=rng.normal(0, 6, 80).astype(np.float32),
        gt_corners=np.stack([_box(10, 5), _box(-10, -5)]), pred_corners=preds,
        pred_scores=rng.uniform(0.2, 0.9, len(preds)).astype(np.float32),
        cav_xy=np.array([[0, 0], [12, 4]], np.float32), cav_ids=[101, 102], comm_range=70.0, layers=list(layers))


def _layers():
    yy, xx = np.mgrid[0:32, 0:64]
    mask = ((xx - 40) ** 2 + (yy - 20) ** 2 < 40).astype(np.float32)
    conf = (0.1 * np.exp(-((xx - 20) ** 2 + (yy - 10) ** 2) / 50.0)).astype(np.float32)  # max 0.1: a young model
    return [bev.LayerMap("doppler", mask, EXTENT), bev.LayerMap("confidence", conf, EXTENT)]


def test_legend_names_every_symbol_and_layer_and_each_map_has_a_colour_bar():
    v = _view(_layers())
    fig, axes = bev._figure(1, EXTENT, n_layers=2)
    bev.share_layer_scales([v])
    bev.draw_bev(axes[0], v)
    bev.add_keys(fig, axes, [v])
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    for want in ("LiDAR points", "radar points", "ground-truth box", "prediction", "CAV", "communication range",
                 "layer: Doppler mask (ego)", "layer: confidence"):
        assert any(want in lab for lab in labels), (want, labels)
    bars = [a for a in fig.axes if a not in axes]
    assert len(bars) == 3  # Doppler + one per layer
    names = " ".join(a.get_xlabel() + a.get_ylabel() for a in bars)
    assert "Doppler v_r" in names and "Doppler mask" in names and "max 0.10" in names, names
    # the Doppler mask's colour is none of the radar's Doppler colours (blue .. red)
    rgb = np.array(bev.LAYER_STYLES["doppler"][0])
    assert not (rgb[0] > 0.6 and rgb[1] < 0.3) and not (rgb[2] > 0.6 and rgb[0] < 0.3)


def test_score_labels_do_not_overlap():
    v = _view(n_pred=120)
    labels, hidden = bev.place_labels(v.pred_corners, v.pred_scores, EXTENT, px_per_m=12.0)
    assert labels and hidden > 0 and len(labels) + hidden == 120
    h = bev.SCORE_FONT * 1.25 * bev.DPI / 72.0 / 12.0
    w = bev.SCORE_FONT * 0.62 * 4 * bev.DPI / 72.0 / 12.0
    r = [(x - w / 2, y - h / 2, x + w / 2, y + h / 2) for x, y, _ in labels]
    for i in range(len(r)):
        for j in range(i):
            a, b = r[i], r[j]
            assert not (a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]), (labels[i], labels[j])
    # the highest score always gets its label
    assert f"{float(np.max(v.pred_scores)):.2f}" in [t for _, _, t in labels]


def _purple_pixels(img):
    px = np.asarray(img.convert("RGB"), dtype=int)
    r, g, b = px[..., 0], px[..., 1], px[..., 2]
    return int(((b > g + 40) & (r > g + 20)).sum())


def test_low_confidence_layer_is_visible(tmp_path):
    conf = _layers()[1]
    without = bev.render_views([_view(n_pred=0)], str(tmp_path / "a.png"))
    with_conf = bev.render_views([_view([conf], n_pred=0)], str(tmp_path / "b.png"))
    gain = _purple_pixels(Image.open(with_conf["path"])) - _purple_pixels(Image.open(without["path"]))
    assert gain > 2000, gain  # a max-0.1 map drawn on a 0..1 scale would add almost nothing


def _has_colour_bar(frame):
    px = np.asarray(frame.convert("RGB"), dtype=int)
    right = px[:, int(0.85 * px.shape[1]):]
    red = ((right[..., 0] > 150) & (right[..., 1] < 60) & (right[..., 2] < 80)).sum()
    blue = ((right[..., 2] > 150) & (right[..., 0] < 90) & (right[..., 1] < 110)).sum()
    return red > 50 and blue > 50


def test_every_gif_frame_keeps_the_colour_bar(tmp_path):
    frames = [[_view(_layers(), n_pred=5, seed=s)] for s in range(3)]
    res = bev.write_sequence(frames, str(tmp_path / "s.gif"))
    gif = [f.copy() for f in ImageSequence.Iterator(Image.open(res["path"]))]
    assert len(gif) == 3 and all(_has_colour_bar(f) for f in gif)
