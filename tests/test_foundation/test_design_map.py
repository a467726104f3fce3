"""docs/design.md's package map matches the package tree, module by module: every folder with Python files and
every module (``__init__.py`` aside) of opencood_radar/ has its own line, and every listed path exists (folders of data only, such as hypes_yaml/, may be listed too).
The failure message names the entries to add or remove."""
import os

import opencood_radar

PKG = os.path.dirname(opencood_radar.__file__)
DESIGN = os.path.join(os.path.dirname(__file__), "..", "..", "docs", "design.md")


def map_entries(text: str) -> set:
    """Paths (relative to opencood_radar/; folders end in '/') that start a line of the package-map block."""
    block = text.split("## Package map", 1)[1].split("```", 2)[1]
    out = set()
    for line in block.splitlines():
        words = line.split()
        if not words or words[0] == "opencood_radar/":
            continue
        first = words[0]
        if first.endswith("/") or first.endswith(".py"):
            out.add(first)
    return out


def package_entries() -> set:
    """Folders holding .py files (trailing '/') and every module but ``__init__.py``, relative to the package."""
    out = set()
    for root, dirs, files in os.walk(PKG):
        dirs[:] = [d for d in dirs if not d.startswith((".", "__pycache__"))]
        rel = os.path.relpath(root, PKG).replace(os.sep, "/")
        py = [f for f in files if f.endswith(".py")]
        if rel != "." and py:
            out.add(rel + "/")
        for f in py:
            if f != "__init__.py" or rel == ".":
                out.add(f if rel == "." else f"{rel}/{f}")
    return out


def test_map_entries_parser():
    text = "## Package map\n```\nopencood_radar/\n  a.py   x\n  m/     p/, q/\n  m/b.py  text c.py\n```\n"
    assert map_entries(text) == {"a.py", "m/", "m/b.py"}


def test_design_map_lists_every_module():
    with open(DESIGN, encoding="utf-8") as fh:
        listed = map_entries(fh.read())
    present = package_entries()
    missing = sorted(present - listed)
    extra = sorted(p for p in listed - present if not os.path.exists(os.path.join(PKG, p.rstrip("/"))))
    assert not missing and not extra, (
        "docs/design.md package map is out of date.\n"
        f"  missing entries (add a line for each): {missing}\n"
        f"  entries that do not exist (remove or rename): {extra}")
