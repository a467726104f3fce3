"""Mixed-sensor fleets: which sensors each agent of a sample carries (hypes ``fleet:``, docs/data.md)."""
from __future__ import annotations

from typing import Optional

import numpy as np

from opencood_radar.errors import ConfigError

#: keys of the hypes ``fleet:`` section (docs/data.md, "Mixed-sensor fleets")
FLEET_KEYS = ("draw", "seed", "default", "rsu", "random", "agents")
#: the modalities a fleet entry may switch per agent
FLEET_MODALITIES = ("lidar", "radar")
FLEET_DRAWS = ("sample", "agent")


def _fleet_error(source: str, key: str, expected: str, got) -> ConfigError:
    return ConfigError(f"{source}: {key}: expected {expected}, got {got!r}")


def _fleet_unknown(source: str, where: str, bad, allowed) -> ConfigError:
    import difflib

    k = sorted(str(b) for b in bad)[0]
    close = difflib.get_close_matches(k, list(allowed), n=1, cutoff=0.6)
    hint = f"did you mean {close[0]!r}? " if close else ""
    return ConfigError(f"{source}: {where}.{k}: unknown key; {hint}expected one of {list(allowed)}")


class FleetSpec:
    """Which sensors each agent of a sample carries, from the hypes ``fleet:`` section.

    ``fleet`` keys (all optional; every key checked, a typo is a :class:`ConfigError` naming it):

    * ``default: {lidar: bool, radar: bool}`` -- a vehicle not otherwise covered (default: both true);
    * ``rsu: {lidar: bool, radar: bool}`` -- road-side units (negative agent id or ``RSU: true`` in the
      frame yaml; default ``{lidar: true, radar: false}``: LiDAR only);
    * ``random: {lidar: p, radar: p}`` -- a vehicle carries the sensor with probability ``p`` in [0, 1]
      (overrides ``default`` for the modalities it names; RSUs follow ``rsu``);
    * ``agents: {<agent id> | ego: {lidar: bool, radar: bool}}`` -- fixed per agent (the folder name, e.g.
      ``'641'`` or ``'-1'``; ``ego``: whichever agent is the ego of the sample); beats every rule above;
    * ``draw: sample | agent`` -- ``sample`` (default): the random draws are made per sample (seeded by
      ``seed``, the scenario, the frame index and the agent id: the same sample always gets the same fleet);
      ``agent``: one draw per agent and scenario (a vehicle keeps its sensors over the scenario's frames);
    * ``seed: int`` (default 0).

    A sensor switched off in ``modality`` stays off whatever the fleet says. The result of
    :meth:`assign` is a dict ``{lidar: bool, radar: bool}``.
    """

    def __init__(self, cfg: Optional[dict], source: str = "hypes"):
        self.source = source
        self.given = cfg is not None
        cfg = {} if cfg is None else cfg
        if not isinstance(cfg, dict):
            raise _fleet_error(source, "fleet", "a mapping with keys " + ", ".join(FLEET_KEYS), cfg)
        bad = set(cfg) - set(FLEET_KEYS)
        if bad:
            raise _fleet_unknown(source, "fleet", bad, FLEET_KEYS)
        self.draw = cfg.get("draw", "sample")
        if self.draw not in FLEET_DRAWS:
            raise _fleet_error(source, "fleet.draw", f"one of {list(FLEET_DRAWS)}", self.draw)
        seed = cfg.get("seed", 0)
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise _fleet_error(source, "fleet.seed", "a non-negative integer", seed)
        self.seed = int(seed)
        self.default = self._switches(cfg.get("default"), "fleet.default", {"lidar": True, "radar": True})
        self.rsu = self._switches(cfg.get("rsu"), "fleet.rsu", {"lidar": True, "radar": False})
        self.random = {}
        rnd = cfg.get("random")
        if rnd is not None:
            if not isinstance(rnd, dict):
                raise _fleet_error(source, "fleet.random", "a mapping {lidar: p, radar: p}", rnd)
            bad = set(rnd) - set(FLEET_MODALITIES)
            if bad:
                raise _fleet_unknown(source, "fleet.random", bad, FLEET_MODALITIES)
            for k, v in rnd.items():
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 <= float(v) <= 1.0:
                    raise _fleet_error(source, f"fleet.random.{k}", "a probability in [0, 1]", v)
                self.random[k] = float(v)
        agents = cfg.get("agents") or {}
        if not isinstance(agents, dict):
            raise _fleet_error(source, "fleet.agents", "a mapping {agent id: {lidar: bool, radar: bool}}", agents)
        self.agents = {str(k): self._switches(v, f"fleet.agents.{k}", None) for k, v in agents.items()}

    def _switches(self, sec, where: str, base: Optional[dict]) -> dict:
        """``{lidar: bool, radar: bool}`` of one entry (keys it leaves out: ``base``'s, or unset with None)."""
        out = dict(base or {})
        if sec is None:
            return out
        if not isinstance(sec, dict):
            raise _fleet_error(self.source, where, "a mapping {lidar: true|false, radar: true|false}", sec)
        bad = set(sec) - set(FLEET_MODALITIES)
        if bad:
            if "camera" in bad:
                raise ConfigError(f"{self.source}: {where}.camera: per-agent camera switches are not supported; "
                                  f"a fleet entry takes {list(FLEET_MODALITIES)}")
            raise _fleet_unknown(self.source, where, bad, FLEET_MODALITIES)
        for k, v in sec.items():
            if not isinstance(v, bool):
                raise _fleet_error(self.source, f"{where}.{k}", "a boolean true / false", v)
            out[k] = v
        return out

    def _rng(self, scenario: str, sample_idx: int, agent_id: str) -> np.random.Generator:
        import zlib

        words = [self.seed, zlib.crc32(str(scenario).encode()), zlib.crc32(str(agent_id).encode())]
        if self.draw == "sample":
            words.append(int(sample_idx))
        return np.random.default_rng(words)

    def assign(self, agent_id: str, is_ego: bool, is_rsu: bool, scenario: str = "", sample_idx: int = 0) -> dict:
        """``{lidar: bool, radar: bool}`` of one agent of a sample (before the ``modality`` switches)."""
        if is_rsu:
            out = dict(self.rsu)
        else:
            out = dict(self.default)
            if self.random:
                rng = self._rng(scenario, sample_idx, agent_id)
                for k in FLEET_MODALITIES:  # fixed order: one uniform per modality, same stream every time
                    u = rng.random()
                    if k in self.random:
                        out[k] = bool(u < self.random[k])
        for key in (("ego",) if is_ego else ()) + (str(agent_id),):
            out.update(self.agents.get(key, {}))
        return out


def check_fleet(cfg, source: str = "hypes") -> None:
    """Validate a hypes ``fleet:`` section (ConfigError naming the key); for config validators."""
    FleetSpec(cfg, source)
