"""Box geometry in OpenCOOD's conventions.

Centre boxes are ``[x, y, z, h, w, l, yaw]`` (order ``hwl``, yaw in radians about +z, z = box centre)
or ``[x, y, z, l, w, h, yaw]`` (order ``lwh``). Corners are 8 x 3, bottom face first
(corners 0-3 at z - h/2, counter-clockwise seen from above starting at front-left, 4-7 above them).
"""
from __future__ import annotations

import numpy as np


def box_sizes(boxes: np.ndarray, order: str = "hwl"):
    """(h, w, l) columns of (N, 7) centre boxes stored in ``order`` (``hwl``, OpenCOOD's default, or ``lwh``)."""
    if order == "hwl":
        return boxes[:, 3], boxes[:, 4], boxes[:, 5]
    if order == "lwh":
        return boxes[:, 5], boxes[:, 4], boxes[:, 3]
    raise ValueError(f"box order: expected 'hwl' or 'lwh', got {order!r}")


def boxes_to_corners_3d(boxes: np.ndarray, order: str = "hwl") -> np.ndarray:
    """(N, 7) centre boxes -> (N, 8, 3) corners."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    h, w, l = box_sizes(boxes, order)
    x_c = np.array([1, -1, -1, 1, 1, -1, -1, 1], dtype=np.float64) / 2.0
    y_c = np.array([1, 1, -1, -1, 1, 1, -1, -1], dtype=np.float64) / 2.0
    z_c = np.array([-1, -1, -1, -1, 1, 1, 1, 1], dtype=np.float64) / 2.0
    local = np.stack([l[:, None] * x_c, w[:, None] * y_c, h[:, None] * z_c], axis=-1)  # N,8,3
    c, s = np.cos(boxes[:, 6]), np.sin(boxes[:, 6])
    rot = np.zeros((boxes.shape[0], 3, 3))
    rot[:, 0, 0], rot[:, 0, 1], rot[:, 1, 0], rot[:, 1, 1], rot[:, 2, 2] = c, -s, s, c, 1.0
    return np.einsum("nij,nkj->nki", rot, local) + boxes[:, None, :3]


def corners_to_boxes(corners: np.ndarray, order: str = "hwl") -> np.ndarray:
    """(N, 8, 3) corners (as made by :func:`boxes_to_corners_3d`, possibly transformed rigidly) -> (N, 7)."""
    corners = np.asarray(corners, dtype=np.float64).reshape(-1, 8, 3)
    center = corners.mean(axis=1)
    h = corners[:, 4:, 2].mean(axis=1) - corners[:, :4, 2].mean(axis=1)
    front = (corners[:, 0] + corners[:, 3] + corners[:, 4] + corners[:, 7]) / 4.0
    back = (corners[:, 1] + corners[:, 2] + corners[:, 5] + corners[:, 6]) / 4.0
    left = (corners[:, 0] + corners[:, 1] + corners[:, 4] + corners[:, 5]) / 4.0
    right = (corners[:, 2] + corners[:, 3] + corners[:, 6] + corners[:, 7]) / 4.0
    l = np.linalg.norm((front - back)[:, :2], axis=1)
    w = np.linalg.norm((left - right)[:, :2], axis=1)
    d = front - back
    yaw = np.arctan2(d[:, 1], d[:, 0])
    if order == "hwl":
        dims = np.stack([h, w, l], axis=1)
    elif order == "lwh":
        dims = np.stack([l, w, h], axis=1)
    else:
        raise ValueError(f"box order: expected 'hwl' or 'lwh', got {order!r}")
    return np.concatenate([center, dims, yaw[:, None]], axis=1)


def mask_boxes_outside_range(boxes: np.ndarray, limit_range, order: str = "hwl") -> np.ndarray:
    """Boolean mask of (N, 7) boxes whose centre lies inside ``[xmin, ymin, zmin, xmax, ymax, zmax]``."""
    boxes = np.asarray(boxes).reshape(-1, 7)
    r = np.asarray(limit_range, dtype=np.float64)
    c = boxes[:, :3]
    return np.all((c >= r[:3]) & (c <= r[3:6]), axis=1)


# ---------------------------------------------------------------------------------------------
# BEV geometry, exact rotated IoU, rotated NMS and OpenCOOD's box filters
# ---------------------------------------------------------------------------------------------
# OpenCOOD's filters in ``post_process`` (box_utils.remove_large_pred_bbx / remove_bbx_abnormal_z)
LARGE_BOX_MAX_EXTENT = 6.0  # metres: x and y extents of a predicted box's corners must be <= this
ABNORMAL_Z_RANGE = (-3.0, 1.0)  # metres: corners' z must lie in [min, max] (LiDAR frame)
_EPS = 1e-9
_NMS_EAGER_PAIRS_PER_BOX = 6  # rotated_nms: all-pairs IoU below this many candidate pairs per box


def _is_torch(x) -> bool:
    try:
        import torch
    except ImportError:  # pragma: no cover - torch is a hard dependency of the package
        return False
    return isinstance(x, torch.Tensor)


def _to_numpy(x) -> np.ndarray:
    if _is_torch(x):
        return x.detach().cpu().numpy()
    return np.asarray(x)


def _like(result: np.ndarray, ref):
    """Return ``result`` as a torch tensor on ``ref``'s device when ``ref`` is one, else as numpy."""
    if _is_torch(ref):
        import torch

        out = torch.from_numpy(np.ascontiguousarray(result))
        if out.is_floating_point() and ref.is_floating_point():
            out = out.to(ref.dtype)
        return out.to(ref.device)
    return result


def boxes_to_corners_bev(boxes, order: str = "hwl"):
    """(N, 7) centre boxes -> (N, 4, 2) BEV corners (the bottom face of :func:`boxes_to_corners_3d`,
    counter-clockwise seen from above). numpy or torch in, same kind out."""
    b = _to_numpy(boxes)
    if b.size and b.reshape(-1).shape[0] % 7:
        raise ValueError(f"boxes_to_corners_bev: expected (N, 7) boxes, got shape {tuple(b.shape)}")
    b = np.asarray(b, dtype=np.float64).reshape(-1, 7)
    if order == "hwl":
        w, l = b[:, 4], b[:, 5]
    elif order == "lwh":
        l, w = b[:, 3], b[:, 4]
    else:
        raise ValueError(f"box order: expected 'hwl' or 'lwh', got {order!r}")
    x_c = np.array([1, -1, -1, 1], dtype=np.float64) / 2.0
    y_c = np.array([1, 1, -1, -1], dtype=np.float64) / 2.0
    lx, ly = l[:, None] * x_c, w[:, None] * y_c  # N,4
    c, s = np.cos(b[:, 6])[:, None], np.sin(b[:, 6])[:, None]
    out = np.stack([c * lx - s * ly + b[:, 0:1], s * lx + c * ly + b[:, 1:2]], axis=-1)
    return _like(out, boxes)


def _as_bev_corners(x, order: str = "hwl") -> np.ndarray:
    """Accept (N, 7) boxes, (N, 8, 3) corners or (N, 4, 2) BEV corners; return (N, 4, 2) float64."""
    a = np.asarray(_to_numpy(x), dtype=np.float64)
    if a.ndim == 2 and a.shape[1] == 7:
        return np.asarray(boxes_to_corners_bev(a, order), dtype=np.float64)
    if a.ndim == 3 and a.shape[1:] == (8, 3):
        return a[:, :4, :2].copy()
    if a.ndim == 3 and a.shape[1] == 4 and a.shape[2] >= 2:
        return a[:, :, :2].copy()
    if a.size == 0:
        return np.zeros((0, 4, 2))
    raise ValueError(
        f"expected (N, 7) boxes, (N, 8, 3) corners or (N, 4, 2) BEV corners, got shape {tuple(a.shape)}"
    )


def corners_to_standup_bev(corners) -> np.ndarray:
    """(N, 4, 2) or (N, 8, 3) corners -> (N, 4) axis-aligned ``[xmin, ymin, xmax, ymax]``."""
    c = _as_bev_corners(corners)
    return np.concatenate([c.min(axis=1), c.max(axis=1)], axis=1)


_NEXT4 = np.array([1, 2, 3, 0])


def polygon_area(corners: np.ndarray) -> np.ndarray:
    """(..., K, 2) polygon vertices in order -> (...,) unsigned shoelace area."""
    x, y = corners[..., 0], corners[..., 1]
    nxt = np.r_[np.arange(1, corners.shape[-2]), 0]
    return 0.5 * np.abs(np.sum(x * y[..., nxt] - x[..., nxt] * y, axis=-1))


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _points_in_convex(pts: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """(P, K, 2) points, (P, 4, 2) convex polygons (either orientation) -> (P, K) inside-or-on mask."""
    edges = poly[:, _NEXT4] - poly  # P,4,2
    rel = pts[:, :, None, :] - poly[:, None, :, :]  # P,K,4,2
    cr = _cross(edges[:, None, :, :], rel)  # P,K,4
    scale = 1e-9 * (1.0 + np.abs(poly).max(axis=(1, 2)))[:, None, None] ** 2
    return np.all(cr >= -scale, axis=2) | np.all(cr <= scale, axis=2)


def bev_intersection_pairs(ca: np.ndarray, cb: np.ndarray) -> np.ndarray:
    """Exact intersection area of convex quadrilaterals, pair by pair: (P, 4, 2) x (P, 4, 2) -> (P,).

    Vectorised: the intersection polygon's vertices are the corners of each quad lying inside the
    other plus all edge-edge crossings; they are ordered by angle about their centroid and the
    shoelace formula gives the area.
    """
    ca = np.asarray(ca, dtype=np.float64)
    cb = np.asarray(cb, dtype=np.float64)
    P = ca.shape[0]
    if P == 0:
        return np.zeros(0)
    a_in = _points_in_convex(ca, cb)  # P,4
    b_in = _points_in_convex(cb, ca)
    p = ca[:, :, None, :]  # P,4,1,2
    r = (ca[:, _NEXT4] - ca)[:, :, None, :]
    q = cb[:, None, :, :]  # P,1,4,2
    s = (cb[:, _NEXT4] - cb)[:, None, :, :]
    denom = _cross(r, s)  # P,4,4
    qp = q - p
    ok = np.abs(denom) > _EPS
    safe = np.where(ok, denom, 1.0)
    t = _cross(qp, s) / safe
    u = _cross(qp, r) / safe
    tol = 1e-9
    x_ok = ok & (t >= -tol) & (t <= 1 + tol) & (u >= -tol) & (u <= 1 + tol)
    x_pts = (p + t[..., None] * r).reshape(P, 16, 2)
    pts = np.concatenate([ca, cb, x_pts], axis=1)  # P,24,2
    valid = np.concatenate([a_in, b_in, x_ok.reshape(P, 16)], axis=1)
    n = valid.sum(axis=1)
    cen = (pts * valid[..., None]).sum(axis=1) / np.maximum(n, 1)[:, None]
    ang = np.arctan2(pts[..., 1] - cen[:, None, 1], pts[..., 0] - cen[:, None, 0])
    ang = np.where(valid, ang, np.inf)
    order = np.argsort(ang, axis=1)
    rows = np.arange(P)[:, None]
    sp = pts[rows, order]
    sv = valid[rows, order]
    sp = np.where(sv[..., None], sp, sp[:, :1, :])  # pad with the first vertex: zero-length edges
    area = polygon_area(sp)
    return np.where(n >= 3, area, 0.0)


def bev_iou_pairs(corners_a, corners_b, order: str = "hwl") -> np.ndarray:
    """Exact rotated BEV IoU pair by pair: N boxes/corners x N boxes/corners -> (N,) numpy."""
    ca, cb = _as_bev_corners(corners_a, order), _as_bev_corners(corners_b, order)
    if ca.shape[0] != cb.shape[0]:
        raise ValueError(f"bev_iou_pairs: expected equal counts, got {ca.shape[0]} and {cb.shape[0]}")
    inter = bev_intersection_pairs(ca, cb)
    union = polygon_area(ca) + polygon_area(cb) - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)


def bev_iou_matrix(boxes_a, boxes_b, order: str = "hwl"):
    """Exact rotated BEV IoU matrix (N, M) between (N, 7) boxes / (N, 8, 3) / (N, 4, 2) corners and
    the same for M boxes. An axis-aligned overlap prefilter selects the candidate pairs; the exact
    polygon intersection runs only on those. numpy or torch in (kind of ``boxes_a``) -> same out."""
    ca, cb = _as_bev_corners(boxes_a, order), _as_bev_corners(boxes_b, order)
    out = np.zeros((ca.shape[0], cb.shape[0]))
    if ca.shape[0] and cb.shape[0]:
        ia, ib = _standup_overlap_pairs(corners_to_standup_bev(ca), corners_to_standup_bev(cb))
        if ia.size:
            inter = bev_intersection_pairs(ca[ia], cb[ib])
            union = polygon_area(ca[ia]) + polygon_area(cb[ib]) - inter
            out[ia, ib] = np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)
    return _like(out, boxes_a)


def _standup_overlap_pairs(sa: np.ndarray, sb: np.ndarray, chunk: int = 1 << 22):
    """Index pairs (i, j) whose axis-aligned boxes overlap with positive area; memory-chunked."""
    ia_all, ib_all = [], []
    step = max(1, chunk // max(1, sb.shape[0]))
    for s0 in range(0, sa.shape[0], step):
        a = sa[s0 : s0 + step]
        hit = (
            (a[:, None, 0] < sb[None, :, 2])
            & (a[:, None, 2] > sb[None, :, 0])
            & (a[:, None, 1] < sb[None, :, 3])
            & (a[:, None, 3] > sb[None, :, 1])
        )
        i, j = np.nonzero(hit)
        ia_all.append(i + s0)
        ib_all.append(j)
    return np.concatenate(ia_all), np.concatenate(ib_all)


def rotated_nms(corners_or_boxes, scores, thresh: float, pre_max: int = None, order: str = "hwl"):
    """Greedy rotated non-maximum suppression in BEV (OpenCOOD ``nms_rotated`` semantics).

    Boxes are visited by descending score; a box is kept unless its exact BEV IoU with an already
    kept box is ``> thresh``. ``pre_max`` (OpenCOOD uses 1000) keeps only the best ``pre_max`` boxes
    as candidates. Input (N, 7) boxes, (N, 8, 3) or (N, 4, 2) corners, numpy or torch; returns the
    kept indices (int64) into the input, best first, as numpy or torch like ``scores``.
    """
    c = _as_bev_corners(corners_or_boxes, order)
    sc = np.asarray(_to_numpy(scores), dtype=np.float64).reshape(-1)
    if sc.shape[0] != c.shape[0]:
        raise ValueError(f"rotated_nms: {c.shape[0]} boxes but {sc.shape[0]} scores")
    idx = np.argsort(-sc, kind="stable")
    if pre_max is not None:
        idx = idx[: int(pre_max)]
    k = idx.shape[0]
    keep = []
    if k:
        cs = c[idx]
        area = polygon_area(cs)
        ia, ib = _standup_overlap_pairs(corners_to_standup_bev(cs), corners_to_standup_bev(cs))
        upper = ia < ib
        ia, ib = ia[upper], ib[upper]
        removed = np.zeros(k, dtype=bool)
        if ia.size <= _NMS_EAGER_PAIRS_PER_BOX * k:
            # few candidate pairs: exact IoU of all of them at once, then the greedy pass
            hit = np.zeros(0, dtype=bool)
            if ia.size:
                inter = bev_intersection_pairs(cs[ia], cs[ib])
                union = area[ia] + area[ib] - inter
                hit = inter > thresh * np.where(union > 0, union, np.inf)
            ia, ib = ia[hit], ib[hit]
            o = np.argsort(ia, kind="stable")
            ia, ib = ia[o], ib[o]
            start = np.searchsorted(ia, np.arange(k + 1), side="left")
            for i in range(k):
                if removed[i]:
                    continue
                keep.append(i)
                if start[i + 1] > start[i]:
                    removed[ib[start[i] : start[i + 1]]] = True
        else:
            # dense clusters: exact IoU only between each kept box and its still-alive neighbours
            o = np.argsort(ia, kind="stable")
            ia, ib = ia[o], ib[o]
            start = np.searchsorted(ia, np.arange(k + 1), side="left")
            for i in range(k):
                if removed[i]:
                    continue
                keep.append(i)
                j = ib[start[i] : start[i + 1]]
                j = j[~removed[j]]
                if j.size == 0:
                    continue
                inter = bev_intersection_pairs(np.broadcast_to(cs[i], (j.size, 4, 2)), cs[j])
                union = area[i] + area[j] - inter
                removed[j[inter > thresh * np.where(union > 0, union, np.inf)]] = True
    out = idx[np.asarray(keep, dtype=np.int64)] if keep else np.zeros(0, dtype=np.int64)
    return _like(out.astype(np.int64), scores)


def project_box3d(corners, transformation_matrix):
    """(N, 8, 3) corners through a 4x4 matrix -> (N, 8, 3); numpy or torch (kind of ``corners``)."""
    if _is_torch(corners):
        import torch

        T = torch.as_tensor(transformation_matrix, dtype=corners.dtype, device=corners.device)
        return corners @ T[:3, :3].T + T[:3, 3]
    T = np.asarray(transformation_matrix, dtype=np.float64)
    return np.asarray(corners) @ T[:3, :3].T + T[:3, 3]


def remove_large_pred_bbx(corners):
    """Keep-mask (N,) of corner boxes whose x and y extents are both <= 6 m (OpenCOOD)."""
    c = _to_numpy(corners).reshape(-1, 8, 3)
    ext = c[:, :, :2].max(axis=1) - c[:, :, :2].min(axis=1)
    return _like(np.all(ext <= LARGE_BOX_MAX_EXTENT, axis=1), corners)


def remove_bbx_abnormal_z(corners, z_range=ABNORMAL_Z_RANGE):
    """Keep-mask (N,) of corner boxes with all corners' z in ``z_range`` (OpenCOOD: [-3, 1] m)."""
    c = _to_numpy(corners).reshape(-1, 8, 3)
    return _like((c[:, :, 2].min(axis=1) >= z_range[0]) & (c[:, :, 2].max(axis=1) <= z_range[1]), corners)


def mask_corners_within_range(corners, limit_range):
    """Keep-mask (N,) of (N, 8, 3) corner boxes whose corners all lie, in x and y, inside
    ``[xmin, ymin, (zmin), xmax, ymax, (zmax)]`` (OpenCOOD ``get_mask_for_boxes_within_range_torch``:
    z is not checked, bounds inclusive)."""
    r = np.asarray(limit_range, dtype=np.float64).reshape(-1)
    if r.shape[0] not in (4, 6):
        raise ValueError(f"range: expected [xmin, ymin, xmax, ymax] or 6 values, got {r.tolist()}")
    lo, hi = (r[:2], r[2:4]) if r.shape[0] == 4 else (r[:2], r[3:5])
    c = _to_numpy(corners).reshape(-1, 8, 3)[:, :, :2]
    return _like(np.all((c >= lo) & (c <= hi), axis=(1, 2)), corners)
