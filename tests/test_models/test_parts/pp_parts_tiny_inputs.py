"""Tiny hand-made voxel tensors for the part tests."""
import torch

RANGE = [-3.2, -3.2, -3.0, 3.2, 3.2, 1.0]
VOXEL = [0.4, 0.4, 4.0]
GRID = (16, 16, 1)  # nx, ny, nz


def make_voxels(M=6, P=5, C=4, batch_size=2, seed=0, grid=GRID, voxel=VOXEL, rng=RANGE):
    """Random voxels with unique coords [b, z, y, x]; points lie inside their pillar; padding zero."""
    g = torch.Generator().manual_seed(seed)
    nx, ny, nz = grid
    cells = torch.randperm(batch_size * nz * ny * nx, generator=g)[:M]
    b = cells // (nz * ny * nx)
    rem = cells % (nz * ny * nx)
    z, y, x = rem // (ny * nx), (rem % (ny * nx)) // nx, rem % nx
    coords = torch.stack([b, z, y, x], dim=1).long()
    num = torch.randint(1, P + 1, (M,), generator=g)
    num[0] = P  # one full pillar
    feats = torch.randn(M, P, C, generator=g)
    lo = torch.tensor(rng[:3]) + torch.stack([x, y, z], 1).float() * torch.tensor(voxel)
    feats[..., :3] = lo.unsqueeze(1) + torch.rand(M, P, 3, generator=g) * torch.tensor(voxel)
    for m in range(M):
        feats[m, num[m]:] = 0.0
    return feats, num, coords
