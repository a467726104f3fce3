"""Counts the docs state are the code's: docs/host.md's host-test counts are what pytest collects in
tests/test_host (a test added or removed there fails here until the page says so)."""
from __future__ import annotations

import os
import re
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def _collected(*extra):
    r = subprocess.run([sys.executable, "-m", "pytest", "--collect-only", "-q", "-p", "no:cacheprovider",
                        os.path.join("tests", "test_host"), *extra], cwd=ROOT, capture_output=True, text=True,
                       timeout=300)
    m = re.search(r"(\d+)(?:/(\d+))? tests? collected", r.stdout)
    assert m, r.stdout[-2000:] + r.stderr[-2000:]
    return (int(m.group(1)), int(m.group(2))) if m.group(2) else (int(m.group(1)), int(m.group(1)))


def test_host_md_states_the_collected_host_test_counts():
    with open(os.path.join(ROOT, "docs", "host.md"), encoding="utf-8") as f:
        text = f.read()
    m = re.search(r"Host tests \(`tests/test_host`, host venv\): (\d+) tests; the (\d+) not marked `slow`", text)
    assert m, "docs/host.md: the sentence 'Host tests (`tests/test_host`, host venv): N tests; the M not marked " \
              "`slow` ...' is gone; keep the counts where this test finds them"
    total_doc, fast_doc = int(m.group(1)), int(m.group(2))
    fast, total = _collected("-m", "not slow")
    assert (total_doc, fast_doc) == (total, fast), \
        f"docs/host.md says {total_doc} host tests, {fast_doc} not slow; pytest collects {total}, {fast} not slow"
