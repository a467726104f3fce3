"""Validation of hypes dicts: the one section-key checker, the one dotted-path get/set, the common sections.

* :func:`check_keys` -- every ``section: {key: ...}`` checker of the package calls it (model parts through
  :func:`opencood_radar.config.model_args.check_args`, datasets, the post-processor); one message form,
  errors of the :class:`~opencood_radar.errors.ConfigError` family.
* :func:`get_dotted` / :func:`set_dotted` / :func:`has_dotted` / :func:`delete_dotted` / :func:`dotted_leaves`
  -- ``'a.b.c'`` paths into nested dicts (the converter, the reproduction overrides, scripts).
* :func:`validate_hypes` -- the sections every pipeline needs (errors name the file and the key path, e.g.
  ``hypes_yaml/x.yaml: preprocess.args.voxel_size: expected 3 numbers, got 2``).
"""
from __future__ import annotations

import copy
import difflib
import math
from collections.abc import Mapping
from numbers import Number
from typing import Any, Dict, Iterable, Optional, Type

import numpy as np

from opencood_radar.config.fleet import check_fleet
from opencood_radar.errors import ConfigError, ConfigKeyError


# --------------------------------------------------------------------------------------------
# the one section-key checker
# --------------------------------------------------------------------------------------------
def check_keys(section: Any, allowed: Iterable[str], where: str, required: Iterable[str] = (), *,
               error: Type[ConfigError] = ConfigError, allow_none: bool = True) -> dict:
    """Return ``dict(section)`` after checking that every key is allowed and every required key present.

    ``where`` names the section (e.g. ``"model.args.pillar_vfe"``) and starts every message; ``error`` is the
    :class:`ConfigError` subclass raised (``ModelConfigError`` for model parts, ``PostprocessConfigError`` ...).
    ``None`` reads as ``{}`` unless ``allow_none=False``.
    """
    if section is None and allow_none:
        section = {}
    if not isinstance(section, Mapping):
        raise error(f"{where}: expected a mapping, got {type(section).__name__} {section!r}")
    allowed = list(allowed)
    unknown = sorted(str(k) for k in section if k not in allowed)
    if unknown:
        raise error(f"{where}: unknown key(s) {', '.join(unknown)}; allowed keys: {', '.join(sorted(allowed))}")
    missing = [k for k in required if k not in section]
    if missing:
        raise error(f"{where}: missing required key(s) {', '.join(missing)}")
    return dict(section)


# --------------------------------------------------------------------------------------------
# the one dotted-path get / set
# --------------------------------------------------------------------------------------------
_MISSING = object()


def get_dotted(tree: Any, dotted: str, default: Any = _MISSING, where: Optional[str] = None) -> Any:
    """``get_dotted(h, 'a.b.c')``; a missing key returns ``default`` when one is given, else raises
    :class:`ConfigKeyError` ``"<where>: a.b.c: missing (no key 'b' under a)"`` (``where``: the hypes'
    ``__file__`` unless given)."""
    node: Any = tree
    done = []
    for part in dotted.split("."):
        if not isinstance(node, dict) or part not in node:
            if default is not _MISSING:
                return default
            src = where or (tree.get("__file__", "<hypes>") if isinstance(tree, dict) else "<hypes>")
            under = ".".join(done) or "top level"
            raise ConfigKeyError(f"{src}: {dotted}: missing (no key {part!r} under {under})")
        node = node[part]
        done.append(part)
    return node


_NOT_FOUND = object()


def has_dotted(tree: Any, dotted: str) -> bool:
    """True when every part of ``a.b.c`` exists (a value of None counts)."""
    return get_dotted(tree, dotted, _NOT_FOUND) is not _NOT_FOUND


def _not_found(where: str, dotted: str, upto: int, note: Optional[str]) -> ConfigKeyError:
    partial = ".".join(dotted.split(".")[:upto])
    return ConfigKeyError(f"{where}: {partial}: key not found" + (f" ({note})" if note else ""))


def set_dotted(tree: dict, dotted: str, value: Any, where: str = "hypes", *, create: bool = False,
               note: Optional[str] = None) -> None:
    """Set ``a.b.c`` to (a deep copy of) ``value``.

    ``create=False``: every part must exist already, else :class:`ConfigKeyError`
    ``"<where>: a.b: key not found (<note>)"`` naming the first missing part. ``create=True``: missing (or
    non-mapping) parents become ``{}``.
    """
    parts = dotted.split(".")
    node = tree
    for i, part in enumerate(parts[:-1]):
        if not isinstance(node.get(part), dict):
            if not create:  # name the first part that is not there (a non-mapping has no next part)
                raise _not_found(where, dotted, i + 1 if part not in node else i + 2, note)
            node[part] = {}
        node = node[part]
    if not create and parts[-1] not in node:
        raise _not_found(where, dotted, len(parts), note)
    node[parts[-1]] = copy.deepcopy(value)


def delete_dotted(tree: dict, dotted: str, where: Optional[str] = None, note: Optional[str] = None) -> None:
    """Remove ``a.b.c``; a missing key is ignored, or (``where`` given) a :class:`ConfigKeyError` as
    :func:`set_dotted`'s."""
    parts = dotted.split(".")
    node: Any = tree
    for i, part in enumerate(parts):
        if not isinstance(node, dict) or part not in node:
            if where is not None:
                raise _not_found(where, dotted, i + 1, note)
            return
        if i == len(parts) - 1:
            del node[part]
        else:
            node = node[part]


def dotted_leaves(tree: Any, prefix: str = "") -> Dict[str, Any]:
    """{dotted path: value} of every non-mapping value and every empty mapping (lists are leaves)."""
    out: Dict[str, Any] = {}
    if isinstance(tree, dict) and tree:
        for k, v in tree.items():
            p = f"{prefix}.{k}" if prefix else str(k)
            if isinstance(v, dict) and v:
                out.update(dotted_leaves(v, p))
            else:
                out[p] = v
    elif prefix:
        out[prefix] = tree
    return out


# --------------------------------------------------------------------------------------------
# the common sections
# --------------------------------------------------------------------------------------------
def _is_number(v: Any) -> bool:
    return isinstance(v, Number) and not isinstance(v, bool) and math.isfinite(float(v))


def _describe(v: Any) -> str:
    if isinstance(v, (list, tuple)):
        return f"{len(v)}" if all(_is_number(x) for x in v) else f"{v!r}"
    return f"{v!r} ({type(v).__name__})"


class _Checker:
    def __init__(self, hypes: dict, source: str):
        self.h, self.src = hypes, source

    def fail(self, key: str, expected: str, got: Any) -> None:
        raise ConfigError(f"{self.src}: {key}: expected {expected}, got {got}")

    def get(self, key: str, required: bool = True) -> Any:
        return get_dotted(self.h, key, where=self.src) if required else get_dotted(self.h, key, None)

    def section(self, key: str, required: bool = True) -> Optional[dict]:
        v = self.get(key, required)
        if v is None and not required:
            return None
        if not isinstance(v, dict):
            self.fail(key, "a mapping", _describe(v))
        return v

    def string(self, key: str, required: bool = True) -> Optional[str]:
        v = self.get(key, required)
        if v is None and not required:
            return None
        if not isinstance(v, str) or not v:
            self.fail(key, "a non-empty string", _describe(v))
        return v

    def number(self, key: str, required: bool = True, lo=None, hi=None, positive=False) -> Optional[float]:
        v = self.get(key, required)
        if v is None and not required:
            return None
        if not _is_number(v):
            self.fail(key, "a number", _describe(v))
        if positive and v <= 0:
            self.fail(key, "a positive number", v)
        if lo is not None and v < lo or hi is not None and v > hi:
            self.fail(key, f"a number in [{lo}, {hi}]", v)
        return float(v)

    def integer(self, key: str, required: bool = True, minimum=None) -> Optional[int]:
        v = self.get(key, required)
        if v is None and not required:
            return None
        if not isinstance(v, int) or isinstance(v, bool):
            self.fail(key, "an integer", _describe(v))
        if minimum is not None and v < minimum:
            self.fail(key, f"an integer >= {minimum}", v)
        return v

    def numbers(self, key: str, n: int, required: bool = True, positive=False) -> Optional[list]:
        v = self.get(key, required)
        if v is None and not required:
            return None
        if not isinstance(v, (list, tuple)) or len(v) != n or not all(_is_number(x) for x in v):
            got = f"{len(v)}" if isinstance(v, (list, tuple)) and all(_is_number(x) for x in v) else _describe(v)
            self.fail(key, f"{n} numbers", got)
        if positive and any(x <= 0 for x in v):
            self.fail(key, f"{n} positive numbers", list(v))
        return [float(x) for x in v]

    def lidar_range(self, key: str, required: bool = True) -> Optional[list]:
        r = self.numbers(key, 6, required)
        if r is not None and not all(r[i] < r[i + 3] for i in range(3)):
            self.fail(key, "[xmin, ymin, zmin, xmax, ymax, zmax] with each min < max", r)
        return r

    def choice(self, key: str, choices: Iterable[str], required: bool = True) -> Optional[str]:
        v = self.get(key, required)
        if v is None and not required:
            return None
        if v not in choices:
            self.fail(key, "one of " + ", ".join(map(repr, choices)), repr(v))
        return v


#: Every top-level key a hypes file may have, with what it is. OpenCOOD's own keys and those of the official
#: Where2comm / BM2CP files stay valid (so their YAMLs load); ours add modality, radar, camera, truckscenes,
#: radar_preprocess and classes. User keys go under ``extras:`` (any content, never read by the pipeline).
TOP_LEVEL_KEYS = {
    "name": "run name", "root_dir": "training split", "validate_dir": "validation split", "test_dir": "test split",
    "data_dir": "dataset root (DAIR-V2X files of Where2comm / BM2CP)", "yaml_parser": "parser hook name",
    "train_params": "batch size, epochs, max_cav", "fusion": "dataset class and its args",
    "preprocess": "voxeliser", "data_augment": "augmentation list", "postprocess": "anchors and targets",
    "model": "detector", "loss": "loss", "optimizer": "optimizer", "lr_scheduler": "learning-rate schedule",
    "wild_setting": "pose noise and latency",
    "reference_lidar": "clean LiDAR of the same frames (denoising targets: root_dir / validate_dir / test_dir, file_name)",
    "lidar": "which LiDAR file of each frame is read (file_name, e.g. V2X-R's '{ts}_fog.pcd')",
    "fov": "crop points and boxes to the ego's camera-0 field of view (V2X-R's evaluation setting)", "comm_range": "communication range (OpenCOOD top-level form)",
    "noise_setting": "pose noise block of Where2comm's DAIR-V2X files",
    "device": "BM2CP's YAML-anchor variable", "train": "BM2CP's YAML-anchor variable",
    "modality": "which sensors are read", "radar": "radar reading", "camera": "camera settings",
    "radar_preprocess": "a separate radar voxeliser", "truckscenes": "MAN TruckScenes settings",
    "classes": "object classes to detect", "extras": "your own keys (not read by the pipeline)",
    "fleet": "per-agent sensors (mixed-sensor fleets)",
    "temporal": "the ego's previous frames for temporal models (frames: K; Scope)",
}
#: Keys that hold a boolean wherever they appear; a string such as "false" there is an error (it would read as True).
BOOLEAN_KEYS = frozenset({
    "modality.lidar", "modality.radar", "modality.camera",  # dotted: only at that path
    "proj_first", "cur_ego_pose_flag", "clip_pc", "history_compensation", "async", "loc_err", "add_noise",
    "use_norm", "with_distance", "use_absolute_xyz", "use_velocity_mlp", "use_time_lag", "multi_scale",
})


#: top-level keys of other code bases that ours refuses with what to use instead (never silently ignored)
FOREIGN_TOP_LEVEL_KEYS = {
    "train_sim": "V2X-R's switch that swaps its weather LiDAR into training samples",
    "eval_sim": "V2X-R's switch to evaluate on its weather LiDAR",
    "sim_weather": "V2X-R's weather-file suffix",
    "use_DeLidar": "V2X-R's switch for its MDD denoising target",
}


def _did_you_mean(key: str, known) -> str:
    close = difflib.get_close_matches(str(key), sorted(known), n=1, cutoff=0.6)
    return f"did you mean {close[0]!r}? " if close else ""


def validate_top_level(hypes: dict, source: str = "<hypes>", extra_keys=()) -> None:
    """Unknown top-level keys are errors (with a did-you-mean); ``extras:`` must be a mapping.

    ``extra_keys`` lets a caller allow more names. Keys starting with ``__`` are private (``__file__``).
    """
    known = set(TOP_LEVEL_KEYS) | set(extra_keys)
    for key in hypes:
        if isinstance(key, str) and key.startswith("__"):
            continue
        if key not in known and key in FOREIGN_TOP_LEVEL_KEYS:
            raise ConfigError(
                f"{source}: {key}: {FOREIGN_TOP_LEVEL_KEYS[key]}, not read by this package: set lidar.file_name "
                "(which LiDAR file each frame reads) and reference_lidar (the clean target) instead, or convert the "
                "file with `opencood-radar hypes convert --variant LR_MDD` (docs/data.md, docs/host.md)")
        if key not in known:
            raise ConfigError(
                f"{source}: {key}: unknown top-level key; {_did_you_mean(key, known)}known keys: "
                f"{', '.join(sorted(known))} (put your own keys under `extras:`)")
    if "extras" in hypes and not isinstance(hypes["extras"], dict):
        raise ConfigError(f"{source}: extras: expected a mapping of your own keys, got {_describe(hypes['extras'])}")


def validate_booleans(node: Any, source: str = "<hypes>", path: str = "") -> None:
    """Every key of :data:`BOOLEAN_KEYS` holds true / false, and no value anywhere is the *string* "true" /
    "false" (quoted in the YAML: Python reads any non-empty string as True). ``extras`` is not checked."""
    if isinstance(node, dict):
        for k, v in node.items():
            if not path and k == "extras":
                continue
            p = f"{path}.{k}" if path else str(k)
            if (k in BOOLEAN_KEYS or p in BOOLEAN_KEYS) and v is not None and not isinstance(v, (bool, dict)):
                hint = " (write it without quotes)" if isinstance(v, str) else ""
                raise ConfigError(f"{source}: {p}: expected a boolean true / false{hint}, got {_describe(v)}")
            if isinstance(v, str) and v.strip().lower() in ("true", "false"):
                raise ConfigError(f"{source}: {p}: expected a boolean true / false (write it without quotes), "
                                  f"got the string {v!r}")
            validate_booleans(v, source, p)
    elif isinstance(node, list):
        for i, v in enumerate(node):
            validate_booleans(v, source, f"{path}[{i}]")


def validate_hypes(hypes: dict, source: str = "<hypes>") -> None:
    """Check the sections shared by every pipeline; raise :class:`ConfigError` on the first problem.

    Checked: the top-level keys (:func:`validate_top_level`) and booleans (:func:`validate_booleans`); ``name``; ``train_params`` (batch_size, epoches, eval_freq, save_freq, max_cav);
    ``fusion.core_method``; ``preprocess`` (core_method, args.voxel_size (3 positive numbers),
    max_points_per_voxel, max_voxel_train, max_voxel_test, cav_lidar_range (6 numbers) and the grid
    being a whole number of voxels); ``postprocess`` (core_method, anchor_args, target_args, order,
    max_num, nms_thresh); ``model``, ``loss``, ``optimizer`` (core_method, lr). Sections owned by
    one part (``model.args``, ``radar``, ``modality``) are validated by that part's constructor.
    """
    validate_top_level(hypes, source)
    validate_booleans(hypes, source)
    c = _Checker(hypes, source)
    c.string("name")
    c.section("train_params")
    c.integer("train_params.batch_size", minimum=1)
    c.integer("train_params.epoches", minimum=1)
    c.integer("train_params.eval_freq", required=False, minimum=1)
    c.integer("train_params.save_freq", required=False, minimum=1)
    c.integer("train_params.max_cav", minimum=1)
    c.section("fusion")
    c.string("fusion.core_method")
    c.section("fusion.args", required=False)
    c.number("fusion.args.comm_range", required=False, positive=True)  # metres; <= 0 would drop every CAV
    if hypes.get("comm_range") is not None:
        c.number("comm_range", positive=True)
    if isinstance(hypes.get("radar"), dict):
        c.number("radar.frame_dt", required=False, positive=True)  # seconds per frame; 0 divides by zero

    c.section("preprocess")
    c.string("preprocess.core_method")
    c.section("preprocess.args")
    voxel = c.numbers("preprocess.args.voxel_size", 3, positive=True)
    c.integer("preprocess.args.max_points_per_voxel", minimum=1)
    c.integer("preprocess.args.max_voxel_train", minimum=1)
    c.integer("preprocess.args.max_voxel_test", minimum=1)
    rng = c.lidar_range("preprocess.cav_lidar_range")
    extent = np.asarray(rng[3:]) - np.asarray(rng[:3])
    cells = extent / np.asarray(voxel)
    if np.any(np.abs(cells - np.round(cells)) > 1e-3):
        c.fail(
            "preprocess.args.voxel_size",
            f"a voxel size that divides the range extent {extent.tolist()} into whole cells",
            f"{voxel} ({cells.round(3).tolist()} cells)",
        )

    c.section("postprocess")
    c.string("postprocess.core_method")
    c.section("postprocess.anchor_args")
    c.lidar_range("postprocess.anchor_args.cav_lidar_range")
    for k in ("l", "w", "h"):
        c.number(f"postprocess.anchor_args.{k}", positive=True)
    r = c.get("postprocess.anchor_args.r")
    if not isinstance(r, (list, tuple)) or not r or not all(_is_number(x) for x in r):
        c.fail("postprocess.anchor_args.r", "a non-empty list of yaw angles in degrees", _describe(r))
    c.integer("postprocess.anchor_args.feature_stride", minimum=1)
    num = c.integer("postprocess.anchor_args.num", minimum=1)
    if num != len(r):
        c.fail("postprocess.anchor_args.num", f"the number of anchor yaws in anchor_args.r ({len(r)})", num)
    c.section("postprocess.target_args")
    for k in ("pos_threshold", "neg_threshold", "score_threshold"):
        c.number(f"postprocess.target_args.{k}", lo=0.0, hi=1.0)
    c.choice("postprocess.order", ("hwl", "lwh"))
    c.integer("postprocess.max_num", minimum=1)
    c.number("postprocess.nms_thresh", lo=0.0, hi=1.0)

    for sec in ("model", "loss"):
        c.section(sec)
        c.string(f"{sec}.core_method")
        c.section(f"{sec}.args", required=False)
    c.section("optimizer")
    c.string("optimizer.core_method")
    c.number("optimizer.lr", positive=True)
    c.section("optimizer.args", required=False)
    if c.get("lr_scheduler", required=False) is not None:
        c.section("lr_scheduler")
        c.string("lr_scheduler.core_method")
    if c.get("wild_setting", required=False) is not None:
        c.section("wild_setting")
    if hypes.get("fleet") is not None:
        check_fleet(hypes["fleet"], source)
