"""Every benchmark of the package and its synthetic inputs, one module per section.

Sections of ``opencood-radar bench`` (each run in its own child process, see :mod:`.runner`):
:mod:`.voxeliser`, :mod:`.models`, :mod:`.data`, :mod:`.weather`, :mod:`.simulator`, :mod:`.host`;
shared timing and targets in :mod:`.common`, printing in :mod:`.report`. Stand-alone micro-benchmarks:
:mod:`.data_getitem`, :mod:`.postprocess`, :mod:`.detectors`, :mod:`.weather_reference` (also LISA-style
point-by-point rain, the reference the vectorised rain is checked against). Synthetic model inputs without a
dataset on disk: :mod:`opencood_radar.testing.synthetic_batch`.

No part of the package imports this package: parts do not know they are timed.
"""
