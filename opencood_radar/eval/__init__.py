"""Evaluation of trained models, the paper's protocol (§4). Modules, by role (import them directly):

- :mod:`~opencood_radar.eval.ap` OpenCOOD-identical TP/FP matching and AP@0.3/0.5/0.7
- :mod:`~opencood_radar.eval.metrics` ``result_stat`` merging, final APs, range bands
- :mod:`~opencood_radar.eval.bootstrap` AP intervals resampling scenarios (and seeds), paired effects
- :mod:`~opencood_radar.eval.overrides` ``wild_setting`` and data overrides (``--wild``, ``--data``)
- :mod:`~opencood_radar.eval.splits` Sparse / Dense / Combined split views, the scenario of a frame
- :mod:`~opencood_radar.eval.runner` the inference loop over a split, S / D / C, the validation AP@0.5
- :mod:`~opencood_radar.eval.record` the ``eval.yaml`` record (APs, intervals, ranges, latency)
- :mod:`~opencood_radar.eval.evaluate` evaluating a run folder (``opencood-radar inference``)
- :mod:`~opencood_radar.eval.predictions` saved per-frame detections
- :mod:`~opencood_radar.eval.tables` the paper's result tables (labels, AP cells, Markdown / CSV)
- :mod:`~opencood_radar.eval.latency` model-only forward timer
- :mod:`~opencood_radar.eval.sweeps` the Fig. 6 robustness sweep settings
"""
