"""Frame-YAML reading: a fast parser for the block-style YAML that PyYAML writes, with PyYAML's exact result.

:func:`load_yaml_text` returns what ``yaml.load(text, Loader=CSafeLoader)`` returns, faster: documents in the
subset that PyYAML's dumper writes for frame yamls are parsed line by line (scalars typed by PyYAML's own
resolver and constructors, memoised); other documents of plain mappings, sequences and null/bool/int/float/str
scalars take a lean constructor; anything else the stock loader. :func:`read_frame_yaml` reads one
``<ts>.yaml`` and validates the poses and extrinsics the pipeline uses (finite numbers of the right shape).
"""
from __future__ import annotations

import math
import re
from typing import Dict

import yaml

from opencood_radar.errors import DataError
from opencood_radar.utils import safe_yaml

_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


class _Fallback(Exception):
    """The document uses a YAML feature outside the fast path (merge keys, custom tags, recursion)."""


_SEQ, _MAP, _MERGE = "tag:yaml.org,2002:seq", "tag:yaml.org,2002:map", "tag:yaml.org,2002:merge"
_SCALAR_CONSTRUCTORS = {t: getattr(yaml.constructor.SafeConstructor, f"construct_yaml_{n}")
                        for t, n in (("tag:yaml.org,2002:null", "null"), ("tag:yaml.org,2002:bool", "bool"),
                                     ("tag:yaml.org,2002:int", "int"), ("tag:yaml.org,2002:float", "float"),
                                     ("tag:yaml.org,2002:str", "str"))}


class _MemoLoader(_LOADER):
    """The safe loader with a memo of the implicit-tag resolution (a pure function of kind, value and
    implicit flags for the safe loader, which has no path resolvers)."""

    _memo: Dict[tuple, str] = {}

    def resolve(self, kind, value, implicit):
        key = (kind, value, implicit)
        try:
            return _MemoLoader._memo[key]
        except KeyError:
            tag = super().resolve(kind, value, implicit)
            if len(_MemoLoader._memo) > 50000:
                _MemoLoader._memo.clear()
            _MemoLoader._memo[key] = tag
            return tag
        except TypeError:  # unhashable value: no memo
            return super().resolve(kind, value, implicit)


def _construct(loader, node, memo: dict):
    """Node tree -> Python objects, the result of ``SafeConstructor`` for null/bool/int/float/str scalars,
    plain sequences and mappings (aliases give the same object); anything else raises :class:`_Fallback`."""
    tag = node.tag
    if isinstance(node, yaml.ScalarNode):
        fn = _SCALAR_CONSTRUCTORS.get(tag)
        if fn is None:
            raise _Fallback(tag)
        return fn(loader, node)
    nid = id(node)
    if nid in memo:
        obj = memo[nid]
        if obj is None:  # recursive structure
            raise _Fallback("recursion")
        return obj
    memo[nid] = None
    if isinstance(node, yaml.SequenceNode) and tag == _SEQ:
        obj = [_construct(loader, v, memo) for v in node.value]
    elif isinstance(node, yaml.MappingNode) and tag == _MAP:
        obj = {}
        for k, v in node.value:
            if k.tag == _MERGE:
                raise _Fallback("merge key")
            key = _construct(loader, k, memo)
            if isinstance(key, (list, dict)):  # unhashable: let the safe loader raise its error
                raise _Fallback("unhashable key")
            obj[key] = _construct(loader, v, memo)
    else:
        raise _Fallback(tag)
    memo[nid] = obj
    return obj


_RESOLVER = yaml.resolver.Resolver()
_CONSTRUCTOR = yaml.constructor.SafeConstructor()
_SCALAR_MEMO: Dict[str, object] = {}
_INDICATORS = frozenset("-?:,[]{}#&*!|>'\"%@`")
# outside the fast subset: a character PyYAML's dumper escapes or quotes, or a structural indicator
_REJECT_CHARS = re.compile(r"[\t\r\f\v\x00-\x08\x0e-\x1f\x7f#\"'&*!|>{}%@`?\\]")
# ... or a line that starts a document / ends one, a blank line, a bare or double-spaced dash item (applied to
# "\n" + body + "\n", so every line is preceded and followed by a newline), or a trailing space
_REJECT_LINES = re.compile(r"\n(?:---|\.\.\.| *\n| *- *\n| *-  )| \n")


def _rejected(body: str) -> bool:
    """True when ``body`` (the document without its final newline) is outside the fast subset."""
    return _REJECT_CHARS.search(body) is not None or _REJECT_LINES.search("\n" + body + "\n") is not None


# decimal forms whose YAML 1.1 type is certain (PyYAML's resolver: float / int) and whose value Python's own
# float() / int() give exactly as PyYAML's constructors do (no '_', no base prefix, no leading zero of an int,
# no sexagesimal ':')
_DECIMAL_FLOAT = re.compile(r"-?[0-9]+\.[0-9]*(?:[eE][-+][0-9]+)?")
_DECIMAL_INT = re.compile(r"-?(?:0|[1-9][0-9]*)")


def _scalar(value: str):
    """One plain scalar, resolved and constructed exactly as the safe loader does (memoised; plain decimal
    floats and ints, most of a frame yaml, skip the resolver's regular-expression list)."""
    try:
        return _SCALAR_MEMO[value]
    except KeyError:
        pass
    if _DECIMAL_FLOAT.fullmatch(value):
        obj = float(value)
    elif _DECIMAL_INT.fullmatch(value):
        obj = int(value)
    else:
        tag = _RESOLVER.resolve(yaml.ScalarNode, value, (True, False))
        fn = _SCALAR_CONSTRUCTORS.get(tag)
        if fn is None:  # timestamps etc.
            raise _Fallback(tag)
        obj = fn(_CONSTRUCTOR, yaml.ScalarNode(tag, value))
    if len(_SCALAR_MEMO) > 50000:  # bounded (~10 MB)
        _SCALAR_MEMO.clear()
    _SCALAR_MEMO[value] = obj
    return obj


# a plain scalar of the fast subset: no ':' ',' '[' ']', no leading / trailing / double space, may start with
# '-' only when a non-dash, non-space follows (other indicators are rejected for the whole document)
_ITEM = r"-?[^\[\]:, \-][^\[\]:, ]*"
_FLOW = re.compile(r"\[(%s(?:, %s)*)\]" % (_ITEM, _ITEM))
_PLAIN = re.compile(r"-?[^\[\]:, \-](?:[^\[\]:,]*[^\[\]:, ])?")


def _plain_ok(v: str) -> bool:
    return _PLAIN.fullmatch(v) is not None and "  " not in v


def _inline(v: str):
    if v.startswith("["):
        m = _FLOW.fullmatch(v)
        if m is None:
            raise _Fallback("flow sequence")
        memo = _SCALAR_MEMO
        return [memo[t] if t in memo else _scalar(t) for t in m.group(1).split(", ")]
    if not _plain_ok(v):
        raise _Fallback("plain scalar")
    return _scalar(v)


def _fast_parse(text: str):
    """Parser of the block-style subset PyYAML's ``safe_dump`` writes for frame yamls (block mappings, block
    sequences, one-line flow sequences of plain scalars). Raises :class:`_Fallback` on anything else."""
    body = text[:-1] if text.endswith("\n") else text
    if not body or not body.isascii() or _rejected(body):
        raise _Fallback("outside the subset")
    lines = text.split("\n")
    if lines[-1] == "":
        lines.pop()
    ind = [len(ln) - len(ln.lstrip(" ")) for ln in lines]
    n = len(lines)

    def block(i, d):
        if lines[i].startswith("- ", d):
            return seq(i, d)
        return mapping(i, d)

    def seq(i, d):
        out = []
        while i < n and ind[i] == d and lines[i].startswith("- ", d):
            item = lines[i][d + 2:]
            if item.startswith("- ") or ": " in item or item.endswith(":"):
                raise _Fallback("nested block in sequence")
            out.append(_inline(item))
            i += 1
        return out, i

    def mapping(i, d):
        out = {}
        while i < n and ind[i] == d and not lines[i].startswith("- ", d):
            c = lines[i][d:]
            if ": " in c:
                k, v = c.split(": ", 1)
            elif c.endswith(":"):
                k, v = c[:-1], None
            else:
                raise _Fallback("not a key")
            if not _plain_ok(k):
                raise _Fallback("key")
            key = _scalar(k)
            i += 1
            if v is not None:
                out[key] = _inline(v)
            elif i < n and ind[i] > d:
                out[key], i = block(i, ind[i])
            elif i < n and ind[i] == d and lines[i].startswith("- ", d):
                out[key], i = seq(i, d)
            else:
                out[key] = _scalar("")
        return out, i

    if ind[0] != 0:
        raise _Fallback("indented document")
    obj, i = block(0, 0)
    if i != n:
        raise _Fallback("trailing lines")
    return obj


def clear_yaml_memo() -> None:
    """Empty the memos of resolved scalars and tags (they are bounded; this is for cold benchmarks)."""
    _SCALAR_MEMO.clear()
    _MemoLoader._memo.clear()


def load_yaml_text(text: str, source: str = "<frame yaml>"):
    """``yaml.load(text, Loader=CSafeLoader)`` (same result), faster: documents in the subset that PyYAML's
    dumper writes for frame yamls are parsed line by line (:func:`_fast_parse`; scalars resolved and built by
    PyYAML's own resolver and constructors); otherwise a faster constructor for documents made of plain
    mappings, sequences and null/bool/int/float/str scalars; anything else takes the stock path.

    Limits first (:mod:`opencood_radar.utils.safe_yaml`): a text over the size limit, or a document whose
    aliases expand past the node limit, is a :class:`DataError` naming ``source`` (the fast subset has no
    aliases, so its size is its text's)."""
    safe_yaml.check_text_size(text, source, DataError)
    try:
        return _fast_parse(text)
    except _Fallback:
        pass
    loader = _MemoLoader(text)
    try:
        node = safe_yaml.compose_checked(loader, source, DataError)
        if node is None:
            return None
        try:
            return _construct(loader, node, {})
        except _Fallback:
            pass
    finally:
        loader.dispose()
    return yaml.load(text, Loader=_LOADER)


#: Pose keys of a frame yaml: ``[x, y, z, roll, yaw, pitch]`` (m, deg, world) when present.
POSE_KEYS = ("lidar_pose", "true_ego_pos", "predicted_ego_pos", "radar_pose")
_SENSOR_KEY = re.compile(r"^(radar|camera)\d*$")


def _finite_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _check_pose(path: str, key: str, pose) -> None:
    if not isinstance(pose, (list, tuple)) or len(pose) != 6:
        raise DataError(f"{path}: {key}: expected [x, y, z, roll, yaw, pitch] (6 numbers), got {pose!r}")
    bad = [i for i, v in enumerate(pose) if not _finite_number(v)]
    if bad:
        raise DataError(f"{path}: {key}: expected 6 finite numbers [x, y, z, roll, yaw, pitch]; "
                        f"entry {bad[0]} is {pose[bad[0]]!r}")


_NUMBER_TYPES = frozenset((int, float))


def _check_matrix(path: str, key: str, mat, shape) -> None:
    rows, cols = shape
    if (not isinstance(mat, (list, tuple)) or len(mat) != rows
            or any(not isinstance(r, (list, tuple)) or len(r) != cols for r in mat)):
        raise DataError(f"{path}: {key}: expected a {rows}x{cols} matrix (list of {rows} rows of {cols} numbers)")
    if all(type(v) in _NUMBER_TYPES and math.isfinite(v) for r in mat for v in r):
        return  # the common case in one pass; otherwise the entry-by-entry check names the first bad entry
    for i, r in enumerate(mat):
        for j, v in enumerate(r):
            if not _finite_number(v):
                raise DataError(f"{path}: {key}: expected finite numbers; entry [{i}][{j}] is {v!r}")


def validate_frame(path: str, data) -> dict:
    """Check the parts of a frame yaml the pipeline computes with; raises :class:`DataError` naming the file
    and key. ``lidar_pose`` is required; ``true_ego_pos``, ``predicted_ego_pos``, ``radar_pose`` (when
    present) must be 6 finite numbers; ``ego_speed`` a finite number; every ``radar<i>`` / ``camera<i>``
    section's ``extrinsic`` a finite 4x4 matrix, ``intrinsic`` a finite 3x3 and ``cords`` a finite pose."""
    if not isinstance(data, dict) or "lidar_pose" not in data:
        raise DataError(f"{path}: frame yaml must be a mapping with at least 'lidar_pose'; got {type(data).__name__}")
    for key in POSE_KEYS:
        if key in data:
            _check_pose(path, key, data[key])
    if "ego_speed" in data and data["ego_speed"] is not None and not _finite_number(data["ego_speed"]):
        raise DataError(f"{path}: ego_speed: expected a finite number (km/h), got {data['ego_speed']!r}")
    for key, sec in data.items():
        if isinstance(key, str) and isinstance(sec, dict) and _SENSOR_KEY.match(key):
            if "extrinsic" in sec:
                _check_matrix(path, f"{key}.extrinsic", sec["extrinsic"], (4, 4))
            if "intrinsic" in sec:
                _check_matrix(path, f"{key}.intrinsic", sec["intrinsic"], (3, 3))
            if "cords" in sec:
                _check_pose(path, f"{key}.cords", sec["cords"])
    return data


def read_frame_yaml(path: str) -> dict:
    """Per-frame metadata; a missing file raises ``FileNotFoundError``, a malformed one :class:`DataError`
    naming the path (and the key, for a bad pose or extrinsic: :func:`validate_frame`)."""
    try:
        data = load_yaml_text(safe_yaml.read_regular_text(path, DataError, "frame yaml"), path)
    except (FileNotFoundError, DataError):
        raise
    except Exception as exc:
        raise DataError(f"{path}: cannot parse frame yaml ({type(exc).__name__}: {exc})") from exc
    return validate_frame(path, data)


# a top-level key (column 0), searched in "\n" + text: every match starts at a newline, which the regular-expression
# engine rejects at once elsewhere (a multi-line "^" is tried at every position)
_TOP_KEY = re.compile(r"\n([A-Za-z_][A-Za-z0-9_]*):")


def read_frame_yaml_keys(path: str, keep, keep_prefixes=("radar",)) -> dict:
    """The top-level entries ``keep`` (and those starting with ``keep_prefixes``) of a frame yaml, without
    parsing the rest (the ``vehicles`` section is most of a frame yaml and of its parse time).

    The text is cut into its top-level blocks (a line ``key:`` at column 0 starts one); only the kept blocks are
    parsed and validated. Anything this cannot do exactly (no top-level block structure, an alias defined in a
    dropped block, a parse error) falls back to the full :func:`read_frame_yaml`, so the result always equals
    ``{k: v for k, v in read_frame_yaml(path).items() if kept(k)}``."""
    keep = set(keep)

    def kept(k) -> bool:
        return isinstance(k, str) and (k in keep or k.startswith(tuple(keep_prefixes)))

    def full() -> dict:
        return {k: v for k, v in read_frame_yaml(path).items() if kept(k)}

    text = safe_yaml.read_regular_text(path, DataError, "frame yaml")  # regular file, size limit
    starts = [(m.start(), m.group(1)) for m in _TOP_KEY.finditer("\n" + text)]
    if not starts or text[: starts[0][0]].strip(" \n-") or "*" in text and "&" in text:
        return full()  # a document header, flow style or aliases: take the exact path
    parts = []
    for (a, key), nxt in zip(starts, starts[1:] + [(len(text), None)]):
        if kept(key):
            parts.append(text[a: nxt[0]])
    if not parts:
        return full()
    try:
        data = load_yaml_text("".join(parts), path)
    except Exception:
        return full()
    if not isinstance(data, dict) or not all(kept(k) for k in data):
        return full()
    if "lidar_pose" not in data:
        return full()  # validate_frame's error for a missing lidar_pose comes from the full read
    return validate_frame(path, data)
