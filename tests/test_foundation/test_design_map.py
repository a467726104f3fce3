"""docs/design.md's package map matches the package tree: every folder (with Python files) and every top-level
module of opencood_radar/ is listed, and every listed path exists. The failure message names the entries."""
import os
import re

import opencood_radar

PKG = os.path.dirname(opencood_radar.__file__)
DESIGN = os.path.join(os.path.dirname(__file__), "..", "..", "docs", "design.md")


def map_entries(text: str) -> set:
    """Paths (relative to opencood_radar/, folders with a trailing '/') listed in the package-map block:
    the first word of each line, plus `name/` words after a folder (its sub-folders)."""
    block = text.split("## Package map", 1)[1].split("```", 2)[1]
    out = set()
    for line in block.splitlines():
        words = line.split()
        if not words or words[0] == "opencood_radar/" or not line.startswith("  ") or line.startswith("   "):
            continue
        first = words[0]
        if not (first.endswith("/") or first.endswith(".py")):
            continue
        out.add(first)
        if first.endswith("/"):
            for w in words[1:]:
                w = w.strip(",;.")
                if re.fullmatch(r"[a-z0-9_]+/", w):
                    out.add(first + w)
    return out


def package_entries() -> set:
    """Folders holding .py files (relative, trailing '/') and top-level modules of the installed package."""
    out = set()
    for root, dirs, files in os.walk(PKG):
        dirs[:] = [d for d in dirs if not d.startswith((".", "__pycache__"))]
        rel = os.path.relpath(root, PKG)
        if rel != "." and any(f.endswith(".py") for f in files):
            out.add(rel.replace(os.sep, "/") + "/")
    out |= {f for f in os.listdir(PKG) if f.endswith(".py")}
    return out


def test_map_entries_parser():
    text = "## Package map\n```\nopencood_radar/\n  a.py   x\n  m/     p/, q/\n                   more text b/\n```\n"
    assert map_entries(text) == {"a.py", "m/", "m/p/", "m/q/"}


def test_design_map_matches_package_tree():
    with open(DESIGN, encoding="utf-8") as fh:
        listed = map_entries(fh.read())
    present = package_entries()
    missing = sorted(present - listed)
    extra = sorted(p for p in listed if not os.path.exists(os.path.join(PKG, p.rstrip("/"))))
    assert not missing and not extra, (
        "docs/design.md package map is out of date.\n"
        f"  missing entries (add a line for each): {missing}\n"
        f"  entries that do not exist (remove or rename): {extra}")
