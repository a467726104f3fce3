"""Index of an OPV2V-R split folder: scenarios, CAVs (ego first), timestamps (docs/design.md layout)."""
from __future__ import annotations

import os
import re
from dataclasses import dataclass, field
from typing import Dict, List

from opencood_radar.data.frame_yaml import clear_yaml_memo, load_yaml_text, read_frame_yaml  # noqa: F401 (re-export)

_TS = re.compile(r"^(\d+)\.yaml$")


def _cav_sort_key(name: str):
    """Cav folders sorted as strings, negative ids (road-side units) last (HOST_FACTS §4)."""
    return (name.startswith("-"), name)


@dataclass
class Scenario:
    name: str
    path: str
    cavs: List[str]  # ego first
    timestamps: List[str]  # sorted, from the ego folder
    cav_ts: Dict[str, set] = field(default_factory=dict)

    def cav_dir(self, cav: str) -> str:
        return os.path.join(self.path, cav)

    def has(self, cav: str, ts: str) -> bool:
        return ts in self.cav_ts.get(cav, ())


def index_split(split_dir: str) -> List[Scenario]:
    """Scan ``<root>/<split>``: every sub-folder with at least one CAV folder holding ``<ts>.yaml``."""
    if not os.path.isdir(split_dir):
        raise FileNotFoundError(f"{split_dir}: dataset split folder not found (root_dir / validate_dir / test_dir)")
    out = []
    for scen in sorted(os.listdir(split_dir)):
        spath = os.path.join(split_dir, scen)
        if not os.path.isdir(spath):
            continue
        cavs, cav_ts = [], {}
        for cav in sorted(os.listdir(spath), key=_cav_sort_key):
            cpath = os.path.join(spath, cav)
            if not os.path.isdir(cpath):
                continue
            ts = {m.group(1) for m in (_TS.match(f) for f in os.listdir(cpath)) if m}
            if ts:
                cavs.append(cav)
                cav_ts[cav] = ts
        if not cavs:
            continue
        out.append(Scenario(scen, spath, cavs, sorted(cav_ts[cavs[0]]), cav_ts))
    if not out:
        raise FileNotFoundError(f"{split_dir}: no scenario with <cav_id>/<ts>.yaml frames found")
    return out
