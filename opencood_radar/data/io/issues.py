"""Counters of tolerated data problems and the NaN/Inf row filter every reader applies (docs/data.md,
"Error policy")."""
from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import Dict, Optional

import numpy as np


@dataclass
class DataIssues:
    """Counters of tolerated data problems (warned once per kind, counted always)."""

    counts: Dict[str, int] = field(default_factory=dict)
    _warned: set = field(default_factory=set)

    def add(self, kind: str, n: int = 1, message: Optional[str] = None) -> None:
        if n <= 0:
            return
        self.counts[kind] = self.counts.get(kind, 0) + int(n)
        if kind not in self._warned:
            self._warned.add(kind)
            warnings.warn(f"[opencood_radar.data] {message or kind} (further cases of {kind!r} are counted silently)",
                          stacklevel=3)

    def get(self, kind: str) -> int:
        return self.counts.get(kind, 0)



def drop_nonfinite(arr: np.ndarray, path: str, issues: Optional[DataIssues], kind: str) -> np.ndarray:
    """Drop rows with NaN/Inf, counting them under ``kind``."""
    if arr.shape[0] == 0:
        return arr
    fin = np.isfinite(arr)
    if fin.all():  # common case, one cheap reduction
        return arr
    good = fin[:, 0].copy()
    for j in range(1, fin.shape[1]):  # per column: much faster than fin.all(axis=1) on (N, 4)
        good &= fin[:, j]
    n_bad = int((~good).sum())
    if n_bad:
        if issues is not None:
            issues.add(kind, n_bad, f"{path}: dropped {n_bad} rows with NaN/Inf")
        arr = arr[good]
    return arr
