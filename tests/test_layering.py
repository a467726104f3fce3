"""The package's layers import only downwards, inside functions too (docs/design.md, "Layers").

The import graph is read from the source with ``ast`` (every ``import`` statement wherever it stands, function
bodies included), so an import hidden in a function to dodge a cycle is still seen. Failures name both ends.
Also here: no package file over 500 lines, no function over 120, benchmarks and error types each in one home.
"""
from __future__ import annotations

import ast
import os
import textwrap
from collections import defaultdict

import pytest

import opencood_radar

PKG = os.path.dirname(opencood_radar.__file__)

#: Bottom to top. A module may import from its own layer or below, never from above; packages of one layer may
#: import each other only without a package-level cycle. ``__init__``/``__main__`` of the root are the top.
LAYERS = (
    ("version", "errors", "registry", "utils"),
    ("config",),
    ("ops",),
    ("data",),
    ("weather", "sim"),
    ("postprocess", "models", "loss"),
    ("training",),
    ("eval",),
    ("vis", "paper", "bench", "testing", "host"),
    ("tools", "__init__", "__main__"),
)
LAYER = {part: i for i, parts in enumerate(LAYERS) for part in parts}
#: files allowed past 500 lines, with the reason (docs/design.md repeats it); empty on purpose
LONG_FILES: dict = {}
MAX_FILE_LINES, MAX_FUNCTION_LINES = 500, 120


def package_modules(pkg_dir: str, pkg_name: str = "opencood_radar") -> dict:
    """``{dotted module name: path}`` of every .py file under ``pkg_dir`` (packages by their ``__init__``)."""
    mods = {}
    root = os.path.dirname(pkg_dir)
    for here, dirs, files in os.walk(pkg_dir):
        dirs[:] = [d for d in dirs if d != "__pycache__" and not d.startswith(".")]
        for f in files:
            if f.endswith(".py"):
                path = os.path.join(here, f)
                name = os.path.relpath(path, root)[:-3].replace(os.sep, ".")
                mods[name[: -len(".__init__")] if name.endswith(".__init__") else name] = path
    return mods


def import_edges(mods: dict, pkg_name: str = "opencood_radar") -> dict:
    """``{module: {(imported module, line)}}`` for imports of the package's own modules, at any depth."""
    def resolve(name):
        while name and name not in mods:
            name = name.rpartition(".")[0]
        return name or None

    edges = defaultdict(set)
    for mod, path in mods.items():
        is_pkg = path.endswith("__init__.py")
        with open(path, encoding="utf-8") as fh:
            tree = ast.parse(fh.read(), filename=path)
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = mod.split(".") if is_pkg else mod.split(".")[:-1]
                    base = base[: len(base) - node.level + 1]
                    target = ".".join(base + ([node.module] if node.module else []))
                else:
                    target = node.module or ""
                names = [target] + [f"{target}.{a.name}" for a in node.names]
            else:
                continue
            for n in names:
                if n == pkg_name or not n.startswith(pkg_name + "."):
                    continue
                r = resolve(n)
                if r and r != mod:
                    edges[mod].add((r, node.lineno))
    return edges


def part_of(mod: str) -> str:
    bits = mod.split(".")
    return bits[1] if len(bits) > 1 else "__init__"


def cycles(nodes, succ) -> list:
    """Strongly connected components with more than one node (Tarjan, iterative)."""
    index, low, on, stack, out, counter = {}, {}, set(), [], [], [0]
    for start in nodes:
        if start in index:
            continue
        work = [(start, iter(sorted(succ(start))))]
        index[start] = low[start] = counter[0]; counter[0] += 1
        stack.append(start); on.add(start)
        while work:
            v, it = work[-1]
            for w in it:
                if w not in index:
                    index[w] = low[w] = counter[0]; counter[0] += 1
                    stack.append(w); on.add(w)
                    work.append((w, iter(sorted(succ(w)))))
                    break
                if w in on:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    comp = []
                    while True:
                        w = stack.pop(); on.discard(w); comp.append(w)
                        if w == v:
                            break
                    if len(comp) > 1:
                        out.append(sorted(comp))
    return out


def layering_violations(mods: dict, pkg_name: str = "opencood_radar") -> list:
    """Messages for every upward import, every module cycle and every package cycle; empty when clean."""
    edges = import_edges(mods, pkg_name)
    bad = []
    for a in sorted(edges):
        for b, line in sorted(edges[a]):
            pa, pb = part_of(a), part_of(b)
            if pa not in LAYER:
                msg = f"{a}: part '{pa}' has no layer (add it to LAYERS and docs/design.md)"
                if msg not in bad:
                    bad.append(msg)
            elif pb in LAYER and LAYER[pb] > LAYER[pa]:
                bad.append(f"upward import: {a} (line {line}, layer {LAYER[pa]} '{pa}') -> {b} (layer {LAYER[pb]} '{pb}')")
    for comp in cycles(sorted(mods), lambda m: {b for b, _ in edges.get(m, ())}):
        bad.append("import cycle: " + " <-> ".join(comp))
    pkg_edges = defaultdict(set)
    for a, targets in edges.items():
        for b, _ in targets:
            if part_of(a) != part_of(b):
                pkg_edges[part_of(a)].add(part_of(b))
    for comp in cycles(sorted(pkg_edges), lambda p: pkg_edges.get(p, set())):
        ends = [f"{a} -> {b}" for a in comp for b, _ in [(x, 0) for x in pkg_edges[a]] if b in comp]
        bad.append("package cycle: " + " <-> ".join(comp) + " (" + "; ".join(sorted(ends)) + ")")
    return bad


def test_layers_import_only_downwards_and_without_cycles():
    bad = layering_violations(package_modules(PKG))
    assert not bad, "\n".join(bad)


def test_the_check_sees_imports_inside_functions(tmp_path):
    """The checker itself fails on an upward import hidden in a function and on a cycle, naming both ends."""
    pkg = tmp_path / "opencood_radar"
    for rel, src in {
        "__init__.py": "",
        "data/__init__.py": "",
        "data/reader.py": "def f():\n    from opencood_radar.models.net import Net\n    return Net\n",
        "models/__init__.py": "",
        "models/net.py": "from opencood_radar.models import head\nclass Net: pass\n",
        "models/head.py": "from opencood_radar.models.net import Net\n",
    }.items():
        p = pkg / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(textwrap.dedent(src))
    bad = layering_violations(package_modules(str(pkg)))
    assert any("upward import: opencood_radar.data.reader (line 2" in b and "opencood_radar.models.net" in b for b in bad), bad
    assert any(b.startswith("import cycle:") and "opencood_radar.models.head" in b and "opencood_radar.models.net" in b
               for b in bad), bad


def _lengths():
    for mod, path in sorted(package_modules(PKG).items()):
        with open(path, encoding="utf-8") as fh:
            src = fh.read()
        rel = os.path.relpath(path, PKG)
        yield rel, src.count("\n"), [
            (node.name, node.end_lineno - node.lineno + 1)
            for node in ast.walk(ast.parse(src)) if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef))]


def test_no_file_over_500_lines_and_no_function_over_120():
    bad = []
    for rel, n_lines, funcs in _lengths():
        if n_lines > MAX_FILE_LINES and rel not in LONG_FILES:
            bad.append(f"{rel}: {n_lines} lines (limit {MAX_FILE_LINES})")
        bad += [f"{rel}: {name}() {n} lines (limit {MAX_FUNCTION_LINES})" for name, n in funcs if n > MAX_FUNCTION_LINES]
    assert not bad, "\n".join(bad)


def test_no_part_imports_bench():
    """Parts do not know they are timed: only bench/ and tools/ import the benchmarks."""
    edges = import_edges(package_modules(PKG))
    bad = [f"{a} -> {b}" for a, targets in edges.items() for b, _ in targets
           if part_of(b) == "bench" and part_of(a) not in ("bench", "tools")]
    assert not bad, bad


def test_error_types_have_one_home():
    from opencood_radar import errors

    defined = []
    for mod, path in package_modules(PKG).items():
        if mod == "opencood_radar.errors":
            continue
        with open(path, encoding="utf-8") as fh:
            tree = ast.parse(fh.read())
        defined += [f"{mod}: {n.name}" for n in tree.body if isinstance(n, ast.ClassDef) and n.name.endswith("Error")]
    assert not defined, f"error types defined outside opencood_radar/errors.py: {defined}"
    assert issubclass(errors.ModelConfigError, errors.ConfigError)


@pytest.mark.parametrize("part", sorted(LAYER))
def test_every_layer_part_exists_or_is_root(part):
    assert part in ("__init__", "__main__") or os.path.exists(os.path.join(PKG, part)) or \
        os.path.exists(os.path.join(PKG, part + ".py")), f"LAYERS names '{part}', which is not in the package"
