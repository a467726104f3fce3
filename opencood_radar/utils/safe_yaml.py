"""Bounded YAML reading: every YAML the package reads (hypes, a run folder's files, frame yamls) goes through here.

A YAML alias expands to a shared node, so a few hundred bytes (``a: &a [x, x, ...]``, ``b: &b [*a, *a, ...]``,
...) describe 10^8 leaves; whatever walks the result afterwards (a deep copy, a dump, a validation) hangs and
grows to gigabytes. :func:`load_text` therefore composes the node graph first (linear in the text), counts the
nodes the document would have with every alias expanded (memoised per shared node, so counting is linear too) and
refuses a document whose count passes :data:`MAX_NODES`, or whose text passes :data:`MAX_BYTES`, or that refers
to itself, with one line naming the file. Only then is the document constructed.
"""
from __future__ import annotations

import os
import stat
from typing import Any, Optional, Type

import yaml

from opencood_radar.errors import ConfigError

#: largest YAML document read (bytes); an OPV2V frame yaml is ~10-200 kB, a hypes file ~10 kB
MAX_BYTES = 16 * 1024 * 1024
#: most nodes a document may have with its aliases expanded (a frame yaml with 200 vehicles has ~10^4)
MAX_NODES = 2_000_000


def expanded_nodes(node, limit: int, source: str, error: Type[Exception] = ConfigError) -> int:
    """Nodes of ``node`` with aliases expanded; raises ``error`` naming ``source`` past ``limit`` or on a
    document that contains itself (a recursive alias)."""
    memo: dict = {}

    def count(n) -> int:
        key = id(n)
        if key in memo:
            c = memo[key]
            if c is None:
                raise error(f"{source}: YAML document refers to itself (recursive alias); refused")
            return c
        memo[key] = None
        c = 1
        if isinstance(n, yaml.SequenceNode):
            for v in n.value:
                c += count(v)
                if c > limit:
                    break
        elif isinstance(n, yaml.MappingNode):
            for k, v in n.value:
                c += count(k) + count(v)
                if c > limit:
                    break
        if c > limit:
            raise error(f"{source}: YAML document expands to more than {limit:,} nodes (aliases expanded); "
                        f"refused (an alias bomb?)")
        memo[key] = c
        return c

    try:
        return count(node)
    except RecursionError:
        raise error(f"{source}: YAML document nested too deeply; refused") from None


def check_text_size(text, source: str, error: Type[Exception] = ConfigError, max_bytes: Optional[int] = None) -> None:
    limit = MAX_BYTES if max_bytes is None else max_bytes
    if len(text) > limit:
        raise error(f"{source}: YAML document of {len(text):,} bytes is over the {limit:,}-byte limit; refused")


def compose_checked(loader, source: str, error: Type[Exception] = ConfigError, max_nodes: Optional[int] = None):
    """The single document node of ``loader`` (None for an empty stream), its expanded size checked."""
    try:
        node = loader.get_single_node()
    except RecursionError:
        raise error(f"{source}: YAML document nested too deeply; refused") from None
    if node is not None:
        expanded_nodes(node, MAX_NODES if max_nodes is None else max_nodes, source, error)
    return node


def load_text(text: str, source: str = "<yaml>", loader: Type = yaml.SafeLoader,
              error: Type[Exception] = ConfigError, max_bytes: Optional[int] = None,
              max_nodes: Optional[int] = None) -> Any:
    """``yaml.load(text, Loader=loader)`` with the size and expansion limits (``loader`` must be a safe loader).
    YAML syntax errors propagate as ``yaml.YAMLError``; limit violations raise ``error`` naming ``source``."""
    check_text_size(text, source, error, max_bytes)
    ld = loader(text)
    try:
        node = compose_checked(ld, source, error, max_nodes)
        if node is None:
            return None
        return ld.construct_document(node)
    finally:
        ld.dispose()


def read_regular_text(path: str, error: Type[Exception] = ConfigError, what: str = "YAML file",
                      max_bytes: Optional[int] = None) -> str:
    """The text of ``path`` after checking it is a regular file (a FIFO would block forever, a directory
    raises ``IsADirectoryError``) no larger than the limit; ``FileNotFoundError`` when it is missing."""
    limit = MAX_BYTES if max_bytes is None else max_bytes
    path = os.fspath(path)
    st = os.stat(path)  # FileNotFoundError propagates
    if not stat.S_ISREG(st.st_mode):
        raise error(f"{path}: expected a regular {what}, found a {describe_mode(st.st_mode)}; refused")
    if st.st_size > limit:
        raise error(f"{path}: {what} of {st.st_size:,} bytes is over the {limit:,}-byte limit; refused")
    try:
        with open(path, "r", encoding="utf-8") as fh:
            text = fh.read(limit + 1)
    except UnicodeDecodeError as exc:
        raise error(f"{path}: {what} is not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    check_text_size(text, path, error, limit)
    return text


def load_file(path: str, loader: Type = yaml.SafeLoader, error: Type[Exception] = ConfigError) -> Any:
    """A YAML file read with :func:`read_regular_text` and :func:`load_text`; syntax errors become ``error``."""
    text = read_regular_text(path, error)
    try:
        return load_text(text, os.fspath(path), loader, error)
    except yaml.YAMLError as exc:
        raise error(f"{os.fspath(path)}: not valid YAML: {exc}") from exc


def describe_mode(mode: int) -> str:
    for test, name in ((stat.S_ISDIR, "directory"), (stat.S_ISFIFO, "FIFO (named pipe)"),
                       (stat.S_ISSOCK, "socket"), (stat.S_ISCHR, "character device"),
                       (stat.S_ISBLK, "block device")):
        if test(mode):
            return name
    return "non-regular file"


class PlainDumper(yaml.SafeDumper):
    """``yaml.SafeDumper`` that never writes anchors / aliases (``&id001`` / ``*id001``): an object met twice is
    written out twice, so every file we write is plain YAML a person (or another tool) reads without surprises."""

    def ignore_aliases(self, data) -> bool:  # noqa: D401 - PyYAML's hook
        return True


def dump_yaml(data: Any, stream=None, **kwargs) -> Optional[str]:
    """``yaml.safe_dump`` with :class:`PlainDumper`: the one dumper of every YAML file the package writes."""
    return yaml.dump(data, stream, Dumper=PlainDumper, **kwargs)
