"""V2X-R specifics of the cooperative dataset: the ego camera-0 field-of-view crop (hypes ``fov: true``).

V2X-R's radar itself (one ``<ts>_radar.pcd`` per agent, a 0/1 dynamic flag in a packed-colour field) is the
``pcd`` radar reader of :mod:`opencood_radar.data.io.radar`; its fog LiDAR (``{ts}_fog.pcd``) is chosen by
``lidar.file_name`` (:class:`~opencood_radar.data.sources.opv2v_r.OPV2VRSource`).
"""
from __future__ import annotations

import os

import numpy as np

from opencood_radar.data.io.camera import camera_to_lidar, image_size, optical_to_lidar
from opencood_radar.config.radar_schema import radar_columns
from opencood_radar.errors import DataError
from opencood_radar.ops.point_masks import boxes_with_points, camera_fov_mask
from opencood_radar.utils.transforms import x1_to_x2


class V2XRSource:
    """Mixin of :class:`~opencood_radar.data.fusion.intermediate.RadarIntermediateFusionDataset`: ``fov: true``
    (needs the dataset's ``_yaml``, ``issues``, ``use_lidar`` / ``use_radar`` and ``order``)."""

    def ego_camera0_fov(self, scen, ego_cav: str, ts: str):
        """(K (3, 3), optical camera-0 -> ego LiDAR (4, 4), width, height) of the ego's camera 0 at ``ts``, at
        the resolution of its image on disk (``fov: true``). Missing calibration or image -> DataError naming it."""
        where = os.path.join(scen.cav_dir(ego_cav), f"{ts}.yaml")
        meta = self._yaml(scen, ego_cav, ts)
        cam = meta.get("camera0")
        if not isinstance(cam, dict) or "intrinsic" not in cam or "extrinsic" not in cam:
            raise DataError(f"{where}: camera0: fov: true crops to the ego's camera-0 field of view and needs its "
                            "calibration (camera0.intrinsic and camera0.extrinsic)")
        path = os.path.join(scen.cav_dir(ego_cav), f"{ts}_camera0.png")
        try:
            W, H = image_size(path)
        except FileNotFoundError as exc:
            raise DataError(f"{path}: not found; fov: true reads the camera-0 image size") from exc
        E_body = camera_to_lidar(cam, meta["lidar_pose"], f"{where}: camera0", self.issues)
        return np.asarray(cam["intrinsic"], np.float64), optical_to_lidar(E_body), int(W), int(H)

    def _crop_to_fov(self, scen, ego_cav: str, ts: str, ego_pose, entries: list, objects: dict, ids: list) -> list:
        """``fov: true``: drop every agent's LiDAR / radar points (and the reference LiDAR) outside the ego's
        camera-0 field of view (tested in the ego frame, with the pose each agent is projected with), then keep
        the GT ids whose box holds at least one remaining LiDAR or radar point of the modalities in use (as
        V2X-R does). Counted: ``fov_dropped_points``, ``fov_dropped_boxes``."""
        K, E, W, H = self.ego_camera0_fov(scen, ego_cav, ts)
        rxyz = radar_columns().xyz
        visible = []
        dropped = 0
        for e in entries:
            T = x1_to_x2(e["lidar_pose"], ego_pose)
            for key, cols in (("lidar", [0, 1, 2]), ("reference_lidar", [0, 1, 2]), ("radar", rxyz)):
                arr = e.get(key)
                if arr is None or not len(arr):
                    continue
                xyz = arr[:, cols].astype(np.float64) @ T[:3, :3].T + T[:3, 3]
                keep = camera_fov_mask(xyz, K, E, W, H)
                e[key] = arr[keep]
                if key == "radar" and e.get("radar_dynamic") is not None:
                    e["radar_dynamic"] = e["radar_dynamic"][keep]
                if key != "reference_lidar":
                    dropped += int((~keep).sum())
                if (key == "lidar" and self.use_lidar) or (key == "radar" and self.use_radar):
                    visible.append(xyz[keep])
        self.issues.counts["fov_dropped_points"] = self.issues.counts.get("fov_dropped_points", 0) + dropped
        if not ids:
            return ids
        pts = np.concatenate(visible, 0) if visible else np.zeros((0, 3))
        has = boxes_with_points(pts, np.stack([objects[i] for i in ids]), self.order)
        self.issues.counts["fov_dropped_boxes"] = self.issues.counts.get("fov_dropped_boxes", 0) + int((~has).sum())
        return [i for i, k in zip(ids, has) if k]
