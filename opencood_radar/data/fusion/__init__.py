"""Fusion strategies (HEAL: dataset = fusion strategy x source): the shared dataset base (:mod:`.base`: batch
dict, processors, collate), :mod:`.intermediate` (``RadarIntermediateFusionDataset``) and the temporal-frames
mixin (:mod:`.temporal_frames`)."""
