"""Hypes configuration (layer 1: imports only ``errors``, ``registry``, ``utils``, numpy and yaml).

* :mod:`.load` -- read / parse / dump hypes YAMLs (OpenCOOD's float rule, safe loading);
* :mod:`.validate` -- the one section-key checker :func:`check_keys`, the one dotted get/set, the common sections;
* :mod:`.grid` -- the voxel grid and the ``yaml_parser`` hooks; :mod:`.fleet` -- the ``fleet:`` section;
* :mod:`.radar_schema` -- radar point columns and the hypes ``radar:`` keys; :mod:`.model_args` -- the checker
  of every model part's ``args``; :mod:`.hypes_files` -- the shipped YAMLs; :mod:`.convert` -- official YAML -> ours.
"""
from opencood_radar.config.grid import compute_grid_size, load_point_pillar_params  # noqa: F401
from opencood_radar.config.load import dump_hypes, load_hypes, parse_hypes, read_yaml  # noqa: F401
from opencood_radar.config.validate import (  # noqa: F401
    BOOLEAN_KEYS, FOREIGN_TOP_LEVEL_KEYS, TOP_LEVEL_KEYS, check_keys, delete_dotted, dotted_leaves, get_dotted,
    has_dotted, set_dotted, validate_booleans, validate_hypes, validate_top_level)
