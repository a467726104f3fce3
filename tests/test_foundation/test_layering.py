"""Layering rules of the package: parts never import the benchmarks (parts do not know they are timed), and
the benchmarks, errors and training engine each have one home."""
from __future__ import annotations

import ast
import os

import opencood_radar

PKG = os.path.dirname(opencood_radar.__file__)
# only the CLI layer may import the benchmarks
MAY_IMPORT_BENCH = ("bench", "tools")


def _imports(path):
    tree = ast.parse(open(path, encoding="utf-8").read(), filename=path)
    rel_pkg = os.path.relpath(os.path.dirname(path), os.path.dirname(PKG)).replace(os.sep, ".")
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = rel_pkg.split(".")
                base = base[: len(base) - node.level + 1]
                yield ".".join(base + ([node.module] if node.module else []))
            else:
                yield node.module or ""


def _modules():
    for root, dirs, files in os.walk(PKG):
        dirs[:] = [d for d in dirs if d != "__pycache__"]
        for f in files:
            if f.endswith(".py"):
                yield os.path.join(root, f)


def test_no_part_imports_bench():
    bad = []
    for path in _modules():
        part = os.path.relpath(path, PKG).split(os.sep)[0]
        if part in MAY_IMPORT_BENCH:
            continue
        for name in _imports(path):
            if name == "opencood_radar.bench" or name.startswith("opencood_radar.bench."):
                bad.append(f"{os.path.relpath(path, PKG)} imports {name}")
    assert not bad, bad


def test_no_bench_module_outside_bench():
    stray = [os.path.relpath(p, PKG) for p in _modules()
             if os.path.basename(p).startswith("bench") and os.path.relpath(p, PKG).split(os.sep)[0] not in MAY_IMPORT_BENCH]
    assert not stray, f"benchmark modules outside opencood_radar/bench/: {stray}"


def test_error_types_have_one_home():
    from opencood_radar import errors

    defined = []
    for path in _modules():
        if os.path.relpath(path, PKG) == "errors.py":
            continue
        tree = ast.parse(open(path, encoding="utf-8").read())
        for node in tree.body:
            if isinstance(node, ast.ClassDef) and node.name.endswith("Error"):
                defined.append(f"{os.path.relpath(path, PKG)}: {node.name}")
    assert not defined, f"error types defined outside opencood_radar/errors.py: {defined}"
    assert issubclass(errors.ModelConfigError, errors.ConfigError)
