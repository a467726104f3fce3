"""Official Where2comm / BM2CP / V2X-R / Scope hypes -> ours (``opencood-radar hypes convert``).

:mod:`.convert` runs the steps; :mod:`.roles` (where each detector part lives), :mod:`.templates` (our YAML of
each variant), :mod:`.sections` (one function per part of the source file), :mod:`.derive` (keys that follow the
user's values), :mod:`.reasons` (why a key is dropped), :mod:`.effects` (what the source's code does where its YAML is silent, and which
rows change what the model does), :mod:`.dataset` (split paths, radar format, the MDD's clean LiDAR), :mod:`.scale`
(``--scale tiny``), :mod:`.report` (the report: changes of the model first, then every key).
"""
from opencood_radar.config.convert.convert import convert_file, convert_hypes  # noqa: F401
from opencood_radar.config.convert.report import STATUSES, Change, Conversion, conversion_text  # noqa: F401
from opencood_radar.config.convert.roles import source_family, source_roles, target_roles  # noqa: F401
from opencood_radar.config.convert.templates import VARIANTS, template_path  # noqa: F401

__all__ = ["convert_hypes", "convert_file", "conversion_text", "Conversion", "Change", "STATUSES", "VARIANTS",
           "template_path", "source_family", "source_roles", "target_roles"]
