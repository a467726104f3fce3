"""SlimComm (Yazgan et al., ICCV 2025): Doppler-guided sparse queries and multi-scale gated deformable attention
(the detector: ``models/detectors/point_pillar_slimcomm_radar.py``; docs/models.md, "SlimComm"). The deformable
attention itself is shared: :mod:`opencood_radar.models.fusion.deformable_attention`."""
from .fusion import GatedDeformableFusion, gated_residual, received_pyramid  # noqa: F401
from .message import (SparseMessage, cells_to_metres, message_volume, metres_to_cells, pair_tables,  # noqa: F401
                      receive_queries, transform_positions)
from .queries import (ExploratoryQueryHead, bilinear_gather, dynamic_map, query_config,  # noqa: F401
                      reference_score, select_reference_queries)
