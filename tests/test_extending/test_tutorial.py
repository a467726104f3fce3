"""docs/extending.md's tutorial runs as written: its code blocks are extracted and run in order in a fresh
folder (``# file: PATH`` python blocks are written to PATH, other python blocks and bash blocks are run)."""
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

DOC = Path(__file__).resolve().parents[2] / "docs" / "extending.md"
BLOCK = re.compile(r"```(python|bash)\n(.*?)```", re.S)


def tutorial_blocks():
    text = DOC.read_text()
    start = text.index("## Tutorial")
    return [(lang, body) for lang, body in BLOCK.findall(text[start:])]


def test_tutorial_has_the_promised_steps():
    blocks = tutorial_blocks()
    files = [b.splitlines()[0] for lang, b in blocks if lang == "python" and b.startswith("# file:")]
    assert files == ["# file: my_fusers/__init__.py", "# file: tests/test_gated_mean.py"]
    bash = "\n".join(b for lang, b in blocks if lang == "bash")
    for step in ("pytest", "opencood-radar simulate", "opencood-radar train", "--epochs 1", "opencood-radar inference"):
        assert step in bash, step
    # the fuser lives outside our package and registers itself
    assert "@FUSERS.register(\"gated_mean\")" in blocks[0][1]


@pytest.mark.slow
def test_tutorial_runs_end_to_end(tmp_path):
    env = dict(os.environ)
    bindir = str(Path(sys.executable).parent)
    env["PATH"] = bindir + os.pathsep + env.get("PATH", "")
    env.pop("PYTHONPATH", None)
    env["OMP_NUM_THREADS"] = "1"
    log = []
    for lang, body in tutorial_blocks():
        if lang == "python" and body.startswith("# file:"):
            path = tmp_path / body.splitlines()[0].split(":", 1)[1].strip()
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(body)
            continue
        if lang == "python":
            cmd = [sys.executable, "-c", body]
        else:
            cmd = ["bash", "-euo", "pipefail", "-c", body]
        # pytest of the tutorial's own test needs its package importable, as a user's checkout would be
        run_env = dict(env, PYTHONPATH=str(tmp_path)) if "pytest" in body else env
        r = subprocess.run(cmd, cwd=tmp_path, env=run_env, capture_output=True, text=True, timeout=900)
        log.append((body[:60], r.returncode, r.stdout[-2000:], r.stderr[-2000:]))
        assert r.returncode == 0, f"tutorial block failed:\n{body}\n--- stdout\n{r.stdout[-3000:]}\n--- stderr\n{r.stderr[-3000:]}"
    runs = list((tmp_path / "runs").glob("tiny_where2comm_lr_a_gated_mean*"))
    assert len(runs) == 1 and list(runs[0].glob("net_epoch*.pth"))
    cfg = (runs[0] / "config.yaml").read_text()
    assert "gated_mean" in cfg and "my_fusers" in cfg
    assert "AP" in log[-1][2] + log[-1][3]
