"""Test helpers usable from any package's test-suite: the fuser contract check (:mod:`.fuser_contract`) and
random batch dicts with the keys and shapes of docs/design.md (:mod:`.synthetic_batch`)."""
from opencood_radar.testing.fuser_contract import FUSER_INVARIANTS, check_fuser, time_fuser  # noqa: F401

__all__ = ["FUSER_INVARIANTS", "check_fuser", "time_fuser"]
