"""The data steps of the reproduction: the simulated OPV2V-R stand-in, the clear Adver-City-R-like source, the
weather sets (labelled scenarios or copies made by the LISA-style converter) and the weather copy of the
training split that AttFuse w/MDD trains on."""
from __future__ import annotations

import os
import shutil
from dataclasses import asdict
from typing import Dict, List, Optional, Tuple

from opencood_radar.config.validate import get_dotted
from opencood_radar.eval.splits import make_view, scenario_rows
from opencood_radar.paper.presets import SimSpec, default_fog_mor, has_fog
from opencood_radar.paper.steps import config_key
from opencood_radar.paper.variants import MDD_TRAIN_WEATHER, uses_camera


def simulate_root(root: str, specs: Dict[str, SimSpec], seed: int, image_size, cameras: bool, progress: bool) -> None:
    """Simulate ``<root>/<split>/{sparse,dense}_scene_XXXX`` (sparse and dense scenarios in one split)."""
    from opencood_radar.sim import generate

    stage = root + ".stage"
    if os.path.isdir(stage):
        shutil.rmtree(stage)
    if os.path.isdir(root):
        shutil.rmtree(root)
    parts = [(split, density) for split, spec in specs.items() for density in ("sparse", "dense")
             if getattr(spec, density) > 0]
    for si, (split, spec) in enumerate(specs.items()):
        os.makedirs(os.path.join(root, split), exist_ok=True)
        for di, density in enumerate(("sparse", "dense")):
            n = getattr(spec, density)
            if n <= 0:
                continue
            if progress:  # one line per part, then the simulator's bar over its CAV-frames
                print(f"simulate {split} {density} ({parts.index((split, density)) + 1}/{len(parts)}): {n} "
                      f"scenario(s) x {spec.frames} frames x {spec.cavs} CAVs", flush=True)
            sroot = os.path.join(stage, density)
            generate(sroot, split=split, scenarios=n, frames=spec.frames, cavs=spec.cavs, density=density,
                     seed=seed * 100 + di, image_size=tuple(image_size), cameras=cameras, progress=progress,
                     radar_profile=spec.radar_profile)
            for scen in sorted(os.listdir(os.path.join(sroot, split))):
                os.rename(os.path.join(sroot, split, scen), os.path.join(root, split, f"{density}_{scen}"))
    shutil.rmtree(stage, ignore_errors=True)


def convert_weather(src: str, dst: str, condition: str, seed: int, progress: bool, fresh: bool,
                    visibility: Optional[float] = None, camera_weather: str = "on") -> dict:
    """Convert ``src`` to ``condition``; ``visibility`` (fog MOR, m) is passed to the converter for the fog
    conditions (None: its default fog model). ``camera_weather``: ``on`` degrades the camera images (depth from
    the simulator's depth maps, else from the LiDAR projected into the image), ``off`` leaves them clear. The
    result names the camera routes the converter took (``depth_map``, ``lidar_projection``, ``off`` ...)."""
    from opencood_radar.weather.convert import convert_dataset

    if fresh and os.path.isdir(dst):
        shutil.rmtree(dst)
    s = convert_dataset(src, dst, condition, seed=seed, workers=1, link=True, progress=progress,
                        visibility=visibility, camera_weather=camera_weather)
    if s.failed or s.stopped_early:
        raise RuntimeError(f"weather {condition}: {len(s.failed)} frame(s) failed: {dict(list(s.failed.items())[:3])}")
    lid = s.lidar
    return {"frames": s.total, "lidar_kept_pct": 100.0 * lid["kept"] / lid["points_in"] if lid["points_in"] else None,
            "visibility_m": visibility, "camera_weather": camera_weather,
            "camera_routes": {str(k): int(v) for k, v in (getattr(s, "camera_routes", None) or {}).items()}}


class DataSteps:
    """The data steps of :class:`~opencood_radar.paper.reproduction.Reproduction` (a mixin: it reads the
    reproduction's ``plan``, ``preset``, ``hypes``, ``steps``, ``log`` and fills ``routes`` and ``set_keys``)."""

    def data(self) -> Tuple[str, str]:
        """(OPV2V-R root with train/validate/test, clear Adver-City-R-like source root with test/)."""
        p, pre = self.plan, self.preset
        cameras = any(uses_camera(h) for h in self.hypes.values())
        if p.data_dir:
            opv2v = p.data_dir
        else:
            cfg = {"sim": {k: asdict(v) for k, v in pre.sim.items()}, "seed": p.seed, "image": pre.image_size,
                   "cameras": cameras}
            d = self.steps.dir("data_opv2v_r")
            self.steps.run("data_opv2v_r", cfg, lambda sd, fresh: simulate_root(
                os.path.join(sd, "opv2v_r"), pre.sim, p.seed, pre.image_size, cameras, p.progress) or {})
            opv2v = os.path.join(d, "opv2v_r")
        if p.adver_dir:
            adver = p.adver_dir
        elif pre.adver is not None and not p.data_dir:
            cfg = {"sim": asdict(pre.adver), "seed": p.seed + 1, "image": pre.image_size, "cameras": cameras}
            d = self.steps.dir("data_adver_src")
            self.steps.run("data_adver_src", cfg, lambda sd, fresh: simulate_root(
                os.path.join(sd, "adver_src"), {"test": pre.adver}, p.seed + 1, pre.image_size, cameras,
                p.progress) or {})
            adver = os.path.join(d, "adver_src")
        else:
            adver = opv2v  # the test split of the given dataset, degraded by the converter
        return opv2v, adver

    def fog_visibility(self, condition: str) -> Optional[float]:
        """The preset's fog MOR (m) for the conditions with fog, else None (converter default)."""
        return self.preset.fog_visibility if has_fog(condition) else None

    def weather_note(self) -> str:
        """Caption text naming a non-default fog of this preset ('' when the converter's default is used)."""
        v = self.preset.fog_visibility
        if v is None or not any(has_fog(w) for w in self.plan.weathers):
            return ""
        return (f"fog: visibility (MOR) {v:g} m, denser than the default moderate advection fog "
                f"(~{default_fog_mor():.0f} m) so that "
                f"it reaches into this preset's {self.range_text()} detection range")

    def range_text(self) -> str:
        rng = None
        for h in self.hypes.values():
            rng = (get_dotted(h, "postprocess.gt_range", None) or
                   get_dotted(h, "postprocess.anchor_args.cav_lidar_range", None))
            if rng:
                break
        if not rng:
            return "small"
        return f"x +-{max(abs(rng[0]), abs(rng[3])):g} m, y +-{max(abs(rng[1]), abs(rng[4])):g} m"

    def adver_split(self, adver_src: str) -> str:
        """The folder of Adver-City-R(-like) scenarios: ``<root>/test`` when it exists, else the root."""
        t = os.path.join(adver_src, "test")
        return t if os.path.isdir(t) else adver_src

    def weather_sets(self, adver_src: str) -> Dict[str, str]:
        """{condition: split folder}. Two routes, both named in the run log and the table notes:

        - by label: when ``--adver_dir`` holds scenarios whose label (Adver-City ``<road>_<weather>_<density>``,
          ``data_protocol.yaml`` or ``--split_map``) names a weather other than clear, each weather is evaluated
          on the scenarios that carry it (a folder of symlinks) and nothing is synthesised; a requested weather
          no scenario carries is reported and left out;
        - synthesised: otherwise the clear source's test split is converted to each condition by the LISA-style
          converter (LiDAR and cameras degraded, radar untouched; cameras per ``--camera_weather``).
        """
        from opencood_radar.data import layout

        split = self.adver_split(adver_src)
        rows = scenario_rows(split, self.plan.split_map) if self.plan.adver_dir else []
        if rows:
            self.log("[data] Adver-City-R scenarios (--adver_dir):\n" + layout.format_scenarios(rows)
                     if "cavs" in rows[0] else f"[data] {len(rows)} scenarios in {split}")
        if any(r.get("weather") not in (None, "clear") for r in rows):
            return self.labelled_sets(rows, split)
        return self.synthesised_sets(adver_src)

    def labelled_sets(self, rows: List[dict], split: str) -> Dict[str, str]:
        out = {}
        root = os.path.join(self.plan.out, "steps", "views")
        unlabelled = [r["scenario"] for r in rows if r.get("weather") is None]
        for w in self.plan.weathers:
            sel = {r["scenario"]: r["path"] for r in rows if r.get("weather") == w}
            if not sel:
                self.routes.append(f"{w}: no scenario of {split} is labelled {w}; left out")
                continue
            vdir = os.path.join(root, f"weather_{w}")
            if os.path.isdir(vdir):
                shutil.rmtree(vdir)  # a view only: symlinks, rebuilt every run
            make_view(sel, vdir)
            self.set_keys[f"adver_{w}"] = config_key({"scenarios": sorted(sel), "split_map": self.split_map_key})
            self.routes.append(f"{w}: the {len(sel)} scenario(s) of {split} labelled {w} (nothing synthesised)")
            out[w] = vdir
        if unlabelled:
            self.routes.append(f"{len(unlabelled)} scenario(s) without a weather label, in no weather set: "
                               + ", ".join(unlabelled[:12]) + (" ..." if len(unlabelled) > 12 else ""))
        return out

    def synthesised_sets(self, adver_src: str) -> Dict[str, str]:
        out = {}
        cam = "off" if self.plan.camera_weather == "off" else "on"
        for w in self.plan.weathers:
            name = f"weather_{w}"
            dst = os.path.join(self.steps.dir(name), "data")
            vis = self.fog_visibility(w)
            cfg = {"src": os.path.abspath(adver_src), "src_key": self.steps.keys.get("data_adver_src"),
                   "condition": w, "seed": self.plan.seed}
            if vis is not None:
                cfg["visibility"] = vis
            if cam != "on":
                cfg["camera_weather"] = cam
            # convert the whole root when it holds only test/ (the converter's state folder then stays out of
            # the split), else just its test split
            only_test = [n for n in os.listdir(adver_src) if not n.startswith(".")] == ["test"]
            src, dd = (adver_src, dst) if only_test else (os.path.join(adver_src, "test"), os.path.join(dst, "test"))
            res = self.steps.run(name, cfg, lambda sd, fresh, w=w, src=src, dd=dd, vis=vis: convert_weather(
                src, dd, w, self.plan.seed, self.plan.progress, fresh, vis, cam))
            routes = (res or {}).get("camera_routes") or {}
            cams = ", ".join(f"{k} {v}" for k, v in sorted(routes.items())) or "no camera images"
            self.routes.append(f"{w}: synthesised from {src} by the weather converter (LiDAR degraded, radar "
                               f"untouched; cameras {'off (left clear)' if cam == 'off' else 'on'}: {cams})")
            out[w] = os.path.join(dst, "test")
        return out

    def reference_training_data(self, opv2v: str) -> str:
        """A :data:`MDD_TRAIN_WEATHER` copy of the training and validation splits (cached step), for the models
        trained against clean reference LiDAR; the clear splits are their reference."""
        name = f"data_train_{MDD_TRAIN_WEATHER}"
        cfg = {"src_key": self.steps.keys.get("data_opv2v_r"), "src": os.path.abspath(opv2v),
               "condition": MDD_TRAIN_WEATHER, "seed": self.plan.seed + 7,
               "visibility": self.fog_visibility(MDD_TRAIN_WEATHER)}
        root = os.path.join(self.steps.dir(name), "weather")

        def fn(sd, fresh):
            stage = os.path.join(sd, "src")  # the training splits only (the test split is evaluated as is)
            os.makedirs(stage, exist_ok=True)
            for split in ("train", "validate"):
                link = os.path.join(stage, split)
                if not os.path.lexists(link):
                    os.symlink(os.path.abspath(os.path.join(opv2v, split)), link)
            res = convert_weather(stage, root, MDD_TRAIN_WEATHER, self.plan.seed + 7, self.plan.progress, fresh,
                                  self.fog_visibility(MDD_TRAIN_WEATHER), camera_weather="off")
            return dict(res, root=root)

        self.steps.run(name, cfg, fn)
        return root
