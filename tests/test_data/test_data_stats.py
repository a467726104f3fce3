"""``opencood-radar stats`` / :mod:`opencood_radar.data.stats` against a hand count on the same frames.

The hand count reads the files directly and takes the vehicles' boxes from the simulator's ground truth
(``build_scene(...).state(frame)``), not from the frame yaml the statistics read: two independent paths."""
from __future__ import annotations

import os

import numpy as np
import pytest
import yaml

from opencood_radar.data.io.pcd import write_pcd
from opencood_radar.data.stats import RANGE_BANDS, dataset_stats, find_splits, format_stats
from opencood_radar.sim import build_scene, generate
from opencood_radar.tools.cli import main as cli_main
from opencood_radar.utils.transforms import x_to_world

KW = dict(scenarios=1, frames=2, cavs=2, density="dense", seed=3, cameras=False, progress=False)
MARGIN = 0.5
FOV = 55.0


@pytest.fixture(scope="module")
def sim_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("stats_sim")
    generate(root, split="train", **KW)
    generate(root, split="test", radar_profile="realistic", **KW)
    return root


def _frames(split_dir):
    sdir = os.path.join(split_dir, "scene_0000")
    for cav in sorted(os.listdir(sdir)):
        cdir = os.path.join(sdir, cav)
        if not os.path.isdir(cdir):
            continue
        for f in sorted(os.listdir(cdir)):
            if f.endswith(".yaml"):
                ts = f[:-5]
                with open(os.path.join(cdir, f)) as fh:
                    yield cdir, ts, yaml.safe_load(fh)


def _hand_count(root, split):
    """radar0 statistics by hand: per frame points, ranges from the radar origin, vehicle returns."""
    sc = build_scene(KW["seed"], split, 0, KW["frames"], KW["cavs"], KW["density"])
    n, med, ranges, on, bands = [], [], [], 0, [[] for _ in RANGE_BANDS]
    for cdir, ts, meta in _frames(os.path.join(root, split)):
        pts = np.load(os.path.join(cdir, f"{ts}_radar0.npy"))[:, :3].astype(np.float64)
        ext = np.asarray(meta["radar0"]["extrinsic"])
        r = np.linalg.norm(pts - ext[:3, 3], axis=1)
        n.append(len(pts))
        med.append(np.median(r))
        ranges.append(r)
        Tl = x_to_world(meta["lidar_pose"])
        pw = pts @ Tl[:3, :3].T + Tl[:3, 3]
        ow = Tl[:3, :3] @ ext[:3, 3] + Tl[:3, 3]  # radar origin, world
        axis = Tl[:3, :3] @ ext[:3, 0]
        st = sc.state(int(ts) // 2)
        any_in = np.zeros(len(pts), bool)
        for vid in meta["vehicles"]:
            b = st.boxes[st.index_of(int(vid))]  # x, y, z_centre, half l, w, h, yaw (world truth)
            c, s = np.cos(b[6]), np.sin(b[6])
            dx, dy, dz = pw[:, 0] - b[0], pw[:, 1] - b[1], pw[:, 2] - b[2]
            inside = ((np.abs(c * dx + s * dy) <= b[3] + MARGIN) & (np.abs(-s * dx + c * dy) <= b[4] + MARGIN)
                      & (np.abs(dz) <= b[5] + MARGIN))
            any_in |= inside
            rel = b[:2] - ow[:2]
            az = np.degrees(np.arctan2(rel[1], rel[0]) - np.arctan2(axis[1], axis[0]))
            if abs((az + 180) % 360 - 180) > FOV:
                continue
            d = np.hypot(*rel)
            for j, (lo, hi) in enumerate(RANGE_BANDS):
                if lo <= d < hi:
                    bands[j].append(int(inside.sum()))
        on += int(any_in.sum())
    return n, med, np.concatenate(ranges), on, bands


@pytest.mark.parametrize("split", ["train", "test"])
def test_stats_match_a_hand_count(sim_root, split):
    st = dataset_stats(sim_root, fov_deg=FOV, box_margin=MARGIN)
    assert set(st["splits"]) == {"train", "test"}
    rec = st["splits"][split]
    assert rec["cav_frames"] == KW["frames"] * KW["cavs"]
    assert set(rec["sensors"]) == {f"radar{i}" for i in range(6)} | {"radar", "lidar"}
    r0 = rec["sensors"]["radar0"]
    n, med, ranges, on, bands = _hand_count(sim_root, split)
    assert r0["frames"] == len(n)
    assert r0["points_per_frame"] == {"mean": round(float(np.mean(n)), 2), "min": float(min(n)), "max": float(max(n))}
    assert r0["range_median"]["frames"]["min"] == pytest.approx(min(med), abs=0.01)
    assert r0["range_median"]["frames"]["max"] == pytest.approx(max(med), abs=0.01)
    assert r0["range_median"]["pooled"] == pytest.approx(np.median(ranges), abs=0.05)
    assert r0["range_p90"]["pooled"] == pytest.approx(np.percentile(ranges, 90), abs=0.1)
    assert r0["on_vehicles"]["pooled"] == pytest.approx(on / ranges.size, abs=1e-4)
    assert on > 0
    seen_any = 0
    for (lo, hi), hand in zip(RANGE_BANDS, bands):
        b = r0["bands"][f"{lo:g}-{hi:g}"]
        assert b["vehicles"] == len(hand)
        if hand:
            assert b["median_returns"] == pytest.approx(np.median(hand))
            assert b["unseen"] == pytest.approx(np.mean(np.asarray(hand) == 0), abs=1e-4)
            seen_any += int(np.max(hand) > 0)
    assert seen_any >= 1
    # all six radars together: the sum of the per-radar points
    tot = rec["sensors"]["radar"]["points_per_frame"]["mean"]
    assert tot == pytest.approx(sum(rec["sensors"][f"radar{i}"]["points_per_frame"]["mean"] for i in range(6)), abs=0.05)
    assert rec["sensors"]["lidar"]["points_per_frame"]["min"] > 10000


def test_profiles_differ_as_documented(sim_root):
    """carla (train) is denser than realistic (test) at the front radar and reaches farther."""
    st = dataset_stats(sim_root, lidar=False)
    c, r = st["splits"]["train"]["sensors"]["radar0"], st["splits"]["test"]["sensors"]["radar0"]
    assert c["points_per_frame"]["mean"] > 2.5 * r["points_per_frame"]["mean"]
    assert c["range_p90"]["pooled"] > r["range_p90"]["pooled"]


def test_split_detection_and_v2xr_pcd_layout(sim_root, tmp_path):
    assert list(find_splits(sim_root)) == ["test", "train"]
    one = find_splits(os.path.join(sim_root, "train"))
    assert list(one) == ["train"]
    # a V2X-R-like copy of one CAV: one <ts>_radar.pcd (x y z + a velocity) instead of the six npy files
    src = next(iter(_frames(os.path.join(sim_root, "train"))))
    cdir, ts, meta = src
    dst = tmp_path / "validate" / "scene_0000" / os.path.basename(cdir)
    dst.mkdir(parents=True)
    for f in os.listdir(cdir):
        if f.startswith(ts) and "_radar" not in f:
            (dst / f).write_bytes(open(os.path.join(cdir, f), "rb").read())
    pts = np.load(os.path.join(cdir, f"{ts}_radar0.npy"))
    write_pcd(str(dst / f"{ts}_radar.pcd"), [pts[:, 0], pts[:, 1], pts[:, 2], pts[:, 3]],
              ["x", "y", "z", "velocity"], [np.float32] * 4)
    st = dataset_stats(tmp_path, lidar=False)
    rec = st["splits"]["validate"]["sensors"]
    assert list(rec) == ["radar"] and rec["radar"]["points_per_frame"]["mean"] == len(pts)
    # the yaml's radar0 section places the single radar: ranges from its origin
    r = np.linalg.norm(pts[:, :3].astype(np.float64) - np.asarray(meta["radar0"]["extrinsic"])[:3, 3], axis=1)
    assert rec["radar"]["range_median"]["frames"]["min"] == pytest.approx(np.median(r), abs=0.01)
    # without any radar pose: at the LiDAR origin
    for f in ("radar0", "radar1", "radar2", "radar3", "radar4", "radar5"):
        meta.pop(f)
    (dst / f"{ts}.yaml").write_text(yaml.safe_dump(meta))
    st = dataset_stats(tmp_path, lidar=False)
    r = np.linalg.norm(pts[:, :3].astype(np.float64), axis=1)
    assert st["splits"]["validate"]["sensors"]["radar"]["range_median"]["frames"]["min"] == pytest.approx(
        np.median(r), abs=0.01)


def test_cli_prints_table_and_writes_yaml(sim_root, tmp_path, capsys):
    out = tmp_path / "stats.yaml"
    rc = cli_main(["stats", "--data_dir", str(sim_root), "--out", str(out), "--splits", "train", "--no_lidar",
                   "--sensors", "radar0", "radar"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "radar0" in text and "returns/vehicle 40-70 m" in text and "lidar" not in text.split("\n")[1]
    data = yaml.safe_load(out.read_text())
    assert set(data["splits"]) == {"train"} and data["settings"]["box_margin"] == 0.5
    assert "points per frame" in format_stats(data)
    assert cli_main(["stats", "--data_dir", str(tmp_path / "nowhere")]) == 2
