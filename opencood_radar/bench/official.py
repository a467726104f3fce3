"""Official section: our Where2comm-L (and BM2CP-LC, :mod:`.official_bm2cp`) next to the official code's own
model, the same weights on the same batch.

The official model is built from a checkout the user points to (``opencood-radar bench --sections official
--official_repo CHECKOUT``; nothing of it is shipped here): V2X-R's release (github.com/ylwhxht/V2X-R, the
benchmark's code), class ``PointPillarWhere2comm`` of ``opencood/models/point_pillar_where2comm.py`` at its YAML
``opencood/hypes_yaml/V2X-R/LiDAR/V2XR_where2comm.yaml``. Imports its constructor and forward never use (CUDA
ops, plotting, spconv, ...) are replaced by inert stand-ins when they do not import here; OpenCOOD's YAML
loader step that fills ``point_pillar_scatter.grid_size`` is done by :func:`fill_grid_size`.

Ours is built at the same configuration (:func:`where2comm_v2xr_hypes`), its weights are the official model's
initial weights mapped by :func:`opencood_radar.models.official_checkpoints.load_official` (layout
``where2comm_opencood``), and both run on one batch of our dataset at the official geometry (simulated frames):

* ``train step``: forward, our loss (the same :class:`PointPillarLoss` for both outputs), backward, Adam step;
* ``forward``: eval mode, no autograd.

Steps interleaved (ours, theirs, ours, ...), medians of wall and CPU time, one torch thread. The outputs of the
first forward are compared too (``max |ours - official|`` of ``psm`` / ``rm``): the two PillarVFEs treat padded
points differently (docs/design.md), so they are close, not equal.
"""
from __future__ import annotations

import copy
import importlib
import importlib.abc
import importlib.machinery
import os
import statistics
import sys
import tempfile
import types
from typing import Dict, Optional

from .common import _simulate, interleaved_times

#: the official model of this section: (module, class, YAML inside the checkout, checkpoint layout)
OFFICIAL_WHERE2COMM = {"module": "opencood.models.point_pillar_where2comm", "cls": "PointPillarWhere2comm",
                       "hypes": "opencood/hypes_yaml/V2X-R/LiDAR/V2XR_where2comm.yaml",
                       "layout": "where2comm_opencood", "source": "ylwhxht/V2X-R"}

#: imports the official constructors and forwards do not need; stood in for when they do not import here
STUBBED = ("MultiScaleDeformableAttention", "torchvision", "einops", "mmcv", "spconv", "cumm", "icecream", "shapely",
           "open3d", "torch_scatter", "timm", "kornia", "matplotlib", "cv2", "numba", "mmdet", "mmdet3d")


class _Inert:
    """Stand-in for an import the model does not need: every attribute and call gives another."""

    def __init__(self, *a, **k):
        pass

    def __call__(self, *a, **k):
        return _Inert()

    def __getattr__(self, name):
        if name.startswith("__"):
            raise AttributeError(name)
        return _Inert()


class _InertModule(types.ModuleType):
    def __getattr__(self, name):
        if name.startswith("__"):
            raise AttributeError(name)
        return _Inert()


class InertFinder(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Import hook: the top-level names ``names`` become inert modules."""

    def __init__(self, names=STUBBED):
        self.names = frozenset(names)

    def find_spec(self, name, path, target=None):
        if name.split(".")[0] in self.names:
            return importlib.machinery.ModuleSpec(name, self, is_package=True)
        return None

    def create_module(self, spec):
        return _InertModule(spec.name)

    def exec_module(self, module):
        module.__path__ = []


def missing_imports(names=STUBBED) -> tuple:
    """The names of ``names`` that do not import in this environment (only those get stand-ins)."""
    out = []
    for n in names:
        if n in sys.modules:
            continue
        try:
            importlib.import_module(n)
        except Exception:  # not installed, or broken beside this torch (torchvision)
            out.append(n)
    return tuple(out)


def fill_grid_size(d, voxel_size=None, lidar_range=None) -> None:
    """OpenCOOD's YAML loader adds ``point_pillar_scatter.grid_size`` = (range max - min) / voxel size."""
    import numpy as np
    if not isinstance(d, dict):
        return
    voxel_size = d.get("voxel_size", voxel_size)
    lidar_range = d.get("lidar_range", lidar_range)
    pps = d.get("point_pillar_scatter")
    if isinstance(pps, dict) and "grid_size" not in pps:
        pps["grid_size"] = np.round((np.array(lidar_range[3:]) - np.array(lidar_range[:3])) /
                                    np.array(voxel_size)).astype(np.int64)
    for v in d.values():
        fill_grid_size(v, voxel_size, lidar_range)


def set_geometry(h: dict, voxel, rng) -> dict:
    """``h`` (a hypes dict before its ``yaml_parser`` ran) at voxel size ``voxel`` and range ``rng``: dataset,
    anchors, model and fusion; the parser then fills the scatter grids and anchor sizes from them."""
    h["preprocess"]["args"]["voxel_size"] = voxel
    h["preprocess"]["cav_lidar_range"] = rng
    post = h.setdefault("postprocess", {})
    post.setdefault("anchor_args", {})["cav_lidar_range"] = rng
    if "gt_range" in post:
        post["gt_range"] = rng
    a = h["model"]["args"]
    a["voxel_size"], a["lidar_range"] = voxel, rng
    for sec in ("fusion_args", "collaborative_fusion"):
        if sec in a:
            a[sec]["voxel_size"] = voxel

    def clear(d):  # the scatter grids follow from the new range
        if isinstance(d, dict):
            if isinstance(d.get("point_pillar_scatter"), dict):
                d["point_pillar_scatter"]["grid_size"] = None
            for v in d.values():
                clear(v)
    clear(a)
    return h


def where2comm_v2xr_hypes(parse: bool = True) -> dict:
    """Our Where2comm-L at V2X-R's ``LiDAR/V2XR_where2comm.yaml``: range [-140.8, -38.4, -3, 140.8, 38.4, 1],
    voxel 0.4 x 0.4 x 4, plain backbone [3, 5, 8], shrink stride 2 (feature stride 4; its checkpoints load into
    it strictly). ``parse=False``: before the YAML parser (grid sizes unfilled)."""
    from opencood_radar.config.hypes_files import resolve_hypes_path
    from opencood_radar.config.load import parse_hypes, read_yaml

    path = resolve_hypes_path("opv2v_r/where2comm_l.yaml")
    h = set_geometry(copy.deepcopy(read_yaml(path)), [0.4, 0.4, 4.0], [-140.8, -38.4, -3.0, 140.8, 38.4, 1.0])
    a = h["model"]["args"]
    a["base_bev_backbone"]["resnet"] = False
    a["base_bev_backbone"]["layer_nums"] = [3, 5, 8]
    a["shrink_header"]["stride"] = [2]
    h["postprocess"]["anchor_args"]["feature_stride"] = 4
    return parse_hypes(h, source=f"{path} at V2X-R's V2XR_where2comm.yaml geometry") if parse else h


def _drop_stand_ins() -> None:
    """Remove the stand-in finders and modules an earlier build installed (a later checkout may have the real
    package, e.g. ``einops`` for BM2CP, which a V2X-R build stood in for)."""
    sys.meta_path[:] = [f for f in sys.meta_path if not isinstance(f, InertFinder)]
    for name in [n for n, m in sys.modules.items() if isinstance(m, _InertModule)]:
        del sys.modules[name]


_CHECKOUTS_ON_PATH: list = []


def import_from_checkout(repo: str, module: str):
    """Module ``module`` of checkout ``repo`` (its ``opencood`` package, not one cached from another checkout:
    V2X-R and BM2CP both ship an ``opencood``), with inert stand-ins for the imports in :data:`STUBBED` that do
    not import here."""
    _drop_stand_ins()
    for name in [n for n in sys.modules if n.split(".")[0] == module.split(".")[0]]:
        del sys.modules[name]
    for old in _CHECKOUTS_ON_PATH:
        while old in sys.path:
            sys.path.remove(old)
    _CHECKOUTS_ON_PATH[:] = [os.path.abspath(repo)]
    sys.path.insert(0, _CHECKOUTS_ON_PATH[0])
    sys.meta_path.insert(0, InertFinder(missing_imports()))
    return importlib.import_module(module)


def check_checkout(repo: str, spec: dict, option: str = "--official_repo") -> None:
    """ValueError naming the first of the spec's module / YAML files the checkout ``repo`` lacks."""
    path = os.path.join(repo, spec["hypes"])
    src = os.path.join(repo, *spec["module"].split(".")) + ".py"
    for p in (src, path):
        if not os.path.isfile(p):
            raise ValueError(f"{option} {repo}: {p} not found; expected a checkout of {spec['source']} "
                             f"(git clone https://github.com/{spec['source']})")


def build_official(repo: str, spec: dict = OFFICIAL_WHERE2COMM):
    """``(model, hypes)`` of the official class in checkout ``repo`` at its YAML (device ``cpu``). A checkout
    without the files is a ValueError naming what is missing."""
    import torch
    import yaml

    check_checkout(repo, spec)
    with open(os.path.join(repo, spec["hypes"])) as f:
        h = yaml.safe_load(f)
    args = h["model"]["args"]
    pre = h.get("preprocess", {})
    fill_grid_size(args, pre.get("args", {}).get("voxel_size"), pre.get("cav_lidar_range"))
    if "device" in args:
        args["device"] = "cpu"
    cls = getattr(import_from_checkout(repo, spec["module"]), spec["cls"])
    torch.manual_seed(0)
    return cls(args), h


def time_official_pair(models: Dict, forwards: Dict, crit, labels, optimizers: Dict, repeats: int) -> Dict:
    """Train step (forward, ``crit(out, labels)``, backward, optimiser step) and eval forward (no autograd) of
    ``models`` = ``{"ours": m, "official": m}``, ``forwards[name]()`` running one forward of ``models[name]``;
    the repeats interleaved (:func:`interleaved_times`), one warm-up round. Returns the medians (ms, wall and
    CPU) and the ratios ours / official."""
    import torch

    def step(name):
        m = models[name].train()
        optimizers[name].zero_grad(set_to_none=True)
        loss = crit(forwards[name](), labels)
        loss.backward()
        optimizers[name].step()

    def forward(name):
        models[name].eval()
        with torch.no_grad():
            forwards[name]()

    cpu_step: Dict = {}
    t_step = interleaved_times({k: (lambda k=k: step(k)) for k in models}, repeats=max(1, repeats), warmup=1,
                               cpu_out=cpu_step)
    cpu_fwd: Dict = {}
    t_fwd = interleaved_times({k: (lambda k=k: forward(k)) for k in models}, repeats=max(1, repeats), warmup=1,
                              cpu_out=cpu_fwd)
    med = {f"{what}_{k}_ms": 1000 * statistics.median(t[k]) for what, t in (("step", t_step), ("forward", t_fwd))
           for k in models}
    cpu = {f"{what}_{k}_cpu_ms": 1000 * statistics.median(c[k]) for what, c in (("step", cpu_step), ("forward", cpu_fwd))
           for k in models}
    return {**med, **cpu,
            "step_ratio_wall": med["step_ours_ms"] / med["step_official_ms"],
            "step_ratio_cpu": cpu["step_ours_cpu_ms"] / cpu["step_official_cpu_ms"],
            "forward_ratio_wall": med["forward_ours_ms"] / med["forward_official_ms"],
            "forward_ratio_cpu": cpu["forward_ours_cpu_ms"] / cpu["forward_official_cpu_ms"]}


def simulated_batch(hypes: dict, cavs: int, frames: int, cameras: bool) -> dict:
    """``batch['ego']`` of the last frame (every history frame exists) of one simulated scenario, read by the
    dataset of ``hypes`` in training mode (``hypes``' data folders are set to the simulated split)."""
    from opencood_radar.registry import build_dataset

    with tempfile.TemporaryDirectory(prefix="bench_official_") as tmp:
        split = _simulate(tmp, cavs=cavs, frames=frames, cameras=cameras)
        hypes["root_dir"] = hypes["validate_dir"] = split
        ds = build_dataset(hypes, visualize=False, train=True)
        return ds.collate_batch_train([ds[len(ds) - 1]])["ego"]


def bench_official_train_step(repo: str, repeats: int, cavs: int = 3, frames: int = 3) -> Dict:
    """The section's figures (module docstring)."""
    import torch

    from opencood_radar.models.official_checkpoints import load_official
    from opencood_radar.registry import create_loss, create_model
    from opencood_radar.training.optim import setup_optimizer

    hypes = where2comm_v2xr_hypes()
    batch = simulated_batch(hypes, cavs, frames, cameras=False)
    theirs, _ = build_official(repo)
    ours = create_model(hypes)
    layout, _ = load_official(ours, theirs.state_dict(), OFFICIAL_WHERE2COMM["layout"])
    crit = create_loss(hypes)
    opt = {"ours": setup_optimizer(hypes, ours), "official": setup_optimizer(hypes, theirs)}
    models = {"ours": ours, "official": theirs}

    theirs.eval(), ours.eval()
    with torch.no_grad():
        o_ours, o_theirs = ours(batch), theirs(batch)
    diff = {k: float((o_ours[k] - o_theirs[k]).abs().max()) for k in ("psm", "rm") if k in o_ours and k in o_theirs}
    times = time_official_pair(models, {"ours": lambda: ours(batch), "official": lambda: theirs(batch)}, crit,
                               batch["label_dict"], opt, repeats)
    n_ours = sum(p.numel() for p in ours.parameters())
    n_theirs = sum(p.numel() for p in theirs.parameters())
    return {"official": f"{OFFICIAL_WHERE2COMM['source']} {OFFICIAL_WHERE2COMM['module']}.{OFFICIAL_WHERE2COMM['cls']}",
            "hypes": OFFICIAL_WHERE2COMM["hypes"], "layout": layout, "cavs": int(batch["record_len"].sum()),
            "lidar_pillars": int(batch["processed_lidar"]["voxel_num_points"].shape[0]),
            "parameters_ours": n_ours, "parameters_official": n_theirs, "repeats": max(1, repeats),
            **times, "max_abs_diff_first_forward": diff}


def where2comm_rows(r: Dict) -> list:
    """The section rows of a Where2comm result."""
    return [{"figure": f"{what} (Where2comm-L, paper grid, {r['cavs']} CAVs)", "ours_ms": r[f"{key}_ours_ms"],
             "official_ms": r[f"{key}_official_ms"], "ours/official (wall)": r[f"{key}_ratio_wall"],
             "ours/official (cpu)": r[f"{key}_ratio_cpu"]}
            for what, key in (("train step", "step"), ("forward", "forward"))]


def section_official(quick: bool, repeats: int, official_repo: Optional[str] = None, **_) -> Dict:
    """The Where2comm comparison (module docstring); skipped with the reason when no checkout is given. The
    bench's ``official`` section is :func:`.official_bm2cp.section_official_with_bm2cp` (this and BM2CP)."""
    if not official_repo:
        return {"skipped": "no official checkout given (--official_repo CHECKOUT of "
                           f"{OFFICIAL_WHERE2COMM['source']})", "rows": []}
    r = bench_official_train_step(official_repo, repeats=1 if quick else repeats)
    return {"rows": where2comm_rows(r), **r}
