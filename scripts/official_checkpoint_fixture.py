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
import json
import os
import sys

from opencood_radar.bench.official import build_official  # the official constructor with stand-ins, shared with the bench


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    for k in ("repo", "module", "cls", "hypes", "layout", "source", "out"):
        ap.add_argument(f"--{k}", required=True)
    ap.add_argument("--site", default=None)
    a = ap.parse_args(argv)
    if a.site:
        sys.path.insert(0, a.site)
    try:
        import efficientnet_pytorch
        efficientnet_pytorch.EfficientNet.from_pretrained = classmethod(lambda c, name, **k: c.from_name(name))
    except ImportError:
        pass
    model, _ = build_official(a.repo, {"module": a.module, "cls": a.cls, "hypes": a.hypes, "source": a.source})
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
