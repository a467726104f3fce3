"""Numerical fingerprints of the shipped tiny models: what each computes at fixed weights on a fixed batch.

A fingerprint is a few float64 statistics (mean, mean |x|, RMS) of the outputs ``psm`` and ``rm`` of one eval
forward, with the weights drawn from ``torch.manual_seed(0)`` and the batch :func:`~.synthetic_batch.make_batch`
(seed 0, 2 + 1 CAVs (1 + 1 for a single-agent model), collaborators off the ego unless the hypes project first). They change when the model computes something else at the same
hypes, and stay within :data:`REL_TOL` across CPUs and BLAS builds (the float noise of one forward is ~1e-6).

Why: the reproduction's step cache keys a training by its hypes and the model's ``CODE_REVISION``
(:func:`opencood_radar.registry.model_code_revision`); a change of a model's numerics without a bump would let a
cached training of the old code stand for the new one. ``tests/test_models/test_model_fingerprints.py`` compares
every shipped tiny variant with the recorded fingerprints (``scripts/model_fingerprints.py`` rewrites them, with
each model's revision, after a deliberate change).
"""
from __future__ import annotations

from typing import Dict

import torch

#: relative tolerance of a fingerprint statistic (an absolute floor of ABS_TOL for values near 0)
REL_TOL = 1e-3
ABS_TOL = 1e-6
OUTPUTS = ("psm", "rm")


def model_fingerprint(hypes: dict) -> Dict[str, float]:
    """``{output.stat: value}`` of the model of ``hypes`` (module docstring); needs no data on disk."""
    from opencood_radar.registry import create_model
    from opencood_radar.testing.synthetic_batch import make_batch

    torch.manual_seed(0)
    model = create_model(hypes).eval()
    proj_first = bool(((hypes.get("fusion") or {}).get("args") or {}).get("proj_first", True))
    two = min(2, int(hypes["train_params"]["max_cav"]))  # single-agent models (max_cav 1): two samples of one CAV
    batch = make_batch(hypes, record_len=(two, 1), proj_first=proj_first, n_pillars=40, seed=0)
    if hypes.get("temporal"):  # Scope reads the ego's previous frames: copies of the current one here
        from opencood_radar.data.fusion.temporal_frames import repeat_current_as_history
        repeat_current_as_history(batch, hypes["temporal"]["frames"])
    with torch.no_grad():
        out = model(batch)
    fp = {}
    for k in OUTPUTS:
        x = out[k].double()
        fp[f"{k}.mean"] = float(x.mean())
        fp[f"{k}.mean_abs"] = float(x.abs().mean())
        fp[f"{k}.rms"] = float(x.pow(2).mean().sqrt())
    return fp


def fingerprint_differences(got: Dict[str, float], want: Dict[str, float]) -> Dict[str, tuple]:
    """``{stat: (got, want)}`` of the statistics outside the tolerance (or missing on one side)."""
    bad = {}
    for k in sorted(set(got) | set(want)):
        g, w = got.get(k), want.get(k)
        if g is None or w is None or abs(g - w) > max(REL_TOL * abs(w), ABS_TOL):
            bad[k] = (g, w)
    return bad
