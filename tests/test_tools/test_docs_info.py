"""docs/visualize.md's `info` example comes from the code: its line labels are those `info` prints, in order,
and when the demo's LRA run folder is there its checkpoints / selected / described lines are that run's."""
import os
import re

from opencood_radar.training.run_info import collect_info, info_text

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
DEMO_RUN = os.path.join(ROOT, "demo_out", "steps", "train_where2comm_lra", "run")


def _example():
    with open(os.path.join(ROOT, "docs", "visualize.md"), encoding="utf-8") as f:
        text = f.read()
    m = re.search(r"`info` on the demo's LRA run.*?```\n(.*?)```", text, re.S)
    assert m, "docs/visualize.md: the `info` example block is gone"
    return m.group(1).rstrip("\n").splitlines()


def _labels(lines):
    return [ln[:13].strip() for ln in lines]


def test_info_example_has_the_labels_info_prints(toy_run):
    _, run = toy_run
    code = _labels(info_text(collect_info(run, None)).splitlines())
    doc = _labels(_example())
    assert doc and all(lab in code for lab in doc), (doc, code)
    assert [lab for lab in code if lab in doc] == doc, "docs/visualize.md: `info` example lines out of order"


def test_info_example_matches_the_demo_run_when_present():
    if not os.path.isdir(DEMO_RUN):
        import pytest

        pytest.skip(f"{DEMO_RUN}: no demo run here (make demo writes it)")
    live = {ln[:13].strip(): ln for ln in info_text(collect_info(DEMO_RUN, None)).splitlines()}
    doc = {ln[:13].strip(): ln for ln in _example()}
    for key in ("checkpoints", "selected", "described"):
        assert doc.get(key) == live.get(key), (key, doc.get(key), live.get(key))
