"""Two DDP training steps under ``torchrun`` (the GPU check's multi-GPU part, :mod:`opencood_radar.bench.gpu_check`).

``torchrun --standalone --nproc_per_node=N -m opencood_radar.bench.gpu_ddp HYPES SPLIT MAX_CAV``: every rank
builds the variant on ``cuda:LOCAL_RANK`` (NCCL), takes its shard of the split through the trainer's loader,
runs two AMP steps; rank 0 prints one JSON line (losses, step times, world size).
"""
from __future__ import annotations

import json
import sys
import time


def main(argv=None) -> int:
    import torch

    from opencood_radar.bench.gpu_inputs import variant_hypes
    from opencood_radar.registry import build_dataset, create_loss, create_model
    from opencood_radar.training.data import make_loader
    from opencood_radar.training.ddp import destroy, dist_env, init_distributed, resolve_device, to_device
    from opencood_radar.training.epoch import forward_loss, optimizer_step
    from opencood_radar.training.optim import setup_optimizer

    hypes_path, split, max_cav = (argv or sys.argv[1:])[:3]
    _, _, local = dist_env()
    device = resolve_device("cuda", local)
    rank, world = init_distributed(device)
    h = variant_hypes(hypes_path, {"split": split, "reference": split}, max_cav=int(max_cav), fleet=False)
    ds = build_dataset(h, visualize=False, train=True)
    loader = make_loader(ds, batch_size=1, train=True, world=world, rank=rank)
    torch.manual_seed(0)
    model = torch.nn.parallel.DistributedDataParallel(create_model(h).to(device).train(), device_ids=[device.index],
                                                      find_unused_parameters=True)
    crit = create_loss(h)
    opt = setup_optimizer(h, model)
    scaler = torch.amp.GradScaler("cuda")
    losses, times = [], []
    it = iter(loader)
    for _ in range(2):
        t0 = time.perf_counter()
        batch = to_device(next(it), device)
        opt.zero_grad(set_to_none=True)
        loss = forward_loss(model, crit, batch, device, amp=True)
        optimizer_step(loss, opt, scaler)
        torch.cuda.synchronize(device)
        times.append(1000 * (time.perf_counter() - t0))
        losses.append(float(loss.detach()))
    if rank == 0:
        print(json.dumps({"world": world, "losses": losses, "step_ms": times}), flush=True)
    destroy(world)
    return 0


if __name__ == "__main__":
    sys.exit(main())
