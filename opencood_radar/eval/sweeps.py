"""Robustness sweeps of the paper's Fig. 6 (protocol of AttFuse w/MDD, on the fog + heavy-rain set):

- pose / localisation error: Gaussian noise with std ``e`` metres on x, y, z and ``e`` degrees on the angles
  of every non-ego CAV, ``e`` in 0 ... 0.6 (``wild_setting`` ``loc_err``, ``xyz_std``, ``ryp_std``);
- communication delay: a fixed ``async_overhead`` of 0 ... 600 ms for every non-ego CAV (``async_mode: sim``;
  delay // 100 ms frames at 10 Hz; the ego is never delayed).

Each point is one full evaluation (AP@0.5 of the combined split) with the dataset's ``wild_setting``
overridden; the noise seed stays the hypes' ``wild_setting.seed``, so curves are reproducible.
"""
from __future__ import annotations

from typing import Dict, Sequence

from opencood_radar.eval.overrides import latency_setting, pose_error_setting

POSE_ERRORS = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6)  # deg / m
LATENCIES_MS = (0.0, 100.0, 200.0, 300.0, 400.0, 500.0, 600.0)


def sweep_settings(kind: str, values: Sequence[float]) -> Dict[float, dict]:
    """``{value: wild_setting overrides}`` for ``kind`` ``pose`` or ``latency``."""
    if kind == "pose":
        return {float(v): pose_error_setting(float(v)) for v in values}
    if kind == "latency":
        return {float(v): latency_setting(float(v)) for v in values}
    raise ValueError(f"sweep kind: expected 'pose' or 'latency', got {kind!r}")

