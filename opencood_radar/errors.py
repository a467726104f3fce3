"""The package's error types, in one place, imported by every part.

Every error the package raises on bad input derives from :class:`OpencoodRadarError` and from the
built-in type a caller would naturally catch (``ValueError`` for bad values, ``KeyError`` for unknown
registry names, ``FileNotFoundError`` for missing files), so both ``except OpencoodRadarError`` and
``except ValueError`` keep working. Messages name the file and/or key and say what was expected.

Import them from here: the 0.x redesign removed the old re-exports (``opencood_radar.config.ConfigError``,
``opencood_radar.models.vfe.args.ModelConfigError`` ...).
"""
from __future__ import annotations

__all__ = [
    "OpencoodRadarError",
    "ConfigError", "ConfigKeyError", "ModelConfigError", "TrainConfigError", "PostprocessConfigError",
    "RegistryError",
    "DataError", "CorruptFileError", "CorruptFrameError", "MissingRadar", "TruckScenesError",
    "SimulationError", "TruckScenesWriterError", "ConvertError", "CheckpointError", "RunLockedError",
    "OutputNotWritableError",
]


class OpencoodRadarError(Exception):
    """Base class of every error this package raises on bad input or state."""


# ---------------------------------------------------------------- configuration (hypes YAML)
class ConfigError(OpencoodRadarError, ValueError):
    """A hypes YAML is missing a key or has a value of the wrong type/shape (message: file, key path, expected)."""


class ConfigKeyError(ConfigError, KeyError):
    """A dotted hypes key (``a.b.c``) that is not there (message: where, the key, which part is missing)."""

    def __str__(self) -> str:  # KeyError quotes its message; keep it readable
        return str(self.args[0]) if self.args else ""


class ModelConfigError(ConfigError):
    """A model/loss config section has a missing, unknown or ill-typed key (message names it)."""


class TrainConfigError(ConfigError):
    """A hypes key the trainer reads is missing or malformed (message: ``file: key.path: expected ..., got ...``)."""


class PostprocessConfigError(ConfigError):
    """Bad ``postprocess`` section; the message names the key and what was expected."""


# ---------------------------------------------------------------- registries
class RegistryError(OpencoodRadarError, KeyError):
    """Unknown name in a registry; the message lists the registered names."""

    def __str__(self) -> str:  # KeyError quotes its message; keep it readable
        return str(self.args[0]) if self.args else ""


# ---------------------------------------------------------------- data
class DataError(OpencoodRadarError, ValueError):
    """A dataset file or folder is unusable; the message names the path and what was expected."""


class CorruptFileError(DataError):
    """A data file exists but cannot be parsed; the message names the path."""


class CorruptFrameError(DataError):
    """A frame's LiDAR file (weather converter input) cannot be parsed; the message names the path."""


class MissingRadar(OpencoodRadarError, FileNotFoundError):
    """No radar file for this CAV at this timestamp."""


class TruckScenesError(DataError):
    """MAN TruckScenes data or devkit problem (message names the table / token / file)."""


class ConvertError(DataError):
    """The weather converter refuses its source / destination (message says why)."""


# ---------------------------------------------------------------- writers
class SimulationError(OpencoodRadarError, ValueError):
    """The simulator was asked for something it cannot write (message names the argument or path)."""


class TruckScenesWriterError(SimulationError):
    """The tiny TruckScenes-format writer was given bad arguments."""


# ---------------------------------------------------------------- training state
class CheckpointError(OpencoodRadarError, ValueError):
    """A checkpoint or train-state file is unreadable, unsafe or does not fit (message names the file)."""


class RunLockedError(OpencoodRadarError, RuntimeError):
    """A run folder is in use by another trainer (its lock file names the owner's pid and host)."""


class OutputNotWritableError(OpencoodRadarError, PermissionError):
    """An output folder cannot be written (checked before the work starts; the message names it)."""


# ---------------------------------------------------------------- command line
class UsageError(OpencoodRadarError, ValueError):
    """A command-line value a command refuses (message: the flag and what was expected); the CLI exits 2."""


# ---------------------------------------------------------------- extension contracts
class ContractError(OpencoodRadarError, AssertionError):
    """A plug-in (e.g. a fuser) breaks its written contract; ``invariant`` names the broken rule."""

    def __init__(self, invariant: str, message: str):
        super().__init__(f"{invariant}: {message}")
        self.invariant = invariant
