"""Counts the host synchronisations a forward pass would cause on a GPU, on the CPU.

On CUDA, ``Tensor.item()``, ``.tolist()``, ``bool(t)``, ``int(t)``, ``float(t)``, ``.cpu()`` / ``.numpy()`` and a
``torch.nonzero`` / boolean-mask gather ``t[mask]`` (the output size depends on the data) each wait for the device. On the
CPU nothing waits, so the calls are counted by wrapping those entry points for the duration of a block.
"""
from __future__ import annotations

import collections
import contextlib

import torch

_METHODS = ("item", "tolist", "__bool__", "__int__", "__float__", "cpu", "numpy", "nonzero")


@contextlib.contextmanager
def count_host_syncs():
    """``with count_host_syncs() as c: model(batch)`` -> ``c`` a Counter by entry point name."""
    counts: collections.Counter = collections.Counter()
    saved = {}
    for name in _METHODS:
        orig = getattr(torch.Tensor, name)
        saved[name] = orig

        def wrapper(self, *a, __orig=orig, __name=name, **k):
            counts[__name] += 1
            return __orig(self, *a, **k)

        setattr(torch.Tensor, name, wrapper)
    orig_getitem = torch.Tensor.__getitem__

    def _is_bool_index(idx):
        items = idx if isinstance(idx, tuple) else (idx,)
        return any(isinstance(i, torch.Tensor) and i.dtype == torch.bool for i in items)

    def getitem(self, idx):
        if _is_bool_index(idx):  # a boolean-mask gather: its size depends on the data
            counts["bool_mask_gather"] += 1
        return orig_getitem(self, idx)

    torch.Tensor.__getitem__ = getitem
    orig_nonzero = torch.nonzero

    def nonzero(*a, **k):
        counts["torch.nonzero"] += 1
        return orig_nonzero(*a, **k)

    torch.nonzero = nonzero
    try:
        yield counts
    finally:
        for name, orig in saved.items():
            setattr(torch.Tensor, name, orig)
        torch.nonzero = orig_nonzero
        torch.Tensor.__getitem__ = orig_getitem
