"""Every shipped tiny model computes what its recorded fingerprint says (fixed weights, fixed batch), and a model
whose numerics changed on purpose carries a new ``CODE_REVISION`` (so the reproduction's step cache retrains it
instead of reusing a training of the old code)."""
import copy
import json
import os

import pytest
import torch

from opencood_radar.config import load_hypes
from opencood_radar.config.hypes_files import shipped_hypes
from opencood_radar.registry import model_code_revision
from opencood_radar.testing.fingerprints import fingerprint_differences, model_fingerprint

TINY = shipped_hypes("tiny")
RECORD = json.load(open(os.path.join(os.path.dirname(__file__), "fixtures", "model_fingerprints.json")))


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def test_every_shipped_tiny_variant_is_recorded():
    assert sorted(RECORD) == sorted(TINY)


@pytest.mark.parametrize("variant", sorted(TINY))
def test_fingerprint_and_revision_as_recorded(variant):
    h = load_hypes(TINY[variant])
    rec = RECORD[variant]
    rev = model_code_revision(h)
    bad = fingerprint_differences(model_fingerprint(h), rec["fingerprint"])
    if bad and rev == rec["code_revision"]:
        pytest.fail(f"{variant}: {h['model']['core_method']} computes something else than recorded at the same "
                    f"hypes ({bad}) and its CODE_REVISION is still {rev}: if the change is deliberate, bump the "
                    "class's CODE_REVISION (cached reproduce trainings of the old code are then retrained) and run "
                    "scripts/model_fingerprints.py; if not, the change is a regression")
    assert rev == rec["code_revision"], (f"{variant}: CODE_REVISION {rev}, recorded {rec['code_revision']}: run "
                                         "scripts/model_fingerprints.py after a deliberate change")
    assert not bad, f"{variant}: fingerprint differs from the record: {bad}"


def test_the_fingerprint_sees_the_change_that_revision_2_of_bm2cp_marks():
    """BM2CP's revision 2 is the released lift-splat rules; the former rules give another fingerprint."""
    h = load_hypes(TINY["bm2cp_lc"])
    assert model_code_revision(h) == 2 and model_code_revision(load_hypes(TINY["where2comm_l"])) == 1
    old = copy.deepcopy(h)
    old["model"]["args"]["img_params"]["lift_splat"] = {"depth_samples": "bin_centre", "pixel_samples": "cell_centre",
                                                        "index": "floor", "depth_guidance": "nearest_bin"}
    assert fingerprint_differences(model_fingerprint(old), RECORD["bm2cp_lc"]["fingerprint"])
