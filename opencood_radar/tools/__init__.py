"""Command-line tools; ``opencood-radar <command>`` is dispatched by :mod:`opencood_radar.tools.cli`."""
