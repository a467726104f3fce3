"""Named columns of the radar point arrays: the one place where a radar column index comes from.

Two layouts exist:

* :data:`RADAR_FEATURES` -- the per-point radar feature vector the dataset builds and the models read
  (``radar_point_features`` output, ``processed_radar.voxel_features``): Eq. (4) ``f = (x, y, z, v)`` with
  Eq. (3) ``v = (v_rel, v_r, v_rx, v_ry)``, plus the time lag ``dt`` of aggregated history points.
* :data:`RADAR_SCAN_FIELDS` -- the raw scan a radar reader returns (``RadarScan.points``):
  ``x, y, z`` and the 4th value as stored (a relative radial speed in m/s, or a 0/1 dynamic flag, see
  ``RadarScan.velocity_encoding``).

Code never writes ``[:, 4]`` or ``8`` for these arrays: it asks :func:`radar_columns` (read at call time,
so a changed order reaches every part) for ``cols["v_r"]``, ``cols.xyz``, ``cols.dim`` ...

The first three feature columns must be ``x, y, z`` in that order: the voxeliser, the pillar scatter and
the LiDAR branch share the "xyz first" point-cloud convention. Every other column may be anywhere.
"""
from __future__ import annotations

from typing import Dict, Iterable, List, Sequence, Tuple

import numpy as np

#: Radar point feature layout (Eq. (3)-(4) plus the time lag), in the order the arrays hold them.
RADAR_FEATURES: Tuple[str, ...] = ("x", "y", "z", "v_rel", "v_r", "v_rx", "v_ry", "dt")

#: The columns every consumer needs; a layout must contain each exactly once.
REQUIRED_FEATURES = frozenset(("x", "y", "z", "v_rel", "v_r", "v_rx", "v_ry", "dt"))

#: Velocity columns forming ``v`` of Eq. (3), in the order Eq. (3) lists them.
VELOCITY_FEATURES: Tuple[str, ...] = ("v_rel", "v_r", "v_rx", "v_ry")

#: Raw radar scan layout returned by the readers (``RadarScan.points``).
RADAR_SCAN_FIELDS: Tuple[str, ...] = ("x", "y", "z", "v_rel")


class RadarColumns:
    """Column indices of one radar layout, by name.

    ``cols["v_r"]`` -> int, ``cols.idx("v_rx", "v_ry")`` -> list, ``cols.xyz`` -> [ix, iy, iz],
    ``cols.velocity`` -> the Eq. (3) columns, ``cols.dim`` -> width, ``cols.assemble(x=..., ...)`` -> array.
    """

    def __init__(self, names: Sequence[str], required: Iterable[str] = (), where: str = "RADAR_FEATURES"):
        names = tuple(str(n) for n in names)
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"{where}: duplicate column name(s) {dup} in {names}")
        missing = sorted(set(required) - set(names))
        if missing:
            raise ValueError(f"{where}: missing column(s) {missing}; got {names}")
        if names[:3] != ("x", "y", "z"):
            raise ValueError(f"{where}: the first three columns must be ('x', 'y', 'z') (voxeliser / scatter "
                             f"convention), got {names}")
        self.names = names
        self.where = where
        self._index: Dict[str, int] = {n: i for i, n in enumerate(names)}

    # ------------------------------------------------------------------ lookup
    def __getitem__(self, name: str) -> int:
        try:
            return self._index[name]
        except KeyError:
            raise KeyError(f"{self.where} {self.names} has no column {name!r}") from None

    def __contains__(self, name: str) -> bool:
        return name in self._index

    def __len__(self) -> int:
        return len(self.names)

    def __iter__(self):
        return iter(self.names)

    def __eq__(self, other) -> bool:
        return isinstance(other, RadarColumns) and other.names == self.names

    def __hash__(self) -> int:
        return hash(self.names)

    def __repr__(self) -> str:
        return f"RadarColumns({self.names})"

    @property
    def dim(self) -> int:
        return len(self.names)

    def idx(self, *names: str) -> List[int]:
        return [self[n] for n in names]

    @property
    def xyz(self) -> List[int]:
        return self.idx("x", "y", "z")

    @property
    def velocity(self) -> List[int]:
        """Indices of ``v = (v_rel, v_r, v_rx, v_ry)`` (Eq. (3)) in that order."""
        return self.idx(*VELOCITY_FEATURES)

    # ------------------------------------------------------------------ building
    def assemble(self, n: int, dtype=np.float32, **columns) -> np.ndarray:
        """(n, dim) array with ``columns[name]`` (scalar or (n,)) placed at each name's index.

        Every column of the layout must be given (a missing one is an error, never a silent zero).
        """
        missing = [c for c in self.names if c not in columns]
        extra = [c for c in columns if c not in self._index]
        if missing or extra:
            raise ValueError(f"{self.where}.assemble: missing {missing}, unknown {extra}; layout {self.names}")
        out = np.empty((int(n), self.dim), dtype=dtype)
        for name, val in columns.items():
            out[:, self._index[name]] = val
        return out

    def assemble_torch(self, ref, **columns):
        """Torch version of :meth:`assemble`: columns are (n,) tensors (or scalars); dtype/device of ``ref``."""
        import torch

        missing = [c for c in self.names if c not in columns]
        extra = [c for c in columns if c not in self._index]
        if missing or extra:
            raise ValueError(f"{self.where}.assemble_torch: missing {missing}, unknown {extra}; layout {self.names}")
        n = ref.shape[0]
        cols = []
        for name in self.names:
            v = torch.as_tensor(columns[name], dtype=ref.dtype, device=ref.device)
            cols.append(v.expand(n) if v.dim() == 0 else v.reshape(n))
        return torch.stack(cols, dim=1)


_CACHE: Dict[Tuple[str, ...], RadarColumns] = {}


def radar_columns() -> RadarColumns:
    """Columns of the current :data:`RADAR_FEATURES` (read at call time, cached per order)."""
    names = tuple(RADAR_FEATURES)
    cols = _CACHE.get(names)
    if cols is None:
        cols = _CACHE[names] = RadarColumns(names, REQUIRED_FEATURES, "RADAR_FEATURES")
    return cols


def radar_feature_dim() -> int:
    """Width of the radar feature arrays (``len(RADAR_FEATURES)``)."""
    return radar_columns().dim


def col(name: str) -> int:
    """Index of feature ``name`` in :data:`RADAR_FEATURES` (``col('v_r')``)."""
    return radar_columns()[name]


def scan_columns() -> RadarColumns:
    """Columns of the raw scan layout :data:`RADAR_SCAN_FIELDS` (``RadarScan.points``)."""
    names = tuple(RADAR_SCAN_FIELDS)
    key = ("__scan__",) + names
    cols = _CACHE.get(key)
    if cols is None:
        cols = _CACHE[key] = RadarColumns(names, ("x", "y", "z", "v_rel"), "RADAR_SCAN_FIELDS")
    return cols


# ------------------------------------------------------------------------------------------------ hypes ``radar:``
#: hypes ``radar`` keys the readers understand; ``module``: a user's module imported first, whose
#: ``@RADAR_READERS.register`` adds a format
RADAR_READER_KEYS: Tuple[str, ...] = ("format", "points_frame", "velocity_field", "num_sensors", "velocity_encoding",
                                      "max_abs_doppler", "module")
#: hypes ``radar`` keys the cooperative dataset reads itself (ego velocity, history, dynamic threshold, lever arm)
RADAR_DATASET_KEYS: Tuple[str, ...] = ("dynamic_eps", "history_frames", "frame_dt", "ego_velocity",
                                       "history_compensation", "lever_arm")
#: every key of the hypes ``radar`` section of the cooperative dataset: the one list
RADAR_SECTION_KEYS: Tuple[str, ...] = RADAR_READER_KEYS + RADAR_DATASET_KEYS
