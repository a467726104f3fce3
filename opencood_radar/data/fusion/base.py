"""What every dataset of the package shares: the batch dict, the pre/post-processor setup, anchors, collate,
post-processing, feature sizes and the augmentation hook.

:class:`RadarDatasetBase` is the base of :class:`~opencood_radar.data.fusion.intermediate.RadarIntermediateFusionDataset`
(OPV2V-R, V2X-R, Adver-City(-R): cooperative, several agents per sample) and
:class:`~opencood_radar.data.sources.truckscenes.TruckScenesDataset` (MAN TruckScenes: one vehicle per sample).
A subclass reads its own files in ``__init__`` / ``__getitem__`` and returns ``{'ego': {...}}`` with the keys
of docs/design.md's batch dict; it calls :meth:`_setup_processors` with the hypes' ``preprocess`` /
``radar_preprocess`` / ``postprocess`` sections, and gets from here:

* ``lidar_feature_dim`` / ``radar_feature_dim`` / ``grid_size``;
* ``post_processor`` (built from ``postprocess`` on first use, the anchor grid keys filled from the voxel
  grid as OpenCOOD's ``load_point_pillar_params`` does) and ``anchor_box()``;
* :meth:`pad_boxes` (GT boxes -> ``object_bbx_center`` / ``object_bbx_mask`` padded to ``max_num``);
* ``collate_batch_train`` (any batch size), ``collate_batch_test`` (batch of 1) and ``post_process``;
* the augmentation hook :meth:`_augment` with its generator :meth:`_augment_rng` and :meth:`set_epoch`.
"""
from __future__ import annotations

from typing import List, Optional, Sequence, Tuple, Type

import numpy as np
import torch

from opencood_radar.ops.collate import collate_voxels
from opencood_radar.ops.device_voxelize import collate_points, is_deferred
from opencood_radar.data.doppler import dynamic_mask
from opencood_radar.config.fleet import FLEET_MODALITIES, FleetSpec
from opencood_radar.data.fusion.temporal_frames import HISTORY_KEY, collate_history
from opencood_radar.config.radar_schema import radar_columns, radar_feature_dim
from opencood_radar.errors import ConfigError, DataError
from opencood_radar.registry import build_preprocessor

_BOX_FIELDS = ("location", "center", "angle", "extent")


def check_objects(objects: dict, path: str) -> dict:
    """The ground-truth objects of one frame yaml, checked before any box is built: every object a mapping with
    ``location``, ``center``, ``angle`` and ``extent`` of 3 finite numbers, ``extent`` (half sizes) > 0. A fault
    is a :class:`DataError` naming the frame file and the object (so ``--skip_bad_frames`` skips the frame).

    Well-formed frames are checked in one array pass; any fault sends the frame through the object-by-object
    check, which names the first bad object."""
    if objects:
        try:
            arr = np.array([[obj[k] for k in _BOX_FIELDS] for obj in objects.values()], np.float64)
            if (arr.shape == (len(objects), len(_BOX_FIELDS), 3)
                    and all(type(obj) is dict and all(type(obj[k]) in (list, tuple) for k in _BOX_FIELDS)
                            for obj in objects.values())
                    and np.isfinite(arr).all() and (arr[:, 3] > 0).all()):
                return objects
        except (TypeError, ValueError, KeyError, IndexError):
            pass
    for oid, obj in (objects or {}).items():
        if not isinstance(obj, dict):
            raise DataError(f"{path}: vehicles.{oid}: expected a mapping with {', '.join(_BOX_FIELDS)}, got "
                            f"{type(obj).__name__}")
        for key in _BOX_FIELDS:
            v = obj.get(key)
            if not isinstance(v, (list, tuple)) or len(v) != 3:
                raise DataError(f"{path}: vehicles.{oid}.{key}: expected 3 numbers, got "
                                + ("nothing (key missing)" if key not in obj else repr(v)))
            try:
                a = np.asarray(v, np.float64)
            except (TypeError, ValueError):
                raise DataError(f"{path}: vehicles.{oid}.{key}: expected 3 numbers, got {v!r}") from None
            if not np.isfinite(a).all():
                raise DataError(f"{path}: vehicles.{oid}.{key}: non-finite value in {v!r}; a ground-truth box "
                                "must be finite")
            if key == "extent" and not (a > 0).all():
                raise DataError(f"{path}: vehicles.{oid}.extent: {v!r}: every half size must be > 0 (a zero-length "
                                "box cannot be matched)")
    return objects


PAPER_RANGE = [-140.0, -40.0, -4.0, 140.0, 40.0, 4.0]
PAPER_VOXEL = [0.4, 0.4, 4.0]
LIDAR_FEATURES = ("x", "y", "z", "intensity")


class RadarDatasetBase(torch.utils.data.Dataset):
    """Shared parts of the package's datasets (module docstring). Subclasses set ``params``, ``train``,
    ``visualize``, ``use_lidar``, ``use_radar``, ``use_camera``, ``dynamic_eps`` and call
    :meth:`_setup_processors`."""

    params: dict
    train: bool
    visualize: bool
    use_lidar: bool
    use_radar: bool
    use_camera: bool = False
    dynamic_eps: float = 0.5

    # ------------------------------------------------------------------ setup
    @staticmethod
    def resolve_split_dir(params: dict, train: bool, split_dir: Optional[str], error: Type[Exception] = ConfigError,
                          keys: Sequence[str] = ("root_dir", "validate_dir", "test_dir")) -> str:
        """The split folder: ``split_dir`` itself, or the hypes key it names (``'test_dir'``), or
        ``root_dir`` (train) / ``validate_dir`` (not train); a missing key raises ``error`` naming it."""
        src = params.get("__file__", "hypes")
        if split_dir is None:
            key = "root_dir" if train else "validate_dir"
            if not params.get(key):
                raise error(f"{src}: {key}: missing; expected the path of the {'train' if train else 'validation'} split")
            return str(params[key])
        if split_dir in keys:
            if not params.get(split_dir):
                raise error(f"{src}: {split_dir}: missing; expected the path of that split")
            return str(params[split_dir])
        return str(split_dir)

    def _setup_processors(self, pre: dict, rpre: Optional[dict], post: Optional[dict], train: bool,
                          post_processor=None, error: Type[Exception] = ConfigError) -> None:
        """Voxel pre-processors (``preprocess``, optional ``radar_preprocess`` whose range defaults to
        ``preprocess``'s, and so does its ``args.voxelize_on``), GT range, ``max_num`` and the post-processor (given, or built on first use)."""
        self.lidar_range = [float(v) for v in pre.get("cav_lidar_range", PAPER_RANGE)]
        self.pre_processor = build_preprocessor(pre, train)
        if rpre is not None:
            rpre = dict(rpre)
            rpre.setdefault("cav_lidar_range", self.lidar_range)
            on = (pre.get("args") or {}).get("voxelize_on")
            if on is not None and "voxelize_on" not in (rpre.get("args") or {}):  # one place to say it
                rpre["args"] = dict(rpre.get("args") or {}, voxelize_on=on)
            self.radar_pre_processor = build_preprocessor(rpre, train)
        else:
            self.radar_pre_processor = self.pre_processor
        post = post or {}
        self.order = str(post.get("order", "hwl"))
        if self.order != "hwl":
            src = self.params.get("__file__", "hypes")
            raise error(f"{src}: postprocess.order: this dataset produces 'hwl' boxes, got {self.order!r}")
        self.max_num = int(post.get("max_num", 100))
        self.gt_range = [float(v) for v in post.get("gt_range", (post.get("anchor_args") or {}).get(
            "cav_lidar_range", self.lidar_range))]
        self._post_processor = post_processor
        self._anchors = None
        self.augment_seed = int((self.params.get("train_params") or {}).get("seed", 0))
        self.epoch = 0
        self.fleet = FleetSpec(self.params.get("fleet"), self.params.get("__file__", "hypes"))

    # ------------------------------------------------------------------ mixed fleets
    def agent_sensors(self, agent_id: str, is_ego: bool, is_rsu: bool, scenario: str = "",
                      sample_idx: int = 0) -> dict:
        """``{lidar: bool, radar: bool}``: the sensors this agent of this sample contributes -- the hypes
        ``fleet`` (:class:`FleetSpec`; without one every agent has every sensor of ``modality``, RSUs
        included) and'ed with the ``modality`` switches."""
        fleet = getattr(self, "fleet", None)
        on = {"lidar": bool(self.use_lidar), "radar": bool(self.use_radar)}
        if fleet is None or not fleet.given:
            return on
        got = fleet.assign(agent_id, is_ego, is_rsu, scenario, sample_idx)
        return {k: on[k] and bool(got.get(k, True)) for k in FLEET_MODALITIES}

    @staticmethod
    def blank_modalities(entry: dict, sensors: dict) -> None:
        """Empty the data of the sensors an agent does not carry (one entry of ``sample['cavs']``): LiDAR ->
        (0, 4) points, radar -> (0, F) points (and an empty dynamic flag), so that the agent yields no
        voxels of that modality and a Doppler mask with nothing in it."""
        if not sensors.get("lidar", True):
            for key in ("lidar", "reference_lidar"):
                if entry.get(key) is not None:
                    entry[key] = entry[key][:0]
        if not sensors.get("radar", True):
            if entry.get("radar") is not None:
                entry["radar"] = entry["radar"][:0]
            if entry.get("radar_dynamic") is not None:
                entry["radar_dynamic"] = entry["radar_dynamic"][:0]

    # ------------------------------------------------------------------ feature sizes
    @property
    def lidar_feature_dim(self) -> int:
        return len(LIDAR_FEATURES)

    @property
    def radar_feature_dim(self) -> int:
        return radar_feature_dim()

    @property
    def grid_size(self) -> np.ndarray:
        return self.pre_processor.grid_size

    # ------------------------------------------------------------------ post-processing
    @property
    def post_processor(self):
        if self._post_processor is None:
            from opencood_radar.registry import build_postprocessor

            post = dict(self.params.get("postprocess") or {})
            anchor = dict(post.get("anchor_args") or {})
            if "W" not in anchor or "H" not in anchor:  # fill grid-derived keys like load_point_pillar_params
                grid = self.pre_processor.grid_size
                stride = int(anchor.get("feature_stride", 1))
                vs = self.pre_processor.voxel_size
                anchor.update(vw=vs[0], vh=vs[1], vd=vs[2], W=int(grid[0]) // stride, H=int(grid[1]) // stride,
                              D=int(grid[2]))
                post["anchor_args"] = anchor
            self._post_processor = build_postprocessor(post, self.train)
        return self._post_processor

    def anchor_box(self) -> np.ndarray:
        if self._anchors is None:
            self._anchors = np.asarray(self.post_processor.generate_anchor_box())
        return self._anchors

    def pad_boxes(self, boxes) -> Tuple[np.ndarray, np.ndarray]:
        """(G, 7) boxes (a list of (7,) or an array; the first ``max_num`` kept) -> ``object_bbx_center``
        (max_num, 7) float32 and ``object_bbx_mask`` (max_num,) float32."""
        bbx = np.zeros((self.max_num, 7), np.float32)
        mask = np.zeros(self.max_num, np.float32)
        boxes = list(boxes)[: self.max_num]
        if boxes:
            bbx[: len(boxes)] = np.stack(boxes)
            mask[: len(boxes)] = 1.0
        return bbx, mask

    def post_process(self, data_dict: dict, output_dict: dict):
        """Delegate to the postprocessor: ``(pred_box_tensor, pred_score, gt_box_tensor)`` like OpenCOOD."""
        pp = self.post_processor
        pred_box, pred_score = pp.post_process(data_dict, output_dict)
        gt = pp.generate_gt_bbx(data_dict) if hasattr(pp, "generate_gt_bbx") else None
        return pred_box, pred_score, gt

    # ------------------------------------------------------------------ augmentation hook
    def set_epoch(self, epoch: int) -> None:
        """Epoch number mixed into :meth:`_augment_rng` (call it at the start of every epoch so that
        augmentations differ between epochs yet stay reproducible on resume)."""
        self.epoch = int(epoch)

    def _augment_rng(self, idx: int) -> np.random.Generator:
        """The generator handed to :meth:`_augment`: ``default_rng([train_params.seed, epoch, idx])``,
        independent of the order in which samples are read and of the global RNGs."""
        return np.random.default_rng([getattr(self, "augment_seed", 0), getattr(self, "epoch", 0), int(idx)])

    def _augment(self, sample: dict, rng: np.random.Generator) -> None:
        """Augmentation hook, called once per sample in ``__getitem__`` after every chosen agent's data is
        loaded and the GT is projected, before projection (``proj_first``), range filtering, voxelisation
        and label generation. Augmentations edit ``sample`` in place.

        ``sample`` holds:
            ``sample_idx`` (int), ``scenario`` (str), ``timestamp`` (str, current frame);
            ``ego_pose`` (6,) float64 ``[x, y, z, roll, yaw, pitch]`` (world, m / deg);
            ``object_bbx_center`` (max_num, 7) float32 GT boxes ``x, y, z, h, w, l, yaw`` in the ego LiDAR
            frame, ``object_bbx_mask`` (max_num,) float32, ``object_ids`` (list of int);
            ``cavs``: one dict per chosen agent, ego first, with ``cav_id`` (str), ``rank`` (int), ``is_ego``
            (bool), ``timestamp`` (str, the agent's frame, earlier when delayed), ``lidar_pose`` (6,) float64
            (possibly noised), ``lidar`` ((N, 4) float32 ``x, y, z, intensity`` in the agent's LiDAR frame,
            ego-body points removed, or None when LiDAR is not read), ``radar`` ((M, F) float32
            :data:`~opencood_radar.config.radar_schema.RADAR_FEATURES` in the agent's LiDAR frame, or None),
            ``radar_dynamic`` ((M,) bool dynamic flag of flag-encoded radar, else None; keep it row-aligned
            with ``radar``) and ``camera`` (the dict of ``imgs``, ``intrins``, ``extrinsics``, ``depth_map``,
            or None).
        ``rng`` is :meth:`_augment_rng` of this sample. Boxes, poses and points edited here are what the
        rest of the pipeline uses (pairwise transforms are computed from the edited ``lidar_pose``).

        Applies the hypes ``data_augment`` list (:mod:`opencood_radar.data.augment`; training datasets only).
        """
        from opencood_radar.data.augment import augment_sample
        augment_sample(self, sample, rng)

    # ------------------------------------------------------------------ batching
    def collate_batch_train(self, batch_list: List[dict]) -> dict:
        """List of samples -> ``{'ego': batch dict}`` (docs/design.md), any batch size >= 1.

        Flag-encoded radar (docs/data.md) anywhere in the batch adds ``processed_radar.voxel_dynamic``
        (M, P) bool for every agent (the flag, or ``doppler.dynamic_mask(v_r, dynamic_eps)`` for speed data) and
        ``radar_velocity_available`` (sum(record_len),) bool. ``modality_available`` ``{lidar: (N,) bool,
        radar: (N,) bool}`` (N = sum(record_len)) says which sensors each agent carries (mixed fleets).
        Samples with the ego's previous frames (hypes ``temporal``) add ``processed_lidar_history`` (and
        ``processed_radar_history``) and ``history_frames`` (:func:`~opencood_radar.data.fusion.temporal_frames.collate_history`)."""
        if not batch_list:
            raise ValueError("collate_batch_train: empty batch")
        eg = [b["ego"] for b in batch_list]
        out = {"object_bbx_center": torch.from_numpy(np.stack([e["object_bbx_center"] for e in eg])),
               "object_bbx_mask": torch.from_numpy(np.stack([e["object_bbx_mask"] for e in eg])),
               "object_ids": [e["object_ids"] for e in eg],
               "record_len": torch.tensor([e["cav_num"] for e in eg], dtype=torch.long),
               "pairwise_t_matrix": torch.from_numpy(np.stack([e["pairwise_t_matrix"] for e in eg])).float(),
               "lidar_pose": torch.from_numpy(np.concatenate([e["lidar_pose"] for e in eg], 0)).float(),
               "anchor_box": torch.from_numpy(np.asarray(eg[0]["anchor_box"], np.float32)),
               "label_dict": self.post_processor.collate_batch([e["label_dict"] for e in eg]),
               "transformation_matrix": torch.eye(4, dtype=torch.float32)}
        for key in ("processed_lidar", "processed_de_lidar"):  # the LiDAR, and its clean reference when read
            if self.use_lidar and all(key in e for e in eg):
                lid = [v for e in eg for v in e[key]]
                out[key] = collate_points(lid, key) if is_deferred(lid[0]) else collate_voxels(lid)
        if self.use_radar:
            out.update(self._collate_radar(eg))
        if all("modality_available" in e for e in eg):  # per-agent sensors (mixed fleets), (N,) bool each
            out["modality_available"] = {k: torch.from_numpy(np.concatenate(
                [np.asarray(e["modality_available"][k], bool) for e in eg])) for k in FLEET_MODALITIES}
        if self.use_camera:
            cams = [c for e in eg for c in e["image_inputs"]]
            out["image_inputs"] = {k: torch.from_numpy(np.stack([c[k] for c in cams])).float()
                                   for k in ("imgs", "intrins", "extrinsics", "depth_map")}
        if self.visualize:
            out["origin_lidar"] = [torch.from_numpy(e["origin_lidar"]) for e in eg]
        if any(HISTORY_KEY in e for e in eg):  # the ego's previous frames (hypes ``temporal``)
            out.update(collate_history(eg))
        return {"ego": out}

    def _collate_radar(self, eg: List[dict]) -> dict:
        """``processed_radar`` of a batch (voxels, or deferred points with ``voxelize_on: device``); flag-encoded
        radar anywhere in the batch gives every agent a dynamic flag (:func:`~opencood_radar.data.doppler.dynamic_mask`
        of ``v_r`` for speed data) and adds ``radar_velocity_available``."""
        out = {}
        vox = [v for e in eg for v in e["processed_radar"]]
        vr = radar_columns()["v_r"]
        if is_deferred(vox[0]):  # voxelize_on: device (points; the model voxelises)
            if any(v.get("dynamic_column") for v in vox):  # flag-encoded radar somewhere in the batch
                vox = [v if v.get("dynamic_column") else dict(v, dynamic_column=True, points=np.concatenate(
                    [v["points"], dynamic_mask(v["points"][:, vr], self.dynamic_eps)[:, None].astype(np.float32)], 1))
                    for v in vox]
                out["radar_velocity_available"] = torch.from_numpy(np.concatenate([
                    e.get("radar_velocity_available", np.ones(e["cav_num"], bool)) for e in eg]))
            out["processed_radar"] = collate_points(vox, "processed_radar")
        else:
            if any("voxel_dynamic" in v for v in vox):  # flag-encoded radar somewhere in the batch
                vox = [v if "voxel_dynamic" in v else dict(v, voxel_dynamic=dynamic_mask(
                    np.asarray(v["voxel_features"])[..., vr], self.dynamic_eps)) for v in vox]
                out["radar_velocity_available"] = torch.from_numpy(np.concatenate([
                    e.get("radar_velocity_available", np.ones(e["cav_num"], bool)) for e in eg]))
            out["processed_radar"] = collate_voxels(vox)
        return out

    def collate_batch_test(self, batch_list: List[dict]) -> dict:
        """Test-time collate (OpenCOOD: batch size 1), same keys as :meth:`collate_batch_train`."""
        if len(batch_list) != 1:
            raise ValueError(f"collate_batch_test: expected a batch of 1 sample (OpenCOOD test semantics), got {len(batch_list)}")
        return self.collate_batch_train(batch_list)
