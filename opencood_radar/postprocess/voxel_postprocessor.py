"""``VoxelPostprocessor``: anchors, label (target) generation, delta decoding and rotated NMS.

Follows the interface and conventions of OpenCOOD's ``VoxelPostprocessor`` (``opencood/data_utils/post_processor/voxel_postprocessor.py``):

- anchors ``(H, W, A, 7)`` over the feature grid, one anchor per yaw in ``anchor_args.r`` (degrees),
  order ``hwl`` = ``[x, y, z, h, w, l, yaw]`` (``lwh`` also supported);
- ``psm`` ``(B, A, H, W)`` logits, ``rm`` ``(B, 7A, H, W)``: channel ``7a + k`` is delta ``k`` of anchor
  ``a``, the same layout as ``targets (H, W, 7A)``;
- box coding (OpenCOOD): ``(dx/d, dy/d, dz/h_a, log(h/h_a), log(w/w_a), log(l/l_a), yaw - yaw_a)`` with
  ``d = sqrt(l_a^2 + w_a^2)``.

Deliberate differences from OpenCOOD (documented):
- target assignment uses the *exact rotated* BEV IoU by default; OpenCOOD uses the IoU of the boxes'
  axis-aligned standup rectangles with its ``bbox_overlaps`` "+1" side convention, selected here by
  ``target_args.iou_mode: standup``; a threshold positive is matched to its best-IoU GT (OpenCOOD: the
  lowest-index GT over the threshold);
- ``anchor_args.W/H`` are the feature-map sizes (``nx // feature_stride``); when the OpenCOOD parser's
  voxel-grid sizes (``W = nx`` with ``vw`` given) are passed they are divided by ``feature_stride``;
- ``post_process`` returns empty tensors (not ``None``) when nothing is detected.
"""
from __future__ import annotations

import math
from typing import Dict, List, Sequence, Tuple

import numpy as np
import torch

from opencood_radar.config.validate import check_keys
from opencood_radar.errors import PostprocessConfigError
from opencood_radar.ops import boxes as boxes_np
from opencood_radar.ops import boxes_torch as tg
from opencood_radar.ops.anchor_iou import candidate_pairs, exact_iou_where_needed, pairwise_standup_iou_plus1
from opencood_radar.ops.box_coding import decode_boxes, dim_index, encode_boxes
from opencood_radar.registry import POSTPROCESSORS

NMS_PRE_MAX = 1000  # OpenCOOD's nms_rotated keeps the 1000 best-scored candidates

_TOP_KEYS = {"core_method", "anchor_args", "target_args", "order", "max_num", "nms_thresh", "gt_range", "dir_args"}
_ANCHOR_KEYS = {"cav_lidar_range", "l", "w", "h", "r", "feature_stride", "num", "W", "H", "D", "vw", "vh", "vd", "z"}
_TARGET_KEYS = {"pos_threshold", "neg_threshold", "score_threshold", "iou_mode"}
IOU_MODES = ("rotated", "standup")


def _number(section: dict, key: str, where: str, default=None) -> float:
    if key not in section:
        if default is None:
            raise PostprocessConfigError(f"{where}.{key}: missing (expected a number)")
        return float(default)
    v = section[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise PostprocessConfigError(f"{where}.{key}: expected a number, got {v!r}")
    return float(v)


@POSTPROCESSORS.register()
class VoxelPostprocessor:
    """OpenCOOD-style anchor post-processor (see the module docstring).

    Parameters
    ----------
    postprocess_params : the hypes ``postprocess`` section: ``core_method, anchor_args{cav_lidar_range,
        l, w, h, r (deg), feature_stride, num, W, H, D, z (default -1.0)}, target_args{pos_threshold,
        neg_threshold, score_threshold, iou_mode ('rotated' default | 'standup' = OpenCOOD)}, order,
        max_num, nms_thresh`` and optionally ``gt_range`` (range for the final filter, default
        ``anchor_args.cav_lidar_range``).
    train : training mode flag (kept for OpenCOOD compatibility; it changes nothing here).
    """

    def __init__(self, postprocess_params: dict, train: bool):
        p = postprocess_params
        check_keys(p, _TOP_KEYS, "postprocess", error=PostprocessConfigError, allow_none=False)
        for key in ("anchor_args", "target_args"):
            if key not in p:
                raise PostprocessConfigError(f"postprocess.{key}: missing (expected a mapping)")
        aa, ta = p["anchor_args"], p["target_args"]
        check_keys(aa, _ANCHOR_KEYS, "postprocess.anchor_args", error=PostprocessConfigError, allow_none=False)
        check_keys(ta, _TARGET_KEYS, "postprocess.target_args", error=PostprocessConfigError, allow_none=False)
        self.params = p
        self.train = bool(train)
        self.order = p.get("order", "hwl")
        dim_index(self.order)
        rng = aa.get("cav_lidar_range")
        if not isinstance(rng, (list, tuple)) or len(rng) != 6:
            raise PostprocessConfigError(
                f"postprocess.anchor_args.cav_lidar_range: expected 6 numbers [xmin, ymin, zmin, xmax, ymax, zmax], got {rng!r}"
            )
        self.cav_lidar_range = [float(v) for v in rng]
        if not (self.cav_lidar_range[3] > self.cav_lidar_range[0] and self.cav_lidar_range[4] > self.cav_lidar_range[1]):
            raise PostprocessConfigError(f"postprocess.anchor_args.cav_lidar_range: empty range {rng!r}")
        w = "postprocess.anchor_args"
        self.anchor_l = _number(aa, "l", w)
        self.anchor_w = _number(aa, "w", w)
        self.anchor_h = _number(aa, "h", w)
        self.anchor_z = _number(aa, "z", w, default=-1.0)
        r = aa.get("r")
        if not isinstance(r, (list, tuple)) or not r or not all(isinstance(v, (int, float)) for v in r):
            raise PostprocessConfigError(f"{w}.r: expected a non-empty list of yaw angles in degrees, got {r!r}")
        self.anchor_yaws = [math.radians(float(v)) for v in r]
        self.anchor_num = len(self.anchor_yaws)
        if "num" in aa and int(aa["num"]) != self.anchor_num:
            raise PostprocessConfigError(f"{w}.num: expected len(r) = {self.anchor_num}, got {aa['num']!r}")
        fs = aa.get("feature_stride", 1)  # default 1 as opencood_radar.config's parser
        if isinstance(fs, bool) or not isinstance(fs, int) or fs < 1:
            raise PostprocessConfigError(f"{w}.feature_stride: expected a positive integer, got {fs!r}")
        self.feature_stride = int(fs)
        self.W, self.H = self._grid_size(aa)
        tw = "postprocess.target_args"
        self.pos_threshold = _number(ta, "pos_threshold", tw)
        self.neg_threshold = _number(ta, "neg_threshold", tw)
        self.score_threshold = _number(ta, "score_threshold", tw)
        self.iou_mode = ta.get("iou_mode", "rotated")
        if self.iou_mode not in IOU_MODES:
            raise PostprocessConfigError(f"{tw}.iou_mode: expected one of {list(IOU_MODES)}, got {self.iou_mode!r}")
        if self.neg_threshold > self.pos_threshold:
            raise PostprocessConfigError(
                f"{tw}: neg_threshold ({self.neg_threshold}) must not exceed pos_threshold ({self.pos_threshold})"
            )
        self.nms_thresh = _number(p, "nms_thresh", "postprocess")
        self.max_num = int(_number(p, "max_num", "postprocess", default=100))
        gr = p.get("gt_range", self.cav_lidar_range)
        if not isinstance(gr, (list, tuple)) or len(gr) != 6:
            raise PostprocessConfigError(f"postprocess.gt_range: expected 6 numbers, got {gr!r}")
        self.gt_range = [float(v) for v in gr]

    # -- geometry ----------------------------------------------------------------------------
    def _grid_size(self, aa: dict) -> Tuple[int, int]:
        w = "postprocess.anchor_args"
        s = self.feature_stride
        xr = self.cav_lidar_range[3] - self.cav_lidar_range[0]
        yr = self.cav_lidar_range[4] - self.cav_lidar_range[1]
        out = []
        for key, vkey, extent in (("W", "vw", xr), ("H", "vh", yr)):
            full = int(round(extent / float(aa[vkey]))) if vkey in aa else None
            if key not in aa:
                if full is None:
                    raise PostprocessConfigError(
                        f"{w}.{key}: missing (expected the feature-map size nx // feature_stride, filled by the yaml parser)"
                    )
                out.append(full // s)
                continue
            n = aa[key]
            if isinstance(n, bool) or not isinstance(n, (int, float)) or int(n) != n or n <= 0:
                raise PostprocessConfigError(f"{w}.{key}: expected a positive integer, got {n!r}")
            n = int(n)
            if full is not None and n != full // s:
                if n == full and s != 1:
                    n = full // s  # OpenCOOD's parser gives the voxel-grid size
                else:
                    raise PostprocessConfigError(
                        f"{w}.{key}: expected {full // s} (= round(range / {vkey}) // feature_stride), got {n}"
                    )
            out.append(n)
        return out[0], out[1]

    def generate_anchor_box(self) -> np.ndarray:
        """(H, W, A, 7) float32 anchors centred in each feature cell over ``cav_lidar_range``."""
        x0, y0, _, x1, y1, _ = self.cav_lidar_range
        xs = x0 + (np.arange(self.W) + 0.5) * (x1 - x0) / self.W
        ys = y0 + (np.arange(self.H) + 0.5) * (y1 - y0) / self.H
        cx, cy = np.meshgrid(xs, ys)  # H, W
        A = self.anchor_num
        out = np.zeros((self.H, self.W, A, 7), dtype=np.float64)
        out[..., 0] = cx[..., None]
        out[..., 1] = cy[..., None]
        out[..., 2] = self.anchor_z
        ih, iw, il = dim_index(self.order)
        out[..., ih], out[..., iw], out[..., il] = self.anchor_h, self.anchor_w, self.anchor_l
        out[..., 6] = np.asarray(self.anchor_yaws)
        return out.astype(np.float32)

    # -- targets -----------------------------------------------------------------------------
    def _anchor_index(self, flat: np.ndarray):
        """BEV corners of the (N, 7) anchors, their order by standup ``xmin`` and the sorted standup
        boxes; cached for the last anchor array seen (the dataset passes the same anchors each time)."""
        c = self._cache if hasattr(self, "_cache") else None
        if c is not None and c[0].shape == flat.shape and np.array_equal(c[0], flat):
            return c[1]
        ca = boxes_np.boxes_to_corners_bev(flat, self.order)
        sa = boxes_np.corners_to_standup_bev(ca)
        order_x = np.argsort(sa[:, 0], kind="stable")
        idx = {"corners": ca, "order_x": order_x, "sorted_standup": sa[order_x], "standup": sa,
               "area": boxes_np.polygon_area(ca)}
        self._cache = (flat.copy(), idx)
        return idx

    def generate_label(self, gt_box_center, anchors, mask) -> Dict[str, np.ndarray]:
        """Assign anchors to GT boxes and encode the regression targets.

        Reads ``gt_box_center`` (max_num, 7) in ``order`` (ego LiDAR frame, metres / radians),
        ``anchors`` (H, W, A, 7), ``mask`` (max_num,) 1 for real boxes. Positives: rotated BEV IoU
        ``> pos_threshold`` or the best anchor (IoU > 0) of each GT; negatives: IoU ``< neg_threshold``
        with every GT and not positive. Returns float32 ``pos_equal_one`` (H, W, A),
        ``neg_equal_one`` (H, W, A), ``targets`` (H, W, 7A).
        """
        anchors = np.asarray(anchors, dtype=np.float64)
        if anchors.ndim != 4 or anchors.shape[-1] != 7:
            raise ValueError(f"generate_label: anchors: expected (H, W, A, 7), got {anchors.shape}")
        H, W, A = anchors.shape[:3]
        gt = np.asarray(gt_box_center, dtype=np.float64).reshape(-1, 7)
        m = np.asarray(mask).reshape(-1)
        if m.shape[0] != gt.shape[0]:
            raise ValueError(f"generate_label: mask has {m.shape[0]} entries for {gt.shape[0]} boxes")
        gt = gt[m == 1]
        flat = anchors.reshape(-1, 7)
        n_a = flat.shape[0]
        pos = np.zeros(n_a, dtype=bool)
        neg = np.ones(n_a, dtype=bool)
        targets = np.zeros((n_a, 7), dtype=np.float32)
        if gt.shape[0]:
            ih, iw, il = dim_index(self.order)
            if np.any(gt[:, [ih, iw, il]] <= 0):
                raise ValueError("generate_label: gt_box_center has a non-positive box size")
            ax = self._anchor_index(flat)
            cg = boxes_np.boxes_to_corners_bev(gt, self.order)
            sg = boxes_np.corners_to_standup_bev(cg)
            if self.iou_mode == "rotated":
                ia, ig = candidate_pairs(ax["order_x"], ax["sorted_standup"], sg)
                iou = exact_iou_where_needed(ax, cg, sg, ia, ig, self.neg_threshold)
            else:  # OpenCOOD: IoU of the standup rectangles, sides + 1 (pairs up to 1 m apart overlap)
                grown = sg + np.array([-1.0, -1.0, 1.0, 1.0])
                ia, ig = candidate_pairs(ax["order_x"], ax["sorted_standup"], grown)
                iou = pairwise_standup_iou_plus1(ax["standup"][ia], sg[ig])
            nz = iou > 0
            ia, ig, iou = ia[nz], ig[nz], iou[nz]
            # best GT per anchor (over candidate pairs)
            best_iou = np.zeros(n_a)
            best_gt = np.full(n_a, -1, dtype=np.int64)
            o = np.lexsort((iou, ia))  # by anchor, then IoU ascending: the last of each anchor wins
            best_iou[ia[o]] = iou[o]
            best_gt[ia[o]] = ig[o]
            pos = best_iou > self.pos_threshold
            neg = best_iou < self.neg_threshold
            # best anchor per GT (IoU > 0): forced positive unless already a threshold positive
            o2 = np.lexsort((-ia, iou, ig))  # per GT: max IoU, ties to the lowest anchor index (np.argmax)
            last = np.r_[ig[o2][1:] != ig[o2][:-1], True] if o2.size else np.zeros(0, dtype=bool)
            hi_a, hi_g = ia[o2][last], ig[o2][last]
            forced = ~pos[hi_a]
            best_gt[hi_a[forced]] = hi_g[forced]
            pos[hi_a] = True
            neg[pos] = False
            idx = np.nonzero(pos)[0]
            targets[idx] = encode_boxes(gt[best_gt[idx]], flat[idx], self.order)
        return {
            "pos_equal_one": pos.reshape(H, W, A).astype(np.float32),
            "neg_equal_one": neg.reshape(H, W, A).astype(np.float32),
            "targets": targets.reshape(H, W, A * 7),
        }

    @staticmethod
    def collate_batch(label_batch_list: Sequence[dict]) -> Dict[str, torch.Tensor]:
        """List of per-sample label dicts -> ``pos_equal_one`` / ``neg_equal_one`` (B, H, W, A),
        ``targets`` (B, H, W, 7A) float tensors."""
        if not label_batch_list:
            raise ValueError("collate_batch: empty label list")
        out = {}
        for key in ("pos_equal_one", "neg_equal_one", "targets"):
            out[key] = torch.from_numpy(np.stack([np.asarray(d[key], dtype=np.float32) for d in label_batch_list]))
        return out

    # -- decoding ----------------------------------------------------------------------------
    def delta_to_boxes3d(self, deltas: torch.Tensor, anchors) -> torch.Tensor:
        """(B, 7A, H, W) deltas and (H, W, A, 7) anchors -> (B, H*W*A, 7) boxes in ``order``."""
        anchors = torch.as_tensor(anchors, device=deltas.device)
        B, C, H, W = deltas.shape
        if anchors.shape[:2] != (H, W) or C != anchors.shape[2] * 7:
            raise ValueError(
                f"delta_to_boxes3d: rm {tuple(deltas.shape)} does not match anchors {tuple(anchors.shape)} "
                "(expected rm (B, 7A, H, W) with anchors (H, W, A, 7))"
            )
        d = deltas.permute(0, 2, 3, 1).reshape(B, -1, 7)
        return decode_boxes(d, anchors.reshape(1, -1, 7), self.order)

    def _check_shapes(self, rm: torch.Tensor, anchors: torch.Tensor) -> None:
        H, W = rm.shape[2], rm.shape[3]
        if tuple(anchors.shape[:2]) != (H, W) or rm.shape[1] != anchors.shape[2] * 7:
            raise ValueError(
                f"post_process: rm {tuple(rm.shape)} does not match anchor_box {tuple(anchors.shape)} "
                "(expected rm (B, 7A, H, W) with anchors (H, W, A, 7))"
            )

    def _nms(self, corners: torch.Tensor, scores: torch.Tensor, bidx: torch.Tensor):
        """Batched rotated NMS -> (kept indices, their sample index), sample-major, best first.

        On CUDA the all-pairs torch NMS (:func:`opencood_radar.ops.boxes_torch.batched_rotated_nms`, no per-box loop, no host
        round trip); on the CPU the numpy NMS per sample, which computes the exact IoU lazily for dense clusters
        (~4x less CPU time there). Both give the same indices (tested)."""
        if corners.device.type != "cpu":
            return tg.batched_rotated_nms(corners, scores, bidx, self.nms_thresh, pre_max=NMS_PRE_MAX)
        if bidx.numel() == 0:
            return bidx.clone(), bidx.clone()
        idx_l, b_l = [], []
        for b in torch.unique(bidx).tolist():
            sel = torch.nonzero(bidx == b).reshape(-1)
            k = boxes_np.rotated_nms(corners[sel], scores[sel], self.nms_thresh, pre_max=NMS_PRE_MAX)
            idx_l.append(sel[k])
            b_l.append(torch.full((k.numel(),), b, dtype=bidx.dtype))
        return torch.cat(idx_l), torch.cat(b_l)

    def post_process_batch(self, data_dict: dict, output_dict: dict) -> Tuple[List[torch.Tensor], List[torch.Tensor]]:
        """Per-sample detections for a batch of B: lists of corners (K_b, 8, 3) and scores (K_b,).

        Reads per CAV key of ``data_dict``: ``anchor_box`` (H, W, A, 7), ``transformation_matrix``
        (4, 4) or (B, 4, 4) (to the ego frame); ``output_dict[cav]``: ``psm`` (B, A, H, W) logits,
        ``rm`` (B, 7A, H, W). Boxes of all CAVs of one sample are merged before NMS (late fusion).

        Everything runs in torch on the outputs' device, batched over samples and CAVs (one decode, one
        filter, one batched rotated NMS, :mod:`opencood_radar.ops.boxes_torch`; see :meth:`_nms` for the CPU case); outputs of
        any float dtype (AMP fp16/bf16) are decoded in fp32. Only the anchors over ``score_threshold`` are decoded.
        """
        corners_l, scores_l, batch_l = [], [], []
        B_all = 0
        device = None
        for cav_id, cav in data_dict.items():
            if cav_id not in output_dict:
                raise KeyError(f"post_process: output_dict has no entry for CAV {cav_id!r}; has {sorted(output_dict)}")
            out = output_dict[cav_id]
            for key in ("psm", "rm"):
                if key not in out:
                    raise KeyError(f"post_process: output_dict[{cav_id!r}] lacks {key!r}")
            psm, rm = out["psm"].float(), out["rm"].float()
            if psm.dim() != 4 or rm.dim() != 4 or psm.shape[0] != rm.shape[0]:
                raise ValueError(f"post_process: expected psm (B, A, H, W) and rm (B, 7A, H, W), got {tuple(psm.shape)}, {tuple(rm.shape)}")
            if "anchor_box" not in cav:
                raise KeyError(f"post_process: data_dict[{cav_id!r}] lacks 'anchor_box'")
            device = rm.device
            anchors = torch.as_tensor(cav["anchor_box"], device=device)
            self._check_shapes(rm, anchors)
            B = psm.shape[0]
            B_all = max(B_all, B)
            prob = torch.sigmoid(psm.permute(0, 2, 3, 1)).reshape(B, -1)
            bi, ai = torch.nonzero(prob > self.score_threshold, as_tuple=True)
            deltas = rm.permute(0, 2, 3, 1).reshape(B, -1, 7)[bi, ai]
            boxes = decode_boxes(deltas, anchors.reshape(-1, 7).to(torch.float32)[ai], self.order)
            # float32 corners as the numpy path made them (float64 maths, float32 result), then the transform
            corners = tg.boxes_to_corners_3d(boxes, self.order).to(torch.float32)
            T = cav.get("transformation_matrix")
            if T is not None and corners.shape[0]:
                Tt = torch.as_tensor(T, device=device, dtype=torch.float32)
                corners = tg.project_corners(corners, Tt[bi] if Tt.dim() == 3 else Tt)
            corners_l.append(corners)
            scores_l.append(prob[bi, ai])
            batch_l.append(bi)
        if device is None:
            return [], []
        corners = torch.cat(corners_l, 0)
        scores = torch.cat(scores_l, 0)
        bidx = torch.cat(batch_l, 0)
        # OpenCOOD's tail: drop large / abnormal-z boxes, rotated NMS per sample, keep boxes inside range
        keep = tg.box_filter_mask(corners)
        corners, scores, bidx = corners[keep], scores[keep], bidx[keep]
        idx, bidx = self._nms(corners, scores, bidx)
        corners, scores = corners[idx], scores[idx]
        inside = tg.corners_within_range(corners, self.gt_range)
        corners, scores, bidx = corners[inside], scores[inside], bidx[inside]
        counts = torch.bincount(bidx, minlength=B_all).tolist() if bidx.numel() else [0] * B_all
        return list(torch.split(corners, counts)), list(torch.split(scores, counts))

    def post_process(self, data_dict: dict, output_dict: dict):
        """Detections in the ego frame: sigmoid -> score threshold -> decode -> corners -> OpenCOOD
        size / z filters -> rotated NMS (``nms_thresh``) -> range filter (``gt_range``).

        Returns ``(pred_box3d (K, 8, 3), scores (K,))`` torch tensors for batch size 1 (empty when
        nothing is detected); for B > 1 returns the two per-sample lists of :meth:`post_process_batch`.
        """
        c, s = self.post_process_batch(data_dict, output_dict)
        if len(c) == 1:
            return c[0], s[0]
        return c, s

    # -- ground truth ------------------------------------------------------------------------
    def generate_gt_bbx_batch(self, data_dict: dict) -> List[torch.Tensor]:
        """Per-sample GT corners (G_b, 8, 3) in the ego frame, deduplicated by ``object_ids`` across
        CAVs and restricted (all corners, x-y) to ``gt_range``."""
        per_c: List[List[torch.Tensor]] = []
        per_ids: List[list] = []
        for cav_id, cav in data_dict.items():
            for key in ("object_bbx_center", "object_bbx_mask"):
                if key not in cav:
                    raise KeyError(f"generate_gt_bbx: data_dict[{cav_id!r}] lacks {key!r}")
            centre = torch.as_tensor(cav["object_bbx_center"])
            mask = torch.as_tensor(cav["object_bbx_mask"])
            if centre.dim() == 2:
                centre, mask = centre[None], mask[None]
            ids = cav.get("object_ids")
            if ids is not None and len(ids) and not isinstance(ids[0], (list, tuple)):
                ids = [ids]
            T = cav.get("transformation_matrix")
            for b in range(centre.shape[0]):
                while len(per_c) <= b:
                    per_c.append([])
                    per_ids.append([])
                valid = centre[b][mask[b] == 1]
                corners = torch.as_tensor(
                    boxes_np.boxes_to_corners_3d(valid.detach().cpu().numpy(), self.order), dtype=torch.float32
                )
                if T is not None:
                    Tt = torch.as_tensor(T, dtype=torch.float32)
                    corners = boxes_np.project_box3d(corners, Tt[b] if Tt.dim() == 3 else Tt)
                per_c[b].append(corners)
                if ids is not None:
                    bid = list(ids[b])[: corners.shape[0]]
                    if len(bid) != corners.shape[0]:
                        raise ValueError(
                            f"generate_gt_bbx: data_dict[{cav_id!r}]: {len(bid)} object_ids for {corners.shape[0]} boxes"
                        )
                    per_ids[b].extend(bid)
                else:
                    per_ids[b].extend([None] * corners.shape[0])
        out = []
        for cs, ids in zip(per_c, per_ids):
            allc = torch.cat(cs, 0) if cs else torch.zeros((0, 8, 3))
            seen, sel = set(), []
            for i, oid in enumerate(ids):
                if oid is None or oid not in seen:
                    sel.append(i)
                    if oid is not None:
                        seen.add(oid)
            allc = allc[torch.as_tensor(sel, dtype=torch.long)] if sel else allc[:0]
            out.append(allc[boxes_np.mask_corners_within_range(allc, self.gt_range)])
        return out

    def generate_gt_bbx(self, data_dict: dict):
        """(G, 8, 3) GT corners of batch size 1 (a list per sample for B > 1); see
        :meth:`generate_gt_bbx_batch`."""
        out = self.generate_gt_bbx_batch(data_dict)
        return out[0] if len(out) == 1 else out
