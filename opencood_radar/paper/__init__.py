"""The paper's reproduction, as mmdetection3d's ``projects/<paper>/``: its plan, steps, tables, claims, figures
and sweeps (``opencood-radar reproduce`` and ``opencood-radar demo`` are thin CLIs over it).

- :mod:`~opencood_radar.paper.presets` presets (data, epochs, sweep points), the weather sets
- :mod:`~opencood_radar.paper.variants` the variants, ablations, baselines and their hypes
- :mod:`~opencood_radar.paper.steps` the step cache (``<out>/steps/<step>/done.json``, ``stats.json``)
- :mod:`~opencood_radar.paper.datasets` data and weather steps
- :mod:`~opencood_radar.paper.runs` train / eval steps and the scenario statistics of the intervals
- :mod:`~opencood_radar.paper.sweeps` the Fig. 6 pose / latency sweeps
- :mod:`~opencood_radar.paper.tables` Tables 1, 3, 4, 5, the seeds and sweep tables and their notes
- :mod:`~opencood_radar.paper.claims` the paper's claims checked on a run
- :mod:`~opencood_radar.paper.figures` Figs. 1, 3, 5, 6
- :mod:`~opencood_radar.paper.reproduction` :class:`Plan` and :class:`Reproduction` (the whole protocol)
- :mod:`~opencood_radar.paper.truckscenes` Table 6
- :mod:`~opencood_radar.paper.demo` the README's demo
"""
