"""What a conversion reports: one :class:`Change` row per key (status, our key, source key, value, why), the
:class:`Conversion` result with its markdown table, and the converted YAML's text."""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any, List


from opencood_radar.config.load import dump_hypes
from opencood_radar.utils.safe_yaml import dump_yaml

STATUSES = ("kept", "moved", "changed", "derived", "added", "dropped", "unknown")



@dataclass
class Change:
    status: str
    key: str  # our key (for dropped / unknown: the source key)
    source: str  # the source key ('' for added)
    value: Any
    reason: str = ""
    #: how this row makes the model differ from what the source's code does ("" = it does not)
    effect: str = ""
    #: the option that asked for the change (e.g. "--scale tiny"); such rows are listed apart, not refused
    asked: str = ""


@dataclass
class Conversion:
    """Result of :func:`convert_hypes`."""

    hypes: dict
    changes: List[Change]
    variant: str
    source_family: str
    template: str
    warnings: List[str] = field(default_factory=list)
    #: lines written as comments at the top of the converted YAML (what the user must still do)
    notes: List[str] = field(default_factory=list)

    def effects(self, asked: bool = False) -> List[Change]:
        """Rows that change what the model does compared with the source's code (``asked``: those an option of
        the command asked for, else the others)."""
        return [c for c in self.changes if c.effect and bool(c.asked) == asked]

    def effects_text(self) -> str:
        """The report's first section: every change of what the model does, one line each."""
        rows = self.effects()
        out = [f"## Changes what the model does ({len(rows)})"]
        out += [f"- {c.key}: {c.effect}" for c in rows] or [
            "none: every key the variant does not define does what the source's code does"]
        asked = self.effects(asked=True)
        if asked:
            out += ["", f"## Asked for by the command ({len(asked)})"]
            out += [f"- {c.key}: {c.effect} ({c.asked})" for c in asked]
        if self.notes:
            out += ["", "## Before training"] + [f"- {n}" for n in self.notes]
        return "\n".join(out)

    def by_status(self, status: str) -> List[Change]:
        return [c for c in self.changes if c.status == status]

    def table(self, show_kept: bool = False, width: int = 60) -> str:
        """Markdown table of every change (``kept`` rows only with ``show_kept``) and a count line."""
        rows = [c for c in self.changes if show_kept or c.status != "kept"]
        order = {s: i for i, s in enumerate(STATUSES)}
        rows.sort(key=lambda c: (order[c.status], c.key))

        def cell(v: Any) -> str:
            s = v if isinstance(v, str) and v == "" else _short(v)
            s = str(s).replace("|", "\\|")
            return s if len(s) <= width else s[: width - 3] + "..."

        out = [self.effects_text(), "", "## Every key", "",
               "| status | our key | source key | value | why |", "|---|---|---|---|---|"]
        for c in rows:
            why = f"{c.reason} **changes the model:** {c.effect}" if c.effect and not c.asked else c.reason
            out.append(f"| {c.status} | {c.key} | {c.source or '-'} | {cell(c.value)} | {why.strip()} |")
        counts = ", ".join(f"{s} {len(self.by_status(s))}" for s in STATUSES)
        out.append("")
        out.append(f"{self.variant} from a {self.source_family} file, template {self.template}: {counts}")
        for w in self.warnings:
            out.append(f"warning: {w}")
        return "\n".join(out)


def _short(v: Any) -> str:
    if isinstance(v, str):
        return v
    return dump_yaml(v, default_flow_style=True, width=10_000).strip().removesuffix("...").strip()



def conversion_text(conv: Conversion, src_path: str) -> str:
    """The converted YAML with a header saying where it came from."""
    head = (f"# {conv.variant} hypes converted by `opencood-radar hypes convert` from {os.path.basename(src_path)}\n"
            f"# (a {conv.source_family} file) over our template {conv.template}; review the dropped / unknown rows\n"
            "# of the conversion table before training.\n")
    for n in conv.effects():
        head += f"# CHANGES THE MODEL: {n.key}: {n.effect}\n"
    for n in conv.notes:
        head += f"# BEFORE TRAINING: {n}\n"
    return head + dump_hypes(conv.hypes)
