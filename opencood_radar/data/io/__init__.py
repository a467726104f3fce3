"""Readers: LiDAR (:mod:`.lidar`, :mod:`.pcd`, :mod:`.ply`), radar of every format (:mod:`.radar`, registry
``RADAR_READERS``), camera images (:mod:`.camera`), OPV2V frame yamls (:mod:`.frame_yaml`), checked ``.npy``
arrays (:mod:`.npy`) and the counters of tolerated data problems (:mod:`.issues`)."""
