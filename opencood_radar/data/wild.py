"""Pose noise and communication latency, ``wild_setting`` semantics of OpenCOOD's ``opencood/data_utils/datasets/basedataset.py`` (docs/host.md).

Keys: ``seed, async, async_overhead (ms), async_mode (sim|real), loc_err, xyz_std (m), ryp_std (deg),
data_size (Mb), transmission_speed (Mbps), backbone_delay (ms)``.

- The ego is never delayed and never noised.
- ``async`` on: ``sim`` delay = async_overhead; ``real`` delay = uniform(0, async_overhead)
  + data_size / transmission_speed * 1000 + backbone_delay (ms); frames = delay // 100 (10 Hz).
  A delayed CAV's LiDAR, radar (and its history) and pose come from the earlier frame; GT from now.
- ``loc_err`` on: Gaussian noise N(0, xyz_std) on x, y, z and N(0, ryp_std) on yaw of non-ego poses.
- Seeded: every draw uses ``numpy.random.default_rng([seed, sample_index, cav_rank])``, so a sample's noise
  does not depend on the order in which samples are read.
"""
from __future__ import annotations

from typing import Optional

import numpy as np

from opencood_radar.errors import ConfigError

_KEYS = {"seed", "async", "async_overhead", "async_mode", "loc_err", "xyz_std", "ryp_std", "data_size",
         "transmission_speed", "backbone_delay"}


class WildSetting:
    """Parsed ``wild_setting`` section; ``None`` / missing section = no noise, no latency."""

    def __init__(self, params: Optional[dict] = None, frame_dt: float = 0.1):
        params = dict(params or {})
        bad = set(params) - _KEYS
        if bad:
            raise ValueError(f"wild_setting: unknown key(s) {sorted(bad)}; expected a subset of {sorted(_KEYS)}")
        for k in ("async", "loc_err"):  # bool("maybe") is True: refuse anything but a YAML boolean
            if k in params and not isinstance(params[k], bool):
                raise ConfigError(f"wild_setting.{k}: expected true or false, got {params[k]!r}")
        self.seed = int(params.get("seed", 20))
        self.async_on = bool(params.get("async", False))
        self.async_overhead = float(params.get("async_overhead", 100.0))
        self.async_mode = str(params.get("async_mode", "sim"))
        if self.async_mode not in ("sim", "real"):
            raise ValueError(f"wild_setting.async_mode: expected 'sim' or 'real', got {self.async_mode!r}")
        self.loc_err = bool(params.get("loc_err", False))
        self.xyz_std = float(params.get("xyz_std", 0.2))
        self.ryp_std = float(params.get("ryp_std", 0.2))
        self.data_size = float(params.get("data_size", 1.06))
        self.transmission_speed = float(params.get("transmission_speed", 27.0))
        self.backbone_delay = float(params.get("backbone_delay", 10.0))
        for k in ("async_overhead", "xyz_std", "ryp_std", "data_size", "backbone_delay"):
            if getattr(self, k) < 0:
                raise ValueError(f"wild_setting.{k}: expected >= 0, got {getattr(self, k)}")
        if self.transmission_speed <= 0:
            raise ValueError(f"wild_setting.transmission_speed: expected > 0, got {self.transmission_speed}")
        self.frame_ms = float(frame_dt) * 1000.0

    def rng(self, sample_index: int, cav_rank: int, stream: int) -> np.random.Generator:
        return np.random.default_rng([self.seed, int(sample_index), int(cav_rank), int(stream)])

    def delay_ms(self, sample_index: int, cav_rank: int, is_ego: bool) -> float:
        """Latency (ms) of one CAV's message; 0 for the ego or when ``async`` is off."""
        if is_ego or not self.async_on:
            return 0.0
        if self.async_mode == "sim":
            return self.async_overhead
        r = self.rng(sample_index, cav_rank, 0)
        return float(r.uniform(0.0, self.async_overhead) + self.data_size / self.transmission_speed * 1000.0
                     + self.backbone_delay)

    def delay_frames(self, sample_index: int, cav_rank: int, is_ego: bool) -> int:
        """``delay // 100 ms`` frames at 10 Hz (``frame_dt`` generalises the 100 ms)."""
        return int(self.delay_ms(sample_index, cav_rank, is_ego) // self.frame_ms)

    def noisy_pose(self, pose, sample_index: int, cav_rank: int, is_ego: bool) -> np.ndarray:
        """``[x, y, z, roll, yaw, pitch]`` with Gaussian noise on x, y, z and yaw (non-ego, ``loc_err``)."""
        pose = np.asarray(pose, np.float64).copy()
        if is_ego or not self.loc_err:
            return pose
        r = self.rng(sample_index, cav_rank, 1)
        pose[:3] += r.normal(0.0, self.xyz_std, 3)
        pose[4] += r.normal(0.0, self.ryp_std)
        return pose
