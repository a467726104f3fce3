"""Random ``batch['ego']`` dicts with the keys and shapes of docs/design.md, for model tests and benchmarks
that run without a dataset on disk (not data of any meaning: uniform pillars, Gaussian Doppler)."""
from __future__ import annotations

import math
from typing import Sequence

import torch

from opencood_radar.config.radar_schema import radar_columns


def _voxels(n_cav: int, grid, n_pillars: int, P: int, C: int, voxel, rng, g: torch.Generator, radar: bool):
    nx, ny, nz = grid
    feats, coords, nums = [], [], []
    for cav in range(n_cav):
        flat = torch.randperm(nx * ny * nz, generator=g)[:n_pillars]
        z, rem = flat // (nx * ny), flat % (nx * ny)
        y, x = rem // nx, rem % nx
        coords.append(torch.stack([torch.full_like(x, cav), z, y, x], 1))
        num = torch.randint(1, P + 1, (n_pillars,), generator=g)
        nums.append(num)
        f = torch.zeros(n_pillars, P, C)
        centre = torch.stack([(x + 0.5) * voxel[0] + rng[0], (y + 0.5) * voxel[1] + rng[1], (z + 0.5) * voxel[2] + rng[2]], 1)
        pts = centre[:, None, :] + (torch.rand(n_pillars, P, 3, generator=g) - 0.5) * torch.tensor(voxel[:3])
        f[..., :3] = pts
        if radar:
            rc = radar_columns()
            v = torch.randn(n_pillars, P, generator=g) * 5.0
            f[..., rc["v_rel"]] = v
            f[..., rc["v_r"]] = v + torch.randn(n_pillars, P, generator=g)
            f[..., rc["v_rx"]] = f[..., rc["v_r"]] * 0.7
            f[..., rc["v_ry"]] = f[..., rc["v_r"]] * 0.7
        else:
            f[..., 3] = torch.rand(n_pillars, P, generator=g)
        mask = torch.arange(P)[None, :] < num[:, None]
        feats.append(f * mask[..., None])
    return {"voxel_features": torch.cat(feats), "voxel_coords": torch.cat(coords).int(), "voxel_num_points": torch.cat(nums).int()}


def pose_matrix(x: float, y: float, yaw_deg: float) -> torch.Tensor:
    """4x4 planar rigid transform: rotation yaw (deg, CCW) then translation (x, y) metres."""
    c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    T = torch.eye(4)
    T[0, 0], T[0, 1], T[1, 0], T[1, 1] = c, -s, s, c
    T[0, 3], T[1, 3] = x, y
    return T


def make_batch(hypes: dict, record_len: Sequence[int] = (2,), n_pillars: int = 60, proj_first: bool = True,
               image_hw=None, seed: int = 0) -> dict:
    """A batch['ego']-like dict for ``hypes`` (reads modality, preprocess range/voxel/max points, camera
    cams/final_dim, train_params.max_cav): ``n_pillars`` LiDAR pillars (half as many radar pillars) per CAV,
    images (N, Ncam, 3, Hi, Wi) with 4 cameras yawed 0/90/180/270 deg at 1.7 m and ~5 % pixels of sparse depth;
    ``proj_first=False`` places collaborator j at (6 j, -2 j) m, yaw 15 j deg in the ego frame."""
    g = torch.Generator().manual_seed(seed)
    rng = [float(v) for v in hypes["preprocess"]["cav_lidar_range"]]
    voxel = [float(v) for v in hypes["preprocess"]["args"]["voxel_size"]]
    from opencood_radar.config import compute_grid_size
    grid = [int(v) for v in compute_grid_size(rng, voxel)]
    P = int(hypes["preprocess"]["args"]["max_points_per_voxel"])
    mod = hypes["modality"]
    N, B = int(sum(record_len)), len(record_len)
    L = int(hypes["train_params"]["max_cav"])
    batch = {"record_len": torch.tensor(list(record_len), dtype=torch.long)}
    if mod.get("lidar"):
        batch["processed_lidar"] = _voxels(N, grid, n_pillars, P, 4, voxel, rng, g, radar=False)
    if mod.get("radar"):
        batch["processed_radar"] = _voxels(N, grid, n_pillars // 2, P, radar_columns().dim, voxel, rng, g, radar=True)
    pw = torch.eye(4).repeat(B, L, L, 1, 1)
    if not proj_first:
        for b, n in enumerate(record_len):
            poses = [pose_matrix(0, 0, 0)] + [pose_matrix(6.0 * j, -2.0 * j, 15.0 * j) for j in range(1, n)]
            for i in range(n):
                for j in range(n):
                    pw[b, i, j] = torch.linalg.solve(poses[j], poses[i])  # i -> j
    batch["pairwise_t_matrix"] = pw
    if mod.get("camera"):
        Hi, Wi = image_hw or [int(v) for v in hypes["camera"]["final_dim"]]
        ncam = len(hypes["camera"]["cams"])
        K = torch.tensor([[Wi / 2.0, 0, Wi / 2.0], [0, Wi / 2.0, Hi / 2.0], [0, 0, 1.0]])
        body_from_opt = torch.tensor([[0.0, 0, 1], [-1, 0, 0], [0, -1, 0]])
        ext = []
        for c in range(ncam):
            E = pose_matrix(0, 0, 90.0 * c)
            E[:3, :3] = E[:3, :3] @ body_from_opt
            E[2, 3] = 1.7
            ext.append(E)
        depth = torch.rand(N, ncam, 1, Hi, Wi, generator=g) * 60.0
        depth[torch.rand(depth.shape, generator=g) > 0.05] = 0.0
        batch["image_inputs"] = {
            "imgs": torch.randn(N, ncam, 3, Hi, Wi, generator=g),
            "intrins": K.expand(N, ncam, 3, 3).clone(),
            "extrinsics": torch.stack(ext).expand(N, ncam, 4, 4).clone(),
            "depth_map": depth,
        }
    return batch
