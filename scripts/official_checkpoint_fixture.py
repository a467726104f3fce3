"""Write the fixture of an official model's state-dict key names and shapes (tests/test_models/fixtures/official_keys).

How the lists were derived: each official repository was checked out at the commit named in the fixture
(``git archive`` of MediaBrain-SJTU/Where2comm, byzhaoAI/BM2CP, ylwhxht/V2X-R), the official detector class was
built on the CPU from the official YAML's ``model.args`` exactly as OpenCOOD's trainer does (``grid_size`` of
``point_pillar_scatter`` filled in from ``cav_lidar_range`` / ``voxel_size`` as OpenCOOD's YAML loader does,
``device: cpu``), and ``model.state_dict()`` was listed: key, shape, and the parameter count. Imports the
constructors never use (CUDA ops such as ``MultiScaleDeformableAttention``, mmcv, spconv, plotting,
torchvision's transforms) are replaced by inert stand-ins; EfficientNet (BM2CP's camera trunk) comes from the
``efficientnet_pytorch`` package with ``from_pretrained`` redirected to ``from_name`` (same modules, no
download). No official code is copied into this project: only the names and shapes it produces are stored.

Usage (one family at a time):
    python scripts/official_checkpoint_fixture.py --repo CHECKOUT --module opencood.models.point_pillar_where2comm \
        --cls PointPillarWhere2comm --hypes opencood/hypes_yaml/dair-v2x/dair_where2comm_attn_multiscale_resnet.yaml \
        --layout where2comm_mediabrain --source MediaBrain-SJTU/Where2comm@d343252 --out tests/test_models/fixtures/official_keys
Optional imports (efficientnet_pytorch) are searched in ``--site`` too.

The shipped fixtures (layout: repository, ``--module`` / ``--cls``, ``--hypes``):
    where2comm_mediabrain: MediaBrain-SJTU/Where2comm, opencood.models.point_pillar_where2comm / PointPillarWhere2comm,
        opencood/hypes_yaml/dair-v2x/dair_where2comm_attn_multiscale_resnet.yaml
    where2comm_opencood: ylwhxht/V2X-R, opencood.models.point_pillar_where2comm / PointPillarWhere2comm,
        opencood/hypes_yaml/V2X-R/LiDAR/V2XR_where2comm.yaml
    bm2cp: byzhaoAI/BM2CP, opencood.models.point_pillar_bm2cp / PointPillarBM2CP, opencood/hypes_yaml/opv2v/opv2v_bm2cp.yaml
        (with --site holding efficientnet_pytorch 0.7.1)
    v2xr_attfuse_mdd: ylwhxht/V2X-R, opencood.models.point_pillar_intermediate_lrf_MDD / PointPillarIntermediateLRFMDD,
        opencood/hypes_yaml/V2X-R/L_4DR_Fusion_with_MDD/V2XR_AttFuse.yaml
    v2xr_scope: ylwhxht/V2X-R, opencood.models.point_pillar_scope / PointPillarScope,
        opencood/hypes_yaml/V2X-R/LiDAR/V2XR_scope.yaml
"""
from __future__ import annotations

import argparse
import importlib
import importlib.abc
import importlib.machinery
import json
import os
import sys
import types

STUBBED = ("MultiScaleDeformableAttention", "torchvision", "einops", "mmcv", "spconv", "cumm", "icecream", "shapely",
           "open3d", "torch_scatter", "timm", "kornia", "matplotlib", "cv2", "numba", "mmdet", "mmdet3d")


class _Inert:
    """Stand-in for an import the model constructor does not need: every attribute and call gives another."""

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


class _InertFinder(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    def find_spec(self, name, path, target=None):
        if name.split(".")[0] in STUBBED:
            return importlib.machinery.ModuleSpec(name, self, is_package=True)
        return None

    def create_module(self, spec):
        return _InertModule(spec.name)

    def exec_module(self, module):
        module.__path__ = []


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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    for k in ("repo", "module", "cls", "hypes", "layout", "source", "out"):
        ap.add_argument(f"--{k}", required=True)
    ap.add_argument("--site", default=None)
    a = ap.parse_args(argv)
    sys.path.insert(0, a.repo)
    if a.site:
        sys.path.insert(1, a.site)
    sys.meta_path.insert(0, _InertFinder())
    try:
        import efficientnet_pytorch
        efficientnet_pytorch.EfficientNet.from_pretrained = classmethod(lambda c, name, **k: c.from_name(name))
    except ImportError:
        pass
    import torch
    import yaml
    with open(os.path.join(a.repo, a.hypes)) as f:
        h = yaml.load(f, Loader=yaml.FullLoader)
    args = h["model"]["args"]
    pre = h.get("preprocess", {})
    fill_grid_size(args, pre.get("args", {}).get("voxel_size"), pre.get("cav_lidar_range"))
    if "device" in args:
        args["device"] = "cpu"
    torch.manual_seed(0)
    model = getattr(importlib.import_module(a.module), a.cls)(args)
    sd = model.state_dict()
    doc = {"layout": a.layout, "source": a.source, "model": f"{a.module}.{a.cls}", "hypes": a.hypes,
           "parameters": int(sum(p.numel() for p in model.parameters())),
           "keys": [[k, list(v.shape)] for k, v in sd.items()]}
    os.makedirs(a.out, exist_ok=True)
    path = os.path.join(a.out, f"{a.layout}.json")
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        json.dump(doc, f, indent=0)
    os.replace(tmp, path)
    print(f"{path}: {len(sd)} keys, {doc['parameters']:,} parameters")
    return 0


if __name__ == "__main__":
    sys.exit(main())
