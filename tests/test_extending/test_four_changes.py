"""docs/extending.md's four common changes run as written: for each "### (x)" section, its ``# file: PATH``
python blocks are written into an empty folder and its ``# run`` blocks executed there (that folder on
PYTHONPATH); each run block asserts what the change must do, so a broken room fails here."""
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

DOC = Path(__file__).resolve().parents[2] / "docs" / "extending.md"
BLOCK = re.compile(r"```python\n(.*?)```", re.S)


def sections():
    text = DOC.read_text()
    part = text.split("## Where a change goes", 1)[1].split("\n# Writing a new fusion head", 1)[0]
    out = {}
    for chunk in re.split(r"\n### ", part)[1:]:
        title = chunk.splitlines()[0]
        out[title[:3]] = BLOCK.findall(chunk)
    return out


def test_the_four_changes_are_documented():
    secs = sections()
    assert sorted(secs) == ["(a)", "(b)", "(c)", "(d)"]
    for key in ("(a)", "(c)", "(d)"):
        assert any(b.startswith("# run") for b in secs[key]), f"{key} has no runnable example"
    table = DOC.read_text().split("## Where a change goes", 1)[1].split("### (a)", 1)[0]
    for key in ("(a)", "(b)", "(c)", "(d)"):
        assert f"| {key} " in table


@pytest.mark.parametrize("key", ["(a)", "(c)", "(d)"])
def test_worked_example_runs(key, tmp_path):
    env = dict(os.environ, PYTHONPATH=str(tmp_path), OMP_NUM_THREADS="1", MPLBACKEND="Agg")
    ran = 0
    for body in sections()[key]:
        first = body.splitlines()[0]
        if first.startswith("# file:"):
            (tmp_path / first.split(":", 1)[1].strip()).write_text(body)
        elif first.startswith("# run"):
            r = subprocess.run([sys.executable, "-c", body], cwd=tmp_path, env=env, capture_output=True, text=True,
                               timeout=300)
            assert r.returncode == 0, f"{key} example failed:\n{body}\n--- stderr\n{r.stderr[-3000:]}"
            ran += 1
    assert ran >= 1
