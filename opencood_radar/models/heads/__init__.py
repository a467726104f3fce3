"""Detection heads."""
from .anchor_head import AnchorHead  # noqa: F401
