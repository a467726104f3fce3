"""Kernels (OpenPCDet's ``ops/``): pure functions on arrays / tensors, no configuration.

- :mod:`.voxelize` voxelisation, every backend (numpy, compiled numpy, torch ops on any device, spconv optional);
- :mod:`.device_voxelize` points deferred to the model's forward and voxelised there, batched on the device;
- :mod:`.collate` per-agent voxel dicts -> one batch dict;
- :mod:`.point_masks` point / box masks (camera field of view, boxes holding points);
- :mod:`.boxes` numpy box geometry, exact rotated BEV IoU, rotated NMS, OpenCOOD's box filters;
- :mod:`.boxes_torch` the same geometry and NMS in torch on the inputs' device;
- :mod:`.box_coding` OpenCOOD's anchor box encoding / decoding;
- :mod:`.anchor_iou` anchor-GT IoU kernels of target assignment.

Layer 2: imports only ``errors``, ``registry``, ``utils`` and ``config``.
"""
