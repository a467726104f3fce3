"""The reproduction's presets: how much data each run simulates, how long it trains, which sweeps it runs.

``tiny`` is a plumbing check, ``small`` and ``demo`` run on a CPU, ``paper`` and ``truckscenes`` need the real
datasets (``--data_dir``). :data:`WEATHERS` are the weather sets of Tables 3-5 (the ``split`` conditions of
:data:`opencood_radar.registry.CONDITIONS`).
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Dict, Optional, Tuple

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
    """Scenarios per density, frames per scenario and CAVs for one simulated split."""

    sparse: int
    dense: int
    frames: int
    cavs: int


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


def preset_hypes_dir(pre: Preset) -> str:
    """The absolute hypes folder of a preset (a relative one is looked up by :func:`resolve_hypes_path`)."""
    return pre.hypes_dir if os.path.isabs(pre.hypes_dir) else resolve_hypes_path(pre.hypes_dir)


# the tiny models see x +-32 m, y +-16 m (at most ~36 m): bands that split that range, the last one where a 30 m
# fog has removed nearly every LiDAR return
TINY_RANGES = (0.0, 10.0, 20.0, 40.0)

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
    # the paper's settings (real OPV2V-R / Adver-City-R, a GPU); not run on a CPU
    "paper": Preset("hypes_yaml/opv2v_r", None, None, None, (0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6),
                    (0.0, 100.0, 200.0, 300.0, 400.0, 500.0, 600.0), note="paper preset"),
    "truckscenes": Preset("hypes_yaml/truckscenes", None, None, None, (), ()),
}
