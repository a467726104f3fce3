"""Collate helpers: per-CAV voxel dicts -> one batch dict of torch tensors (design.md batch dict)."""
from __future__ import annotations

from typing import Dict, List

import numpy as np
import torch


def cat_for_loader(tensors: List[torch.Tensor]) -> torch.Tensor:
    """``torch.cat(tensors, 0)``; inside a DataLoader worker the result is made in shared memory at once (as torch's
    own ``default_collate`` does), so handing the batch to the training process copies nothing more (a sample's
    voxel tensors are tens of MB at the paper geometry)."""
    if torch.utils.data.get_worker_info() is None or not tensors:
        return torch.cat(tensors, 0)
    first = tensors[0]
    shape = (sum(t.shape[0] for t in tensors),) + tuple(first.shape[1:])
    numel = 1
    for d in shape:
        numel *= d
    out = first.new(first.untyped_storage()._new_shared(numel * first.element_size())).view(first.dtype)[:numel]
    return torch.cat(tensors, 0, out=out.view(shape))


def collate_voxels(voxel_list: List[Dict]) -> Dict[str, torch.Tensor]:
    """Concatenate per-CAV voxels; ``voxel_coords`` gets the CAV index (over the batch) prepended: (M, 4)
    ``[cav_idx, z, y, x]``. Accepts numpy or torch values. An optional per-point key ``voxel_dynamic``
    (M, P) bool (flag-encoded radar, docs/data.md) is concatenated too when every CAV has it."""
    feats, coords, nums, dyn = [], [], [], []
    for i, v in enumerate(voxel_list):
        f = torch.as_tensor(np.asarray(v["voxel_features"]) if not torch.is_tensor(v["voxel_features"]) else v["voxel_features"])
        c = torch.as_tensor(np.asarray(v["voxel_coords"]) if not torch.is_tensor(v["voxel_coords"]) else v["voxel_coords"])
        n = torch.as_tensor(np.asarray(v["voxel_num_points"]) if not torch.is_tensor(v["voxel_num_points"]) else v["voxel_num_points"])
        feats.append(f.float())
        coords.append(torch.cat([torch.full((c.shape[0], 1), i, dtype=torch.int32), c.to(torch.int32).reshape(-1, 3)], 1))
        nums.append(n.to(torch.int32).reshape(-1))
        if "voxel_dynamic" in v:
            d = v["voxel_dynamic"]
            dyn.append(torch.as_tensor(np.asarray(d) if not torch.is_tensor(d) else d).to(torch.bool))
    if not feats:
        raise ValueError("collate_voxels: empty list of CAV voxel dicts")
    out = {"voxel_features": cat_for_loader(feats), "voxel_coords": cat_for_loader(coords),
           "voxel_num_points": cat_for_loader(nums)}
    if dyn:
        if len(dyn) != len(feats):
            raise ValueError("collate_voxels: 'voxel_dynamic' given for some CAVs only; give it for all or none")
        out["voxel_dynamic"] = torch.cat(dyn, 0)
    return out
