"""Record the numerical fingerprints of every shipped tiny model (opencood_radar.testing.fingerprints) into
tests/test_models/fixtures/model_fingerprints.json, with each model's CODE_REVISION.

Run after a deliberate change of a model's numerics, having bumped that model class's ``CODE_REVISION`` (so that
cached ``reproduce`` trainings of the old code are retrained):

    python scripts/model_fingerprints.py
"""
import json
import os
import sys

import torch

from opencood_radar.config import load_hypes
from opencood_radar.config.hypes_files import shipped_hypes
from opencood_radar.registry import model_code_revision
from opencood_radar.testing.fingerprints import model_fingerprint
from opencood_radar.utils.atomic import atomic_write_text

OUT = os.path.join(os.path.dirname(__file__), "..", "tests", "test_models", "fixtures", "model_fingerprints.json")


def main() -> int:
    torch.set_num_threads(1)
    rec = {}
    for name, path in sorted(shipped_hypes("tiny").items()):
        h = load_hypes(path)
        rec[name] = {"model": h["model"]["core_method"], "code_revision": model_code_revision(h),
                     "fingerprint": model_fingerprint(h)}
        print(name, rec[name]["code_revision"], rec[name]["fingerprint"]["psm.mean_abs"], file=sys.stderr)
    atomic_write_text(os.path.abspath(OUT), json.dumps(rec, indent=1, sort_keys=True) + "\n")
    print(f"wrote {os.path.abspath(OUT)} ({len(rec)} variants)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
