"""The host-sync counter now lives in the package (:mod:`opencood_radar.utils.sync_counter`, used by the GPU
check); re-exported for the tests that import it by this name."""
from opencood_radar.utils.sync_counter import count_host_syncs  # noqa: F401
