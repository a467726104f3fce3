"""Counts the host synchronisations a forward pass would cause on a GPU, on the CPU.

On CUDA, ``Tensor.item()``, ``.tolist()``, ``bool(t)``, ``int(t)``, ``float(t)``, ``.cpu()`` / ``.numpy()``,
``torch.nonzero`` and a boolean-mask gather ``t[mask]`` (the output size depends on the data) each wait for the
device. On the CPU nothing waits, so the calls are counted with a ``TorchFunctionMode`` (it sees every torch
function and Tensor method call without patching the Tensor class).
"""
from __future__ import annotations

import collections
import contextlib

import torch
from torch.overrides import TorchFunctionMode

_SYNCING = {"item", "tolist", "__bool__", "__int__", "__float__", "__index__", "cpu", "numpy", "nonzero",
            "masked_select", "unique", "argwhere"}


def _is_bool_index(idx) -> bool:
    items = idx if isinstance(idx, tuple) else (idx,)
    return any(isinstance(i, torch.Tensor) and i.dtype == torch.bool for i in items)


class _Counter(TorchFunctionMode):
    def __init__(self, counts):
        super().__init__()
        self.counts = counts

    def __torch_function__(self, func, types, args=(), kwargs=None):
        name = getattr(func, "__name__", "")
        if name in _SYNCING:
            self.counts[name] += 1
        elif name in ("__getitem__", "index_put_", "__setitem__") and len(args) > 1 and _is_bool_index(args[1]):
            self.counts[f"bool_mask_{'gather' if name == '__getitem__' else 'scatter'}"] += 1
        return func(*args, **(kwargs or {}))


@contextlib.contextmanager
def count_host_syncs():
    """``with count_host_syncs() as c: model(batch)`` -> ``c`` a Counter by entry point name."""
    counts: collections.Counter = collections.Counter()
    with _Counter(counts):
        yield counts
