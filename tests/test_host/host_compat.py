"""Helpers for running our hypes through OpenCOOD 0.1.19 in the host tests."""


# OpenCOOD 0.1.19's setup_lr_schedular knows step / multistep / exponential only (cosineannealwarm, used by our
# tiny Where2comm recipes, exists in newer forks); the host tests run OpenCOOD's trainer with this one.
OPENCOOD_0119_LR_SCHEDULER = {"core_method": "multistep", "gamma": 0.1, "step_size": [10, 20]}


def host_compatible_scheduler(hypes: dict) -> dict:
    """Replace an lr_scheduler that OpenCOOD 0.1.19 cannot build by :data:`OPENCOOD_0119_LR_SCHEDULER`."""
    sched = hypes.get("lr_scheduler") or {}
    if sched.get("core_method") not in ("step", "multistep", "exponential"):
        hypes["lr_scheduler"] = dict(OPENCOOD_0119_LR_SCHEDULER)
    return hypes
