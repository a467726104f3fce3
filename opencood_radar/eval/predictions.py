"""Per-frame detections of an evaluation, written to disk (``inference --save_predictions``).

OpenCOOD's ``inference.py --save_npy`` keeps each frame's predicted and ground-truth boxes for later analysis;
this is ours. One ``.npz`` per evaluated frame, ``<root>/<split tag>/<scenario>/<timestamp>.npz`` (split tag ``S``
sparse / ``D`` dense, or ``C`` when the folder is not split by density; a frame is written once), holding:

- ``pred_corners`` (K, 8, 3) float32 and ``pred_scores`` (K,) float32: the detections after the model's
  post-processing (score threshold, NMS), in the ego's LiDAR frame of that timestamp, OpenCOOD's corner order;
- ``gt_corners`` (G, 8, 3) float32: the ground truth the AP was computed against (the same frame);
- ``scenario``, ``timestamp``, ``split``, ``index`` (the frame's position in the evaluated folder).

``index.yaml`` (written last) lists every file with its counts and how the predictions were made. Files are
written atomically; nothing in the dataset is touched. :func:`read_predictions` reads them back, and
:func:`ap_from_predictions` recomputes the AP from them with the evaluation's own matching.
"""
from __future__ import annotations

import io
import os
import re
from typing import Any, Dict, Iterator, List, Optional

import numpy as np

from opencood_radar.eval import ap
from opencood_radar.eval.metrics import IOU_THRESHOLDS, final_aps
from opencood_radar.utils.atomic import atomic_write_bytes, atomic_write_text
from opencood_radar.utils.safe_yaml import dump_yaml

INDEX = "index.yaml"
_SAFE = re.compile(r"[^A-Za-z0-9._-]+")


def _as_array(x, shape_tail) -> np.ndarray:
    if x is None:
        return np.zeros((0,) + tuple(shape_tail), dtype=np.float32)
    if hasattr(x, "detach"):
        x = x.detach().float().cpu().numpy()
    a = np.asarray(x, dtype=np.float32)
    return a.reshape((-1,) + tuple(shape_tail)) if a.size else np.zeros((0,) + tuple(shape_tail), dtype=np.float32)


def _safe(name: str) -> str:
    return _SAFE.sub("_", str(name)).strip("._") or "_"


class PredictionWriter:
    """Callable sink for :func:`opencood_radar.eval.runner.run_inference`: ``writer(record)`` saves one frame,
    ``writer.finish(meta)`` writes ``index.yaml``. ``root`` must not already hold predictions (refused, so an
    earlier evaluation is never mixed with or overwritten by this one) unless ``overwrite``."""

    def __init__(self, root: str, overwrite: bool = False):
        self.root = os.path.abspath(root)
        if os.path.exists(os.path.join(self.root, INDEX)) and not overwrite:
            raise FileExistsError(f"{self.root}: already holds saved predictions ({INDEX}); choose another folder "
                                  f"or remove it")
        os.makedirs(self.root, exist_ok=True)
        self.files: List[Dict[str, Any]] = []
        self._seen = set()

    def __call__(self, rec: Dict[str, Any]) -> None:
        split = str(rec.get("split") or "C")
        scen = rec.get("scenario")
        ts = rec.get("timestamp")
        if scen is None or ts is None:
            scen, ts = "frames", f"{int(rec['index']):06d}"
        rel = os.path.join(_safe(split), _safe(scen), _safe(ts) + ".npz")
        if rel in self._seen:
            raise ValueError(f"{self.root}: two evaluated frames map to {rel} (split {split}, scenario {scen}, "
                             f"timestamp {ts})")
        self._seen.add(rel)
        pred = _as_array(rec.get("pred_corners"), (8, 3))
        score = _as_array(rec.get("pred_scores"), ()).reshape(-1)
        gt = _as_array(rec.get("gt_corners"), (8, 3))
        if len(score) != len(pred):
            raise ValueError(f"{rel}: {len(pred)} predicted boxes but {len(score)} scores")
        buf = io.BytesIO()
        np.savez(buf, pred_corners=pred, pred_scores=score, gt_corners=gt, scenario=np.array(str(scen)),
                 timestamp=np.array(str(ts)), split=np.array(split), index=np.array(int(rec["index"])))
        path = os.path.join(self.root, rel)
        os.makedirs(os.path.dirname(path), exist_ok=True)
        atomic_write_bytes(path, buf.getvalue(), fsync=False)
        self.files.append({"file": rel, "split": split, "scenario": str(scen), "timestamp": str(ts),
                           "predictions": int(len(pred)), "gt": int(len(gt))})

    def finish(self, meta: Optional[Dict[str, Any]] = None) -> str:
        import yaml

        doc = {"format": "opencood_radar predictions v1",
               "arrays": {"pred_corners": "(K, 8, 3) float32, ego LiDAR frame, OpenCOOD corner order",
                          "pred_scores": "(K,) float32", "gt_corners": "(G, 8, 3) float32"},
               "meta": meta or {}, "frames": len(self.files), "files": self.files}
        path = os.path.join(self.root, INDEX)
        atomic_write_text(path, dump_yaml(doc, sort_keys=False))
        return path


def read_predictions(root: str, split: Optional[str] = None) -> Iterator[Dict[str, Any]]:
    """Yield the saved frames of ``root`` in the order they were evaluated (``index.yaml``), optionally one split
    tag only: ``{file, split, scenario, timestamp, index, pred_corners, pred_scores, gt_corners}``."""
    path = os.path.join(root, INDEX)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{path}: not found (is {root} a --save_predictions folder?)")
    from opencood_radar.errors import DataError
    from opencood_radar.utils import safe_yaml

    doc = safe_yaml.load_file(path, error=DataError) or {}  # size / alias-expansion limits
    for entry in doc.get("files") or []:
        if split is not None and entry["split"] != split:
            continue
        with np.load(os.path.join(root, entry["file"]), allow_pickle=False) as z:
            yield {"file": entry["file"], "split": str(z["split"]), "scenario": str(z["scenario"]),
                   "timestamp": str(z["timestamp"]), "index": int(z["index"]), "pred_corners": z["pred_corners"],
                   "pred_scores": z["pred_scores"], "gt_corners": z["gt_corners"]}


def ap_from_predictions(root: str, splits=None, global_sort: bool = False) -> Dict[str, float]:
    """``{ap_30, ap_50, ap_70}`` recomputed from saved frames (all of them, or the split tags ``splits``) with the
    evaluation's own matching (:func:`opencood_radar.eval.metrics.final_aps`)."""
    stat = ap.new_result_stat()
    want = None if splits is None else set(splits)
    for fr in read_predictions(root):
        if want is not None and fr["split"] not in want:
            continue
        for thr in IOU_THRESHOLDS:
            ap.calculate_tp_fp(fr["pred_corners"] if len(fr["pred_corners"]) else None,
                               fr["pred_scores"] if len(fr["pred_scores"]) else None, fr["gt_corners"], stat, thr)
    return final_aps(stat, global_sort)
