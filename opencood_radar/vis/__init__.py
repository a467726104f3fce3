"""Pictures of what the model sees: BEV frames (:mod:`.bev`) built from a trained run folder (:mod:`.frames`),
drawn per frame, side by side or as a sequence (:mod:`.pictures`)."""
from .bev import FrameView, LayerMap, draw_bev, render_views, write_sequence  # noqa: F401
