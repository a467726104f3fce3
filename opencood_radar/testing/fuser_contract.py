"""Contract tests for plug-ins, usable from any package's test-suite.

:func:`check_fuser` checks that a fuser class keeps the fuser contract of docs/extending.md::

    from opencood_radar.testing import check_fuser
    def test_my_fuser():
        check_fuser(MyFuser, {"some_arg": 3})   # raises ContractError naming the broken invariant

Every check runs on small synthetic inputs on the CPU (a few milliseconds for a light fuser).
"""
from __future__ import annotations

from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple, Union

import torch

from opencood_radar.errors import ContractError

#: the invariants :func:`check_fuser` checks, in order, with what each means
FUSER_INVARIANTS: Dict[str, str] = {
    "construct": "cls(in_channels, **args) builds an nn.Module with an integer out_channels",
    "output_shape": "the output is a finite floating tensor (B, out_channels, H, W) in the input dtype",
    "lone_ego": "a sample with only its ego runs (and, with lone_ego_identity, returns the ego's features)",
    "masked_out_collaborator": "a collaborator that sent nothing (comm mask all zero) changes nothing",
    "collaborator_order": "reordering the collaborators (with their masks) does not change the output",
    "ego_first": "the output is the ego's: changing the ego's features (index 0 of a sample) changes it",
    "batch_independence": "each sample's output depends only on its own agents (record_len respected)",
    "differentiable": "gradients reach the input features and are finite",
}


def _inputs(x, lens, mask, doppler, modality, names, pw=None):
    from opencood_radar.models.fusion.fusers import FuserInputs

    B, L = len(lens), max(lens)
    if pw is None:
        pw = torch.eye(4).repeat(B, max(L, 1), max(L, 1), 1, 1)
    return FuserInputs(x, list(lens), mask, pw, doppler, modality, tuple(names), 0)


def _run(fuser, inp) -> torch.Tensor:
    out = fuser(inp)
    if isinstance(out, tuple):
        if len(out) != 2 or not isinstance(out[1], (dict, type(None))):
            raise ContractError("output_shape", f"a tuple output must be (fused, extras dict), got {type(out[1]).__name__}")
        out = out[0]
    if not isinstance(out, torch.Tensor):
        raise ContractError("output_shape", f"expected a tensor, got {type(out).__name__}")
    return out


def _close(a: torch.Tensor, b: torch.Tensor, atol: float) -> bool:
    return a.shape == b.shape and bool(torch.allclose(a, b, atol=atol, rtol=1e-4))


def check_fuser(cls: Union[type, str], cfg: Optional[dict] = None, *, channels: int = 8, hw: Tuple[int, int] = (6, 10),
                record_len: Sequence[int] = (3, 1, 2), seed: int = 0, atol: float = 1e-5) -> Dict[str, str]:
    """Check the fuser contract (docs/extending.md) for ``cls`` built as ``cls(channels, **cfg)``.

    ``cls`` may be a class or a registered name (``opencood_radar.registry.FUSERS``). The fuser runs in
    ``eval()`` mode on synthetic ego-aligned inputs: ``record_len`` agents per sample, random features zero at
    unsent cells, random {0, 1} send masks (ego rows ones), random Doppler masks, every modality present.
    Returns ``{invariant: "ok"}`` for every entry of :data:`FUSER_INVARIANTS`; the first broken one raises
    :class:`~opencood_radar.errors.ContractError` whose ``invariant`` attribute (and message) names it.
    """
    if isinstance(cls, str):
        from opencood_radar.registry import FUSERS

        cls = FUSERS.get_core_method(cls)
    cfg = dict(cfg or {})
    report: Dict[str, str] = {}
    try:
        fuser = cls(int(channels), **cfg)
    except Exception as e:  # noqa: BLE001 - reported as the broken invariant
        raise ContractError("construct", f"{getattr(cls, '__name__', cls)}({channels}, **{cfg}) failed: {e!r}") from e
    if not isinstance(fuser, torch.nn.Module) or not isinstance(getattr(fuser, "out_channels", None), int):
        raise ContractError("construct", f"{cls!r} must be an nn.Module with an integer attribute out_channels")
    report["construct"] = "ok"
    fuser.eval()

    g = torch.Generator().manual_seed(seed)
    lens: List[int] = [int(v) for v in record_len]
    if len(lens) < 2 or max(lens) < 3 or min(lens) != 1:
        raise ValueError("check_fuser: record_len needs >= 2 samples, one with >= 3 agents and one lone ego")
    N, (H, W), C = sum(lens), (int(hw[0]), int(hw[1])), int(channels)
    names = ("lidar", "radar")
    starts = [sum(lens[:b]) for b in range(len(lens))]
    mask = (torch.rand(N, 1, H, W, generator=g) > 0.4).float()
    mask[starts] = 1.0
    x = torch.randn(N, C, H, W, generator=g).abs() * mask  # the framework zeroes what was not sent
    doppler = torch.rand(N, 1, H, W, generator=g) * mask
    modality = torch.ones(N, len(names), dtype=torch.bool)

    def run(x_, lens_, mask_, dop_, mod_):
        return _run(fuser, _inputs(x_, lens_, mask_, dop_, mod_, names))

    with torch.no_grad():
        out = run(x, lens, mask, doppler, modality)
    B = len(lens)
    if out.shape != (B, fuser.out_channels, H, W) or not out.is_floating_point() or out.dtype != x.dtype:
        raise ContractError("output_shape", f"expected ({B}, {fuser.out_channels}, {H}, {W}) {x.dtype}, got "
                                            f"{tuple(out.shape)} {out.dtype}")
    if not torch.isfinite(out).all():
        raise ContractError("output_shape", "the output has NaN or inf values")
    report["output_shape"] = "ok"

    # a lone ego
    b1 = lens.index(1)
    s1 = starts[b1]
    sl = slice(s1, s1 + 1)
    with torch.no_grad():
        lone = run(x[sl], [1], mask[sl], doppler[sl], modality[sl])
    if lone.shape != (1, fuser.out_channels, H, W) or not torch.isfinite(lone).all():
        raise ContractError("lone_ego", f"a lone ego gave {tuple(lone.shape)} (finite: {bool(torch.isfinite(lone).all())})")
    if getattr(fuser, "lone_ego_identity", False) and not _close(lone[0], x[s1], atol):
        raise ContractError("lone_ego", "lone_ego_identity is declared but a lone ego's output differs from its features")
    report["lone_ego"] = "ok"

    # a collaborator that sent nothing
    extra_x = torch.zeros(1, C, H, W)
    with torch.no_grad():
        two = run(torch.cat([x[sl], extra_x]), [2], torch.cat([mask[sl], torch.zeros(1, 1, H, W)]),
                  torch.cat([doppler[sl], torch.zeros(1, 1, H, W)]), torch.cat([modality[sl], modality[sl]]))
    if not _close(two, lone, atol):
        d = float((two - lone).abs().max())
        raise ContractError("masked_out_collaborator",
                            f"adding a collaborator whose comm mask is all zero changed the ego's output (max |diff| {d:.3g})")
    report["masked_out_collaborator"] = "ok"

    # collaborator order
    bL = max(range(B), key=lambda b: lens[b])
    s, n = starts[bL], lens[bL]
    perm = list(range(N))
    perm[s + 1: s + n] = list(reversed(perm[s + 1: s + n]))
    p = torch.as_tensor(perm)
    with torch.no_grad():
        outp = run(x[p], lens, mask[p], doppler[p], modality[p])
    if not _close(outp, out, atol):
        raise ContractError("collaborator_order", "reordering a sample's collaborators changed its output "
                                                  f"(max |diff| {float((outp - out).abs().max()):.3g})")
    report["collaborator_order"] = "ok"

    # the ego is the query: changing it changes the output
    x2 = x.clone()
    x2[s] = x2[s] + 5.0
    with torch.no_grad():
        oute = run(x2, lens, mask, doppler, modality)
    if _close(oute[bL], out[bL], atol):
        raise ContractError("ego_first", "changing the ego's features (index 0 of the sample) did not change its output")
    report["ego_first"] = "ok"

    # batch independence
    for b in range(B):
        sb = slice(starts[b], starts[b] + lens[b])
        with torch.no_grad():
            alone = run(x[sb], [lens[b]], mask[sb], doppler[sb], modality[sb])
        if not _close(alone[0], out[b], atol):
            raise ContractError("batch_independence", f"sample {b} run alone differs from its row in the batch "
                                                      f"(max |diff| {float((alone[0] - out[b]).abs().max()):.3g})")
    report["batch_independence"] = "ok"

    # gradients
    xg = x.clone().requires_grad_(True)
    fuser.train()
    try:
        outg = run(xg, lens, mask, doppler, modality)
        if not outg.requires_grad:
            raise ContractError("differentiable", "the output does not depend differentiably on the input features")
        outg.float().sum().backward()
    finally:
        fuser.eval()
    if xg.grad is None or not torch.isfinite(xg.grad).all() or float(xg.grad[starts].abs().sum()) == 0.0:
        raise ContractError("differentiable", "no finite gradient reached the ego's input features")
    report["differentiable"] = "ok"
    return report


def time_fuser(cls: Union[type, str], cfg: Optional[dict] = None, *, channels: int = 64, hw: Tuple[int, int] = (100, 352),
               record_len: Sequence[int] = (3,), repeats: int = 5, threads: Optional[int] = 1, seed: int = 0) -> float:
    """Median forward time (ms) of one fuser call on synthetic ego-aligned inputs, in ``eval()`` and no_grad.

    Defaults: the paper grid's first Where2comm level (64 channels, 100 x 352 cells: 0.4 m voxels over
    80 x 140.8 m at stride 2), one sample of 3 agents, every cell sent, one CPU thread (restored after).
    """
    import time

    if isinstance(cls, str):
        from opencood_radar.registry import FUSERS

        cls = FUSERS.get_core_method(cls)
    fuser = cls(int(channels), **dict(cfg or {})).eval()
    g = torch.Generator().manual_seed(seed)
    lens = [int(v) for v in record_len]
    N, (H, W) = sum(lens), (int(hw[0]), int(hw[1]))
    x = torch.randn(N, int(channels), H, W, generator=g).abs()
    inp = _inputs(x, lens, torch.ones(N, 1, H, W), None, torch.ones(N, 2, dtype=torch.bool), ("lidar", "radar"))
    old = torch.get_num_threads()
    if threads:
        torch.set_num_threads(int(threads))
    try:
        with torch.no_grad():
            _run(fuser, inp)
            times = []
            for _ in range(int(repeats)):
                inp._cache.clear()
                t0 = time.perf_counter()
                _run(fuser, inp)
                times.append((time.perf_counter() - t0) * 1e3)
    finally:
        torch.set_num_threads(old)
    return sorted(times)[len(times) // 2]


__all__ = ["FUSER_INVARIANTS", "check_fuser", "time_fuser"]
