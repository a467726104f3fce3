"""Robustness sweeps of the paper's Fig. 6 (protocol of AttFuse w/MDD, on the fog + heavy-rain set):

- pose / localisation error: Gaussian noise with std ``e`` metres on x, y, z and ``e`` degrees on the angles
  of every non-ego CAV, ``e`` in 0 ... 0.6 (``wild_setting`` ``loc_err``, ``xyz_std``, ``ryp_std``);
- communication delay: a fixed ``async_overhead`` of 0 ... 600 ms for every non-ego CAV (``async_mode: sim``;
  delay // 100 ms frames at 10 Hz; the ego is never delayed).

Each point is one full evaluation (AP@0.5 of the combined split) with the dataset's ``wild_setting``
overridden; the noise seed stays the hypes' ``wild_setting.seed``, so curves are reproducible.
"""
from __future__ import annotations

from typing import Callable, Dict, Optional, Sequence

from opencood_radar.eval import protocol

POSE_ERRORS = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6)  # deg / m
LATENCIES_MS = (0.0, 100.0, 200.0, 300.0, 400.0, 500.0, 600.0)


def sweep_settings(kind: str, values: Sequence[float]) -> Dict[float, dict]:
    """``{value: wild_setting overrides}`` for ``kind`` ``pose`` or ``latency``."""
    if kind == "pose":
        return {float(v): protocol.pose_error_setting(float(v)) for v in values}
    if kind == "latency":
        return {float(v): protocol.latency_setting(float(v)) for v in values}
    raise ValueError(f"sweep kind: expected 'pose' or 'latency', got {kind!r}")


def run_sweep(evaluate: Callable[[dict], dict], kind: str, values: Sequence[float],
              metric: str = "ap_50") -> Dict[float, float]:
    """``evaluate(wild_overrides) -> eval result`` (as :func:`protocol.evaluate_split` returns) per value;
    returns ``{value: splits['C'][metric]}``."""
    return {v: float(evaluate(w)["splits"]["C"][metric]) for v, w in sweep_settings(kind, values).items()}


def sweep_model(model, hypes: dict, split_dir: str, kind: str, values: Sequence[float], device="cpu",
                progress: bool = False, max_frames: Optional[int] = None) -> Dict[float, float]:
    """AP@0.5 of ``model`` on ``split_dir`` for each sweep value."""
    def ev(wild):
        return protocol.evaluate_split(model, protocol.apply_wild(hypes, wild), split_dir, device,
                                       progress=progress, max_frames=max_frames)

    return run_sweep(ev, kind, values)
