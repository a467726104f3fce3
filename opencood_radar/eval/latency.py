"""Model-only forward latency, as the paper reports it ("mean model-only forward pass latency").

The timer covers ``model(batch['ego'])`` only (no data loading, no post-processing, no NMS); on CUDA it
synchronises before and after so the asynchronous kernels are counted. The first ``warmup`` calls are
not counted (allocator / cuDNN autotuning).
"""
from __future__ import annotations

import time
from typing import List

import numpy as np
import torch


class ForwardTimer:
    """Accumulate forward times; ``with timer.measure(device): out = model(x)``."""

    def __init__(self, warmup: int = 2):
        self.warmup = int(warmup)
        self.calls = 0
        self.times_ms: List[float] = []
        self.all_ms: List[float] = []

    def measure(self, device) -> "_Span":
        return _Span(self, torch.device(device))

    def add(self, ms: float) -> None:
        self.calls += 1
        self.all_ms.append(float(ms))
        if self.calls > self.warmup:
            self.times_ms.append(float(ms))

    @property
    def mean_ms(self) -> float:
        """Mean latency in ms over the counted calls (all calls when fewer than warmup + 1 were made;
        NaN when none)."""
        if self.times_ms:
            return float(np.mean(self.times_ms))
        return float(np.mean(self.all_ms)) if self.all_ms else float("nan")


class _Span:
    def __init__(self, timer: ForwardTimer, device: torch.device):
        self.timer, self.device = timer, device

    def __enter__(self):
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)
        self.t0 = time.perf_counter()
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            if self.device.type == "cuda":
                torch.cuda.synchronize(self.device)
            self.timer.add((time.perf_counter() - self.t0) * 1000.0)
        return False

