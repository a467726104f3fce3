"""The prepared GPU check (``opencood-radar bench --gpu-check OUT``, ``scripts/gpu_check.sh``; docs/gpu.md).

One run writes ``OUT/gpu_check.json`` and ``OUT/gpu_check.md``:

* **latency**: forward of Where2comm-L / LR / LRA, BM2CP-LC / RC / RCA and AttFuse w/MDD at the paper grid
  (``opv2v_r`` hypes), batch 1, 5 CAVs, fp32 and AMP (fp16 autocast), medians of CUDA-synchronised wall times,
  next to the paper's figures (LRA 58 ms, AttFuse w/MDD 108 ms, on an RTX 4090), peak GPU memory and host
  synchronisations per forward (:mod:`opencood_radar.utils.sync_counter`);
* **train**: AMP training steps of Where2comm-LRA through a DataLoader with workers, the share of each step
  spent waiting for the loader, host syncs of one step, peak GPU memory;
* **equality**: the same weights on one fixed batch on the CPU and on the GPU (TF32 off), per family: sigmoid
  scores and decoded boxes against the tolerances in :data:`TOLERANCES`;
* **voxelize_on**: ``preprocess.args.voxelize_on`` ``dataset`` against ``device`` (latency, output difference);
* **ddp**: two ``torchrun`` DDP steps when more than one GPU is visible (else skipped, said so).

Without CUDA the same code runs on the CPU at the tiny grid with few steps ("cpu fallback"), AMP as bf16
autocast, the equality as CPU against CPU: it proves the path runs, it measures nothing about a GPU.
"""
from __future__ import annotations

import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from typing import Dict, List, Optional

from .gpu_report import FAMILIES, LATENCY_VARIANTS, PAPER_MS, TOLERANCES  # noqa: F401 (re-exported)

TRAIN_VARIANT = "where2comm_lra"


def _settings(cuda: bool) -> Dict:
    if cuda:
        return {"group": "opv2v_r", "cavs": 5, "repeats": 20, "warmup": 3, "train_steps": 50, "workers": 4,
                "density": "dense"}
    return {"group": "tiny", "cavs": 2, "repeats": 2, "warmup": 1, "train_steps": 3, "workers": 1, "threads": 1,
            "density": "sparse"}


def _sync(device) -> None:
    import torch

    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _autocast(device, on: bool):
    import torch

    dtype = torch.float16 if device.type == "cuda" else torch.bfloat16
    return torch.autocast(device_type=device.type, dtype=dtype, enabled=on)


def _median_ms(fn, device, repeats: int, warmup: int) -> float:
    for _ in range(warmup):
        fn()
    _sync(device)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        _sync(device)
        times.append(1000.0 * (time.perf_counter() - t0))
    return statistics.median(times)


def _peak_reset(device) -> None:
    import torch

    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)


def _peak_mb(device) -> Optional[float]:
    import torch

    return torch.cuda.max_memory_allocated(device) / 2 ** 20 if device.type == "cuda" else None


class _Inputs:
    """The simulated split and the variants' hypes and batches (built once, reused by every part)."""

    def __init__(self, root: str, cfg: Dict):
        from opencood_radar.bench.common import variant_files
        from opencood_radar.bench.gpu_inputs import simulate_inputs

        self.cfg = cfg
        self.files = {k.split("/", 1)[1]: v for k, v in variant_files([cfg["group"]]).items()}
        self.sim = simulate_inputs(root, cavs=cfg["cavs"], density=cfg["density"])
        self._cache: Dict = {}

    def hypes(self, variant: str, voxelize_on: Optional[str] = None, fleet: bool = False) -> dict:
        from opencood_radar.bench.gpu_inputs import variant_hypes

        return variant_hypes(self.files[variant], self.sim, max_cav=self.cfg["cavs"], fleet=fleet,
                             voxelize_on=voxelize_on)

    def batch(self, variant: str, voxelize_on: Optional[str] = None, fleet: bool = False) -> dict:
        from opencood_radar.bench.gpu_inputs import dataset_batch

        key = (variant, voxelize_on, fleet)
        if key not in self._cache:
            self._cache[key] = dataset_batch(self.hypes(variant, voxelize_on, fleet), train=False)[0]["ego"]
        return self._cache[key]


def _model(hypes: dict, device, seed: int = 0):
    import torch

    from opencood_radar.registry import create_model

    torch.manual_seed(seed)
    return create_model(hypes).to(device).eval()


def latency_rows(inp: _Inputs, device) -> List[Dict]:
    """fp32 and AMP forward medians, peak memory and host syncs per forward of :data:`LATENCY_VARIANTS`."""
    import torch

    from opencood_radar.training.ddp import to_device
    from opencood_radar.utils.sync_counter import count_host_syncs

    rows = []
    for variant in LATENCY_VARIANTS:
        row = {"variant": variant, "paper_ms": PAPER_MS.get(variant)}
        try:
            h = inp.hypes(variant)
            model = _model(h, device)
            ego = to_device(inp.batch(variant), device)
            row.update(cavs=int(sum(ego["record_len"])) if isinstance(ego["record_len"], list)
                       else int(ego["record_len"].sum()),
                       grid="x".join(str(int(v)) for v in model_grid(h)),
                       params=sum(p.numel() for p in model.parameters()))
            for name, amp in (("fp32_ms", False), ("amp_ms", True)):
                def fwd(model=model, ego=ego, amp=amp):
                    with torch.no_grad(), _autocast(device, amp):
                        return model(ego)
                _peak_reset(device)
                row[name] = _median_ms(fwd, device, inp.cfg["repeats"], inp.cfg["warmup"])
                row[f"peak_{name[:-3]}_mb"] = _peak_mb(device)
            with torch.no_grad(), count_host_syncs() as c:
                model(ego)
            row["host_syncs_per_forward"] = sum(c.values())
            del model
        except Exception as exc:  # one broken variant must not hide the others
            row["error"] = f"{type(exc).__name__}: {exc}"[:300]
        rows.append(row)
    return rows


def model_grid(hypes: dict):
    """(X, Y) cells of the BEV grid from the hypes' lidar range and voxel size."""
    pre = hypes["preprocess"]
    r, v = pre["cav_lidar_range"], pre["args"]["voxel_size"]
    return [round((r[3] - r[0]) / v[0]), round((r[4] - r[1]) / v[1])]


def train_check(inp: _Inputs, device) -> Dict:
    """AMP training steps of :data:`TRAIN_VARIANT` through a DataLoader with workers: the loader's wait share
    (wait / (wait + compute) over the steps after two warm-up steps), host syncs of one step, peak memory."""
    import torch

    from opencood_radar.registry import build_dataset, create_loss
    from opencood_radar.training.ddp import to_device
    from opencood_radar.training.epoch import forward_loss, optimizer_step
    from opencood_radar.training.optim import setup_optimizer
    from opencood_radar.utils.sync_counter import count_host_syncs

    h = inp.hypes(TRAIN_VARIANT)
    ds = build_dataset(h, visualize=False, train=True)
    bs = int(h["train_params"].get("batch_size", 2))
    steps, warm = inp.cfg["train_steps"], 2
    idx = [i % len(ds) for i in range((steps + warm) * bs)]
    loader = torch.utils.data.DataLoader(ds, batch_size=bs, sampler=idx, num_workers=inp.cfg["workers"],
                                         collate_fn=ds.collate_batch_train, drop_last=True,
                                         pin_memory=device.type == "cuda")
    model = _model(h, device).train()
    crit = create_loss(h)
    crit = crit.to(device) if isinstance(crit, torch.nn.Module) else crit
    opt = setup_optimizer(h, model)
    scaler = torch.amp.GradScaler("cuda") if device.type == "cuda" else None
    waits, totals, losses, syncs = [], [], [], None
    _peak_reset(device)
    it = iter(loader)
    for k in range(steps + warm):
        t0 = time.perf_counter()
        batch = next(it)
        t1 = time.perf_counter()
        batch = to_device(batch, device)
        opt.zero_grad(set_to_none=True)
        if k == warm:
            with count_host_syncs() as c:
                loss = forward_loss(model, crit, batch, device, amp=True)
                optimizer_step(loss, opt, scaler)
            syncs = sum(c.values())
        else:
            loss = forward_loss(model, crit, batch, device, amp=True)
            optimizer_step(loss, opt, scaler)
        _sync(device)
        t2 = time.perf_counter()
        losses.append(float(loss.detach()))
        if k >= warm:
            waits.append(t1 - t0)
            totals.append(t2 - t0)
    del it, loader
    return {"variant": TRAIN_VARIANT, "steps": len(totals), "batch_size": bs, "workers": inp.cfg["workers"],
            "amp": "fp16 + GradScaler" if scaler is not None else "bf16 autocast (CPU)",
            "median_step_ms": 1000 * statistics.median(totals), "median_wait_ms": 1000 * statistics.median(waits),
            "wait_share": sum(waits) / sum(totals), "host_syncs_per_step": syncs,
            "finite_losses": all(math.isfinite(x) for x in losses), "first_loss": losses[0], "last_loss": losses[-1],
            "peak_mb": _peak_mb(device)}


def _random_on_host():
    """A torch function mode under which ``randn_like`` / ``rand_like`` draw on the CPU (torch's seeded CPU
    generator) and move the draw to the input's device: a stochastic sampler (AttFuse w/MDD's diffusion) then
    sees the same noise on the CPU and on the GPU, whose generators differ."""
    import torch
    from torch.overrides import TorchFunctionMode

    class _Mode(TorchFunctionMode):
        def __torch_function__(self, func, types, args=(), kwargs=None):
            kwargs = dict(kwargs or {})
            if func in (torch.randn_like, torch.rand_like):
                x = args[0]
                kwargs.pop("device", None)
                return func(x.detach().cpu(), *args[1:], **kwargs).to(x.device)
            return func(*args, **kwargs)
    return _Mode()


def _scores_boxes(out: dict, hypes: dict):
    import torch

    from opencood_radar.registry import build_postprocessor

    pp = build_postprocessor(hypes["postprocess"], train=False)
    anchors = torch.as_tensor(pp.generate_anchor_box()).to(out["rm"].device)
    return torch.sigmoid(out["psm"].float()).cpu(), pp.delta_to_boxes3d(out["rm"].float(), anchors).cpu()


def equality_rows(inp: _Inputs, device) -> List[Dict]:
    """Per family, the same weights and batch on the CPU and on ``device`` (fp32, TF32 off). The batch comes from
    a mixed fleet (the ego without radar, a collaborator without LiDAR), so the availability masks are in it: a
    tensor made in ``forward`` without a device would land on the CPU and the device forward would raise."""
    import torch

    from opencood_radar.training.ddp import to_device

    cpu = torch.device("cpu")
    old = (torch.backends.cuda.matmul.allow_tf32, torch.backends.cudnn.allow_tf32)
    torch.backends.cuda.matmul.allow_tf32 = torch.backends.cudnn.allow_tf32 = False
    rows = []
    try:
        for family, variant in FAMILIES.items():
            row = {"family": family, "variant": variant, "compared": f"cpu vs {device.type}"}
            try:
                h = inp.hypes(variant, fleet=True)
                model = _model(h, cpu)
                ego = inp.batch(variant, fleet=True)
                with torch.no_grad(), _random_on_host():
                    torch.manual_seed(1)
                    s0, b0 = _scores_boxes(model(ego), h)
                    model = model.to(device)
                    torch.manual_seed(1)
                    s1, b1 = _scores_boxes(model(to_device(ego, device)), h)
                row["scores_max_abs"] = float((s0 - s1).abs().max())
                row["boxes_max_rel"] = float(((b0 - b1).abs() / (1 + b0.abs())).max())
                row["equal_within_tolerance"] = bool(row["scores_max_abs"] <= TOLERANCES["scores_abs"]
                                                     and row["boxes_max_rel"] <= TOLERANCES["boxes_rel"])
            except Exception as exc:
                row["error"] = f"{type(exc).__name__}: {exc}"[:300]
            rows.append(row)
    finally:
        torch.backends.cuda.matmul.allow_tf32, torch.backends.cudnn.allow_tf32 = old
    return rows


def voxelize_on_check(inp: _Inputs, device) -> Dict:
    """Where2comm-LRA with ``voxelize_on: dataset`` and ``device``: fp32 forward medians (the device route
    voxelises inside the forward) and the largest score difference between the two routes."""
    import torch

    from opencood_radar.training.ddp import to_device

    out, psm = {"variant": TRAIN_VARIANT}, {}
    for route in ("dataset", "device"):
        h = inp.hypes(TRAIN_VARIANT, voxelize_on=route)
        model = _model(h, device)
        ego = to_device(inp.batch(TRAIN_VARIANT, voxelize_on=route), device)

        def fwd(model=model, ego=ego):
            with torch.no_grad():
                return model(ego)
        out[f"{route}_fp32_ms"] = _median_ms(fwd, device, inp.cfg["repeats"], inp.cfg["warmup"])
        psm[route] = torch.sigmoid(fwd()["psm"].float()).cpu()
    out["scores_max_abs"] = float((psm["dataset"] - psm["device"]).abs().max())
    return out


def ddp_check(inp: _Inputs, device, timeout: float = 180.0) -> Dict:
    """Two DDP steps under ``torchrun`` on two GPUs (:mod:`opencood_radar.bench.gpu_ddp`); skipped below two."""
    import torch

    n = torch.cuda.device_count() if device.type == "cuda" else 0
    if n < 2:
        return {"ran": False, "reason": f"{n} GPU(s) visible: DDP needs two or more"}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2", "-m",
           "opencood_radar.bench.gpu_ddp", inp.files[TRAIN_VARIANT], inp.sim["split"], str(inp.cfg["cavs"])]
    try:
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return {"ran": True, "ok": False, "error": f"timed out after {timeout:.0f} s"}
    lines = [ln for ln in p.stdout.splitlines() if ln.startswith("{")]
    if p.returncode or not lines:
        return {"ran": True, "ok": False, "error": (p.stderr or p.stdout)[-600:]}
    return {"ran": True, "ok": True, **json.loads(lines[-1])}


PARTS = (("latency", latency_rows), ("train", train_check), ("equality", equality_rows),
         ("voxelize_on", voxelize_on_check), ("ddp", ddp_check))


def run_gpu_check(out_dir: str, device: Optional[str] = None, log=print, budget_s: float = 400.0) -> Dict:
    """Run every part, write ``gpu_check.json`` and ``gpu_check.md`` into ``out_dir``; returns the results.
    ``device``: 'cuda' or 'cpu' (default: CUDA when torch sees it, else the CPU fallback). A part that would
    start after ``budget_s`` seconds is skipped and says so (the GPU session's call has a hard limit)."""
    import torch

    from opencood_radar.bench.gpu_report import markdown
    from opencood_radar.utils.atomic import atomic_write_text

    cuda = torch.cuda.is_available() if device is None else device == "cuda"
    if cuda and not torch.cuda.is_available():
        raise RuntimeError("gpu check: device 'cuda' asked for, but torch sees no CUDA device")
    dev = torch.device("cuda" if cuda else "cpu")
    cfg = _settings(cuda)
    threads = torch.get_num_threads()
    if cfg.get("threads"):
        torch.set_num_threads(cfg["threads"])
    t_start = time.perf_counter()
    res: Dict = {"mode": "gpu" if cuda else "cpu fallback", "device": _describe(dev), "settings": cfg,
                 "tolerances": TOLERANCES, "torch": torch.__version__,
                 "started_utc": time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime())}
    log(f"gpu check: {res['mode']} on {res['device']}")
    try:
        with tempfile.TemporaryDirectory(prefix="gpu_check_") as tmp:
            inp = _Inputs(tmp, cfg)
            for name, fn in PARTS:
                t0 = time.perf_counter()
                if t0 - t_start > budget_s:  # the whole check must end in time: later parts say they were cut
                    res[name] = {"error": f"skipped: the check's time budget of {budget_s:.0f} s was spent"}
                    continue
                try:
                    res[name] = fn(inp, dev)
                except Exception as exc:  # one failing part must not hide the others
                    res[name] = {"error": f"{type(exc).__name__}: {exc}"[:400]}
                log(f"gpu check: {name} done in {time.perf_counter() - t0:.1f} s")
    finally:
        torch.set_num_threads(threads)
    res["seconds"] = time.perf_counter() - t_start
    os.makedirs(out_dir, exist_ok=True)
    atomic_write_text(os.path.join(out_dir, "gpu_check.json"), json.dumps(res, indent=2, default=str))
    md = markdown(res)
    atomic_write_text(os.path.join(out_dir, "gpu_check.md"), md)
    log(md)
    return res


def _describe(dev) -> str:
    import torch

    if dev.type == "cuda":
        return f"{torch.cuda.get_device_name(dev)} (x{torch.cuda.device_count()}, CUDA {torch.version.cuda})"
    return f"CPU ({os.cpu_count()} cores, {torch.get_num_threads()} torch threads)"
