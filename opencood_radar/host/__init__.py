"""Host integration: run opencood_radar's parts inside a real OpenCOOD install (``pip install opencoodx``).

``register_opencood()`` makes our models, losses, datasets, pre-/post-processors and yaml parsers reachable
through OpenCOOD's own factories; ``opencood-radar host-train`` / ``host-inference`` run OpenCOOD's own
``opencood.tools.train`` / ``opencood.tools.inference`` with the plugin registered. See docs/host.md.
"""
from opencood_radar.host.opencood import (  # noqa: F401
    INSTALL_HINT,
    HostNames,
    host_names,
    import_opencood,
    is_registered,
    register_opencood,
)

__all__ = ["register_opencood", "host_names", "is_registered", "import_opencood", "HostNames", "INSTALL_HINT"]
