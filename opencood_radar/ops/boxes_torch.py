"""Box geometry and rotated NMS in torch, on the device of the inputs (one transfer-free post-processing path).

Same conventions and results as the numpy functions of :mod:`opencood_radar.ops.boxes` (which remain the
reference and are used where inputs are numpy): corners of ``[x, y, z, h, w, l, yaw]`` (``hwl``) boxes, exact
rotated BEV IoU of convex quadrilaterals, OpenCOOD's greedy ``nms_rotated`` semantics. The geometry runs in
float64 whatever the input dtype (fp16 / bf16 outputs of an AMP model are decoded exactly as fp32 ones would be;
IoU thresholds compare the same numbers as the numpy path).

The greedy NMS has no per-box Python loop: with ``hit[i, j]`` = "box i (better) overlaps box j by more than the
threshold", greedy NMS keeps ``j`` iff no kept ``i < j`` hits it. That recursion over a DAG is solved by the
fixed-point iteration ``keep <- not any_i(hit[i, :] & keep[i])`` from ``keep = all``: after ``t`` rounds every box
whose suppression chain is shorter than ``t`` is final, and a round that changes nothing has reached the unique
solution. Typical detection outputs settle in a handful of rounds (each one boolean matrix-vector product); a
pathological chain longer than ``max_rounds`` finishes with the sequential pass (same result).
"""
from __future__ import annotations

from typing import Optional, Sequence, Tuple

import torch

_EPS = 1e-9
_NEXT4 = (1, 2, 3, 0)
LARGE_BOX_MAX_EXTENT = 6.0  # metres (OpenCOOD remove_large_pred_bbx)
ABNORMAL_Z_RANGE = (-3.0, 1.0)  # metres (OpenCOOD remove_bbx_abnormal_z)


def _dims(boxes: torch.Tensor, order: str):
    if order == "hwl":
        return boxes[:, 3], boxes[:, 4], boxes[:, 5]
    if order == "lwh":
        return boxes[:, 5], boxes[:, 4], boxes[:, 3]
    raise ValueError(f"box order: expected 'hwl' or 'lwh', got {order!r}")


def boxes_to_corners_3d(boxes: torch.Tensor, order: str = "hwl") -> torch.Tensor:
    """(N, 7) centre boxes -> (N, 8, 3) corners (float64, the input's device); bottom face first."""
    b = boxes.reshape(-1, 7).to(torch.float64)
    h, w, l = _dims(b, order)
    x_c = b.new_tensor([1, -1, -1, 1, 1, -1, -1, 1]) / 2.0
    y_c = b.new_tensor([1, 1, -1, -1, 1, 1, -1, -1]) / 2.0
    z_c = b.new_tensor([-1, -1, -1, -1, 1, 1, 1, 1]) / 2.0
    lx, ly, lz = l[:, None] * x_c, w[:, None] * y_c, h[:, None] * z_c
    c, s = torch.cos(b[:, 6])[:, None], torch.sin(b[:, 6])[:, None]
    return torch.stack([c * lx - s * ly + b[:, 0:1], s * lx + c * ly + b[:, 1:2], lz + b[:, 2:3]], dim=-1)


def project_corners(corners: torch.Tensor, T: torch.Tensor) -> torch.Tensor:
    """(N, 8, 3) corners through per-box (N, 4, 4) or one (4, 4) matrix -> (N, 8, 3)."""
    T = T.to(corners)
    if T.dim() == 2:
        return corners @ T[:3, :3].T + T[:3, 3]
    return torch.einsum("nij,nkj->nki", T[:, :3, :3], corners) + T[:, None, :3, 3]


def box_filter_mask(corners: torch.Tensor, z_range: Sequence[float] = ABNORMAL_Z_RANGE,
                    max_extent: float = LARGE_BOX_MAX_EXTENT) -> torch.Tensor:
    """OpenCOOD's two filters at once: x and y extents <= ``max_extent`` and every corner's z in ``z_range``."""
    xy = corners[:, :, :2]
    ext = xy.amax(dim=1) - xy.amin(dim=1)
    z = corners[:, :, 2]
    return (ext <= max_extent).all(dim=1) & (z.amin(dim=1) >= z_range[0]) & (z.amax(dim=1) <= z_range[1])


def corners_within_range(corners: torch.Tensor, limit_range: Sequence[float]) -> torch.Tensor:
    """All corners inside ``[xmin, ymin, (zmin), xmax, ymax, (zmax)]`` in x and y (bounds inclusive)."""
    r = [float(v) for v in limit_range]
    if len(r) not in (4, 6):
        raise ValueError(f"range: expected [xmin, ymin, xmax, ymax] or 6 values, got {r}")
    lo, hi = (r[:2], r[2:4]) if len(r) == 4 else (r[:2], r[3:5])
    xy = corners[:, :, :2]
    return ((xy[..., 0] >= lo[0]) & (xy[..., 0] <= hi[0]) & (xy[..., 1] >= lo[1]) & (xy[..., 1] <= hi[1])).all(dim=1)


def polygon_area(p: torch.Tensor) -> torch.Tensor:
    """(..., K, 2) ordered vertices -> (...,) unsigned shoelace area."""
    x, y = p[..., 0], p[..., 1]
    xn, yn = torch.roll(x, -1, dims=-1), torch.roll(y, -1, dims=-1)
    return 0.5 * torch.abs(torch.sum(x * yn - xn * y, dim=-1))


def _cross(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _points_in_convex(pts: torch.Tensor, poly: torch.Tensor) -> torch.Tensor:
    """(P, K, 2) points, (P, 4, 2) convex polygons (either orientation) -> (P, K) inside-or-on."""
    edges = poly[:, list(_NEXT4)] - poly
    rel = pts[:, :, None, :] - poly[:, None, :, :]
    cr = _cross(edges[:, None, :, :], rel)
    scale = 1e-9 * (1.0 + poly.abs().amax(dim=(1, 2)))[:, None, None] ** 2
    return (cr >= -scale).all(dim=2) | (cr <= scale).all(dim=2)


def bev_intersection_pairs(ca: torch.Tensor, cb: torch.Tensor) -> torch.Tensor:
    """Exact intersection areas of convex quadrilaterals pair by pair: (P, 4, 2) x (P, 4, 2) -> (P,) float64."""
    ca, cb = ca.to(torch.float64), cb.to(torch.float64)
    P = ca.shape[0]
    if P == 0:
        return ca.new_zeros(0)
    nxt = list(_NEXT4)
    a_in, b_in = _points_in_convex(ca, cb), _points_in_convex(cb, ca)
    p, r = ca[:, :, None, :], (ca[:, nxt] - ca)[:, :, None, :]
    q, s = cb[:, None, :, :], (cb[:, nxt] - cb)[:, None, :, :]
    denom = _cross(r, s)
    qp = q - p
    ok = denom.abs() > _EPS
    safe = torch.where(ok, denom, torch.ones_like(denom))
    t, u = _cross(qp, s) / safe, _cross(qp, r) / safe
    tol = 1e-9
    x_ok = ok & (t >= -tol) & (t <= 1 + tol) & (u >= -tol) & (u <= 1 + tol)
    x_pts = (p + t[..., None] * r).reshape(P, 16, 2)
    pts = torch.cat([ca, cb, x_pts], dim=1)
    valid = torch.cat([a_in, b_in, x_ok.reshape(P, 16)], dim=1)
    n = valid.sum(dim=1)
    cen = (pts * valid[..., None]).sum(dim=1) / n.clamp(min=1)[:, None]
    ang = torch.atan2(pts[..., 1] - cen[:, None, 1], pts[..., 0] - cen[:, None, 0])
    ang = torch.where(valid, ang, torch.full_like(ang, float("inf")))
    order = torch.argsort(ang, dim=1, stable=True)
    sp = torch.gather(pts, 1, order[..., None].expand(-1, -1, 2))
    sv = torch.gather(valid, 1, order)
    sp = torch.where(sv[..., None], sp, sp[:, :1, :])
    return torch.where(n >= 3, polygon_area(sp), torch.zeros_like(n, dtype=torch.float64))


def _bev(c: torch.Tensor) -> torch.Tensor:
    if c.dim() == 3 and c.shape[1:] == (8, 3):
        return c[:, :4, :2]
    if c.dim() == 3 and c.shape[1] == 4:
        return c[:, :, :2]
    raise ValueError(f"expected (N, 8, 3) or (N, 4, 2) corners, got shape {tuple(c.shape)}")


def _candidate_pairs(bev: torch.Tensor, group: Optional[torch.Tensor]) -> Tuple[torch.Tensor, torch.Tensor]:
    """Pairs (i < j) of the same group whose axis-aligned boxes overlap with positive area. ``group`` must be
    sorted (groups contiguous): only the diagonal blocks are compared (one block per group)."""
    lo, hi = bev.amin(dim=1), bev.amax(dim=1)
    k = bev.shape[0]
    if group is None or k == 0:
        bounds = [(0, k)]
    else:
        counts = torch.unique_consecutive(group, return_counts=True)[1].tolist()
        starts = [0]
        for c in counts:
            starts.append(starts[-1] + c)
        bounds = list(zip(starts[:-1], starts[1:]))
    ia_l, ib_l = [], []
    for s0, e0 in bounds:  # one block per sample (not per box)
        l, h = lo[s0:e0], hi[s0:e0]
        cand = ((l[:, None, 0] < h[None, :, 0]) & (h[:, None, 0] > l[None, :, 0])
                & (l[:, None, 1] < h[None, :, 1]) & (h[:, None, 1] > l[None, :, 1]))
        ia, ib = torch.nonzero(torch.triu(cand, diagonal=1), as_tuple=True)
        ia_l.append(ia + s0)
        ib_l.append(ib + s0)
    return torch.cat(ia_l), torch.cat(ib_l)


def overlap_hits(bev: torch.Tensor, thresh: float, group: Optional[torch.Tensor] = None
                 ) -> Tuple[torch.Tensor, torch.Tensor]:
    """Edges (i, j), i < j, of boxes (same ``group``; groups contiguous) with rotated BEV IoU > thresh; the exact
    intersection runs only on the pairs whose axis-aligned boxes overlap."""
    ia, ib = _candidate_pairs(bev, group)
    if ia.numel() == 0:
        return ia, ib
    area = polygon_area(bev.to(torch.float64))
    inter = bev_intersection_pairs(bev[ia], bev[ib])
    union = area[ia] + area[ib] - inter
    ok = inter > thresh * torch.where(union > 0, union, torch.full_like(union, float("inf")))
    return ia[ok], ib[ok]


def greedy_keep(k: int, ia: torch.Tensor, ib: torch.Tensor, max_rounds: int = 64) -> torch.Tensor:
    """Greedy NMS over score-sorted boxes 0..k-1 with suppression edges ``ia[e] -> ib[e]`` (ia < ib) -> (k,) bool
    keep mask, by the fixed-point iteration of the module docstring (one scatter over the edges per round)."""
    device = ia.device
    keep = torch.ones(k, dtype=torch.bool, device=device)
    if k == 0 or ia.numel() == 0:
        return keep
    for _ in range(max_rounds):
        new = torch.ones(k, dtype=torch.bool, device=device)
        new[ib[keep[ia]]] = False
        if torch.equal(new, keep):
            return keep
        keep = new
    # a suppression chain longer than max_rounds: finish sequentially (same unique result)
    o = torch.argsort(ia.cpu(), stable=True)
    a, b = ia.cpu()[o], ib.cpu()[o]
    start = torch.searchsorted(a, torch.arange(k + 1)).tolist()
    removed = torch.zeros(k, dtype=torch.bool)
    keep_l = torch.zeros(k, dtype=torch.bool)
    for i in range(k):
        if not removed[i]:
            keep_l[i] = True
            removed[b[start[i]:start[i + 1]]] = True
    return keep_l.to(device)


def rotated_nms(corners: torch.Tensor, scores: torch.Tensor, thresh: float, pre_max: Optional[int] = None,
                group: Optional[torch.Tensor] = None) -> torch.Tensor:
    """Greedy rotated BEV NMS (OpenCOOD ``nms_rotated``): boxes by descending score (stable), a box is kept unless
    a kept better box of the same ``group`` (e.g. batch index; None = one group) overlaps it with IoU > thresh;
    ``pre_max`` best candidates per group. Returns kept indices (int64, the input's device), by group then best
    first — for one group exactly :func:`opencood_radar.ops.boxes.rotated_nms`'s result."""
    bev = _bev(corners)
    sc = scores.reshape(-1).to(torch.float64)
    if sc.shape[0] != bev.shape[0]:
        raise ValueError(f"rotated_nms: {bev.shape[0]} boxes but {sc.shape[0]} scores")
    if sc.numel() == 0:
        return torch.zeros(0, dtype=torch.long, device=scores.device)
    order = torch.sort(-sc, stable=True).indices
    g = None
    if group is not None:
        g = group.reshape(-1).to(order.device)[order]
        go = torch.sort(g, stable=True).indices  # group-major, score order inside each group
        order, g = order[go], g[go]
        if pre_max is not None:
            first = torch.searchsorted(g, g, side="left")  # start of each box's group in g
            rank = torch.arange(g.numel(), device=g.device) - first
            sel = rank < int(pre_max)
            order, g = order[sel], g[sel]
    elif pre_max is not None:
        order = order[: int(pre_max)]
    ia, ib = overlap_hits(bev[order], thresh, g)
    keep = greedy_keep(order.numel(), ia, ib)
    return order[keep]


def batched_rotated_nms(corners: torch.Tensor, scores: torch.Tensor, batch_index: torch.Tensor, thresh: float,
                        pre_max: Optional[int] = None) -> Tuple[torch.Tensor, torch.Tensor]:
    """NMS of boxes from several samples at once (boxes of different samples never suppress each other);
    returns (kept indices, their batch index), sample-major, best first inside each sample."""
    idx = rotated_nms(corners, scores, thresh, pre_max=pre_max, group=batch_index)
    return idx, batch_index.reshape(-1)[idx]
