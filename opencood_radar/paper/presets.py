"""The reproduction's presets: how much data each run simulates, how long it trains, which sweeps it runs.

``tiny`` is a plumbing check, ``small`` and ``demo`` run on a CPU at the tiny geometry (x +-32 m), ``wide`` runs on a
CPU at x +-72 m (the tiny models on a wider grid: :data:`WIDE_GEOMETRY`), ``paper`` and ``truckscenes`` need
the real datasets (``--data_dir``). Every simulated split carries the simulator's ``radar_profile``
(:class:`SimSpec`; ``reproduce --radar_profile``, :func:`with_radar_profile`), so that the data steps' cache keys,
and through them every later step's, differ between profiles. :data:`WEATHERS` are the weather sets of Tables 3-5 (the ``split`` conditions of
:data:`opencood_radar.registry.CONDITIONS`).
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from dataclasses import field, replace
from typing import Any, Dict, Optional, Tuple

from opencood_radar.config.hypes_files import resolve_hypes_path
from opencood_radar.registry import CONDITIONS

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
# the weather sets: the fixed conditions of the one condition registry that name a weather copy of a dataset
WEATHERS = tuple(CONDITIONS.ordered("split"))  # clear, soft_rain, heavy_rain, fog, fog_rain
SWEEP_SET = "fog_rain"  # the paper's "combined fog and heavy rain" set


def has_fog(condition: str) -> bool:
    """True for a condition with a fog part (``fog``, ``fog_rain``): its weather set takes a preset's
    ``fog_visibility``."""
    return bool(CONDITIONS.get(condition).fog)


def default_fog_mor() -> float:
    """The MOR (m) of the weather converter's default fog (its default fog model and convention)."""
    from opencood_radar.weather.conditions import resolve

    return float(resolve("fog", None, None, None, None)["visibility"])


@dataclass
class SimSpec:
    """Scenarios per density, frames per scenario and CAVs for one simulated split, and the simulator's radar
    profile (``carla`` | ``realistic``, :data:`opencood_radar.sim.RADAR_PROFILES`)."""

    sparse: int
    dense: int
    frames: int
    cavs: int
    radar_profile: str = "carla"


@dataclass(frozen=True)
class Geometry:
    """A preset's detection geometry over its hypes folder's YAMLs: the range (x_min, y_min, z_min, x_max, y_max,
    z_max, m) and voxel size (m) replace the folder's in every key that holds a copy of them (the anchors, the
    model, the fusion, a camera grid; :func:`opencood_radar.paper.variants.apply_geometry`), then the dotted-key
    ``overrides`` are set (e.g. the voxel caps a wider grid needs)."""

    lidar_range: Tuple[float, ...]
    voxel_size: Tuple[float, ...]
    overrides: Dict[str, Any] = field(default_factory=dict)


@dataclass
class Preset:
    hypes_dir: str
    sim: Optional[Dict[str, SimSpec]]  # None: needs --data_dir
    adver: Optional[SimSpec]
    epochs: Optional[int]  # None: train_params.epoches of the YAML
    pose_errors: Tuple[float, ...]
    latencies_ms: Tuple[float, ...]
    image_size: Tuple[int, int] = (96, 64)
    max_eval_frames: Optional[int] = None
    note: str = ""
    # fog MOR (m) of the fog / fog_rain sets; None = the converter's default (moderate advection fog,
    # ~80 m MOR). A small-range preset needs a denser fog for the fog to reach into its detection range.
    fog_visibility: Optional[float] = None
    # edges (m) of the AP-by-range bands; None = 0 / 30 / 50 / 100 m (protocol.DEFAULT_RANGE_EDGES)
    range_edges: Optional[Tuple[float, ...]] = None
    # None: the hypes folder's own range and voxel size
    geometry: Optional[Geometry] = None


def with_radar_profile(pre: Preset, profile: str) -> Preset:
    """A copy of ``pre`` whose simulated splits (``sim`` and ``adver``) use the radar profile ``profile``; raises
    ValueError naming ``--radar_profile`` for an unknown one."""
    from opencood_radar.sim import RADAR_PROFILES

    if profile not in RADAR_PROFILES:
        raise ValueError(f"--radar_profile: expected one of {', '.join(sorted(RADAR_PROFILES))}, got {profile!r}")
    sim = None if pre.sim is None else {k: replace(v, radar_profile=profile) for k, v in pre.sim.items()}
    adver = None if pre.adver is None else replace(pre.adver, radar_profile=profile)
    return replace(pre, sim=sim, adver=adver)


def preset_hypes_dir(pre: Preset) -> str:
    """The absolute hypes folder of a preset (a relative one is looked up by :func:`resolve_hypes_path`)."""
    return pre.hypes_dir if os.path.isabs(pre.hypes_dir) else resolve_hypes_path(pre.hypes_dir)


# the tiny models see x +-32 m, y +-16 m (at most ~36 m): bands that split that range, the last one where a 30 m
# fog has removed nearly every LiDAR return
TINY_RANGES = (0.0, 10.0, 20.0, 40.0)
# the wide preset: the tiny YAMLs on x +-72 m, y +-24 m at the tiny 0.8 m voxels (180 x 60 cells, 3.4x the tiny
# grid's 80 x 40; the paper's x +-140 m at 0.4 m is 700 x 200), the tiny channels (16-64; the paper's 64-256). At
# 1.2 m voxels (120 x 40 cells) the tiny Where2comm-L did not learn in this recipe (AP@0.5 3.6 on the clear test
# split, 3 seeds, against 15.9 at 0.8 m, 3 seeds; docs/analysis/radar_only.md). Voxel caps: the tiny 4000 would drop
# pillars of the larger area (up to 21,600 voxels: 180 x 60 x 2 height slices)
WIDE_GEOMETRY = Geometry((-72.0, -24.0, -4.0, 72.0, 24.0, 4.0), (0.8, 0.8, 4.0),
                         {"preprocess.args.max_voxel_train": 16000, "preprocess.args.max_voxel_test": 16000})
# the radar range bands: 0-20 m (CARLA radar: ~45 returns per vehicle), 20-40 (~10), 40-76 m (2-3, where
# the range falloff of a radar model shows); 76 m = the corner of the wide grid
WIDE_RANGES = (0.0, 20.0, 40.0, 76.0)

PRESETS: Dict[str, Preset] = {
    # plumbing check (seconds to minutes): every file is produced, the numbers mean nothing
    "tiny": Preset("hypes_yaml/tiny",
                   {"train": SimSpec(1, 1, 3, 2), "validate": SimSpec(1, 0, 2, 2), "test": SimSpec(1, 1, 2, 2)},
                   SimSpec(1, 1, 2, 2), 1, (0.0, 0.6), (0.0, 300.0),
                   note="tiny preset: 1 epoch on 6 frames; a plumbing check, not a result", range_edges=TINY_RANGES),
    # what runs on a 2-core CPU in about 25-40 min (every variant, Table 4 baselines included). Recipe: compute
    # spent on more simulated scenarios, not more epochs (scripts/recipe_compare.py, docs/reproduce.md): 24
    # scenarios x 6 frames = 144 frames x 8 epochs (the 1,152 sample passes of the former 48 frames x 24 epochs);
    # 12 test scenarios so that the intervals rest on more than a handful of clusters; fog at 30 m as the demo
    "small": Preset("hypes_yaml/tiny",
                    {"train": SimSpec(12, 12, 6, 2), "validate": SimSpec(2, 2, 2, 2), "test": SimSpec(6, 6, 3, 2)},
                    SimSpec(6, 6, 3, 2), 8, (0.0, 0.3, 0.6), (0.0, 300.0, 600.0),
                    note="small preset: tiny CPU models, 8 epochs on 144 synthetic frames (24 scenarios)",
                    fog_visibility=30.0, range_edges=TINY_RANGES),
    # the demo's two models (where2comm_l / where2comm_lra). Recipe chosen by an equal-CPU comparison on a held-out
    # simulated set (never the test sets; scripts/recipe_compare.py, numbers in docs/reproduce.md): at equal sample
    # passes, 40 scenarios x 8 frames for 3 epochs beat 10 scenarios x 8 frames for 12 epochs by +15 AP@0.5 points
    # (clear) and +14 (fog), the small-data run overfitting (its validation loss was best at epoch 6 of 12). So the
    # demo trains on 40 scenarios x 8 frames = 320 frames for 8 epochs (2,560 sample passes per model, a little
    # fewer than the former 80 frames x 36 epochs, paying for the longer simulation), with the checkpoint chosen by
    # validation loss on 12 validate frames; 12 test scenarios x 3 frames.
    # fog_visibility: the fog set's MOR (m); at the tiny x +-32 m range the default fog keeps ~98 %
    # of the LiDAR returns, a 30 m fog (chosen from the LISA retention curve, docs/reproduce.md) drops nearly
    # all returns beyond ~20 m.
    "demo": Preset("hypes_yaml/tiny",
                   {"train": SimSpec(20, 20, 8, 2), "validate": SimSpec(3, 3, 2, 2), "test": SimSpec(6, 6, 3, 2)},
                   SimSpec(6, 6, 3, 2), 8, (0.0, 0.6), (0.0, 600.0),
                   note="demo preset: tiny CPU models, 8 epochs on 320 synthetic frames (40 scenarios)",
                   fog_visibility=30.0, range_edges=TINY_RANGES),
    # the radar's reach tested on a CPU: small's data and epochs, the tiny models on WIDE_GEOMETRY (x +-72 m). The
    # fog of 80 m MOR keeps 90 % of the LiDAR returns to 32 m and ~20 % at 32-45 m (docs/reproduce.md's retention
    # table): the near band stays LiDAR's, the 40-76 m band is left to the radar, as the paper's fog does at its
    # x +-140 m. Scenes: CAVs within 65 m of each other, traffic and buildings to +-130 m, so the grid is filled
    "wide": Preset("hypes_yaml/tiny",
                   {"train": SimSpec(12, 12, 6, 2), "validate": SimSpec(2, 2, 2, 2), "test": SimSpec(6, 6, 3, 2)},
                   SimSpec(6, 6, 3, 2), 8, (0.0, 0.3, 0.6), (0.0, 300.0, 600.0),
                   note="wide preset: tiny CPU models on x +-72 m, y +-24 m at 0.8 m voxels, 8 epochs on 144 "
                        "synthetic frames (24 scenarios)",
                   fog_visibility=80.0, range_edges=WIDE_RANGES, geometry=WIDE_GEOMETRY),
    # the paper's settings (real OPV2V-R / Adver-City-R, a GPU); not run on a CPU
    "paper": Preset("hypes_yaml/opv2v_r", None, None, None, (0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6),
                    (0.0, 100.0, 200.0, 300.0, 400.0, 500.0, 600.0), note="paper preset"),
    "truckscenes": Preset("hypes_yaml/truckscenes", None, None, None, (), ()),
}
