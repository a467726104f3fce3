"""The data a converted file reads: its split paths, its radar format and, for the MDD variant, the clean LiDAR.

* Paths come from the source or are left for the user to set: a split the source does not name is removed from the
  output (never our template's ``data/...`` beside the source's own paths) and named in the report's "Before
  training" section.
* The radar format follows the source's dataset: V2X-R's folders hold ``<ts>_radar.pcd`` with a 0/1 dynamic flag in
  the colour channel (``radar.format: pcd``, ``velocity_encoding: flag``); a dataset without 4D radar (OPV2V,
  DAIR-V2X) keeps our OPV2V-R reader and says so.
* LR_MDD trains against the clean LiDAR of each frame (``reference_lidar``): V2X-R's folders hold it next to the
  weather file (``<ts>.pcd`` beside ``<ts>_fog_0.060.pcd``); any other dataset gets its own splits as the clean
  reference and the ``opencood-radar weather`` command that makes the degraded copy to train on.
"""
from __future__ import annotations

from opencood_radar.config.convert.report import Change
from opencood_radar.config.convert.sections import Converting
from opencood_radar.config.validate import get_dotted, has_dotted, set_dotted

_SPLITS = ("root_dir", "validate_dir", "test_dir")


def is_v2xr_dataset(c: Converting) -> bool:
    """The source reads V2X-R's folders (its dataset classes are named ``*V2XR*``)."""
    return "v2xr" in str(get_dotted(c.src, "fusion.core_method", "")).lower()


def _row(c: Converting, status: str, key: str, src_key: str, value, reason: str, effect: str = "") -> None:
    c.changes.append(Change(status, key, src_key, value, reason, effect))


def apply_dataset_rules(c: Converting) -> None:
    _paths(c)
    if c.out.get("modality", {}).get("radar") and isinstance(c.out.get("radar"), dict):
        _radar_format(c)
    if c.fam_out == "mdd":
        _reference_lidar(c)


def _paths(c: Converting) -> None:
    for key in _SPLITS:
        if key in c.src or key not in c.out:
            continue
        del c.out[key]
        c.fed[key] = "(left to the user)"
        _row(c, "dropped", key, "", None, "the source names no such split: left for you to set (not our template's "
             "path)")
        use = {"test_dir": "evaluation (`inference`) reads it", "validate_dir": "validation reads it",
               "root_dir": "training reads it"}[key]
        c.notes.append(f"set {key}: the source names no {key}; {use}")


def _radar_format(c: Converting) -> None:
    r = c.out["radar"]
    if is_v2xr_dataset(c):
        for k, v, why in (("format", "pcd", "V2X-R's folders hold <ts>_radar.pcd"),
                          ("velocity_encoding", "flag", "V2X-R's radar carries a 0/1 dynamic flag in its colour "
                                                        "channel, not a Doppler speed (docs/data.md)")):
            if r.get(k) != v:
                r[k] = v
                c.fed[f"radar.{k}"] = "fusion.core_method"
                _row(c, "derived", f"radar.{k}", "fusion.core_method", v, why)
        if "num_sensors" in r:  # npy_multi's count of radar{i} files; V2X-R has one radar file per frame
            del r["num_sensors"]
            c.fed["radar.num_sensors"] = "fusion.core_method"
            _row(c, "derived", "radar.num_sensors", "fusion.core_method", None,
                 "an npy_multi setting; V2X-R has one radar file per frame")
        c.notes.append("V2X-R's radar holds a dynamic flag, not Doppler speeds: the velocity features and Eq. (1)/(2) "
                       "are off and the Doppler mask reads the flag (docs/data.md, radar.velocity_encoding)")
    else:
        c.notes.append(f"the source's dataset ({get_dotted(c.src, 'fusion.core_method', '?')}) has no 4D radar: "
                       f"radar.format {r.get('format')!r} reads OPV2V-R's files; set radar.* for your radar data "
                       "(docs/data.md)")


def _reference_lidar(c: Converting) -> None:
    if has_dotted(c.out, "reference_lidar"):
        return
    src = c.src
    if is_v2xr_dataset(c) and src.get("use_DeLidar"):
        set_dotted(c.out, "reference_lidar", {"file_name": "{ts}.pcd"}, create=True)
        c.fed["reference_lidar"] = "use_DeLidar"
        _row(c, "derived", "reference_lidar.file_name", "use_DeLidar", "{ts}.pcd",
             "V2X-R's MDD target is the clean LiDAR, <ts>.pcd next to each weather file")
        c.notes.append("LR_MDD trains against reference_lidar, the clean LiDAR of every frame: written as V2X-R's "
                       "<ts>.pcd next to each weather file; for other data make the weather copy with `opencood-radar "
                       "weather --src CLEAR_ROOT --dst FOG_ROOT --condition fog` and set reference_lidar.root_dir to "
                       "the clear splits (docs/data.md)")
        weather = src.get("sim_weather")
        if src.get("train_sim") and isinstance(weather, str) and weather:
            name = "{ts}" + weather + ".pcd"
            set_dotted(c.out, "lidar", {"file_name": name}, create=True)
            c.fed["lidar"] = "sim_weather"
            _row(c, "derived", "lidar.file_name", "sim_weather", name,
                 "V2X-R trains on its weather LiDAR (train_sim, sim_weather)",
                 "V2X-R swaps the weather LiDAR into 3 of every 7 training samples; ours reads it in every sample")
            c.notes.append("evaluate as V2X-R does (eval_sim false: clean LiDAR): "
                           "`opencood-radar inference ... --data lidar.file_name={ts}.pcd`")
        return
    clean = {k: src[k] for k in ("root_dir", "validate_dir") if isinstance(src.get(k), str)}
    cmd = "opencood-radar weather --src CLEAR_ROOT --dst FOG_ROOT --condition fog"
    if clean:
        set_dotted(c.out, "reference_lidar", dict(clean), create=True)
        c.fed["reference_lidar"] = "root_dir"
        for k, v in clean.items():
            _row(c, "derived", f"reference_lidar.{k}", k, v,
                 "the MDD variant's clean LiDAR target: the source's own (clear-weather) split")
        c.notes.append("LR_MDD learns to denoise weather LiDAR: make a degraded copy with `" + cmd + "` (CLEAR_ROOT "
                       "the folder holding your splits), point root_dir / validate_dir at the copy and keep "
                       "reference_lidar on the clear splits; as written, it trains on clear LiDAR (an identity "
                       "target)")
    else:
        c.notes.append("LR_MDD needs reference_lidar (the clean LiDAR of every training frame, docs/data.md): make "
                       "the degraded data with `" + cmd + "` and set root_dir to it, reference_lidar.root_dir to "
                       "the clear data")
