"""Official section, BM2CP: our BM2CP-LC next to BM2CP's own ``PointPillarBM2CP``, the same weights on one batch.

The official model comes from a checkout the user points to (``opencood-radar bench --sections official
--official_bm2cp_repo CHECKOUT``, or ``--official_repo`` given a BM2CP checkout; nothing of it ships here):
github.com/byzhaoAI/BM2CP, class ``PointPillarBM2CP`` of ``opencood/models/point_pillar_bm2cp.py`` at its OPV2V
YAML ``opencood/hypes_yaml/opv2v/opv2v_bm2cp.yaml``. It imports ``einops`` and ``efficientnet_pytorch``, which are
no dependencies of ours: without them the section says so (``skipped``, naming the package) and times nothing.
Its constructor calls ``EfficientNet.from_pretrained("efficientnet-b0")`` (a download); while it runs that call
is answered by ``EfficientNet.from_name`` (the same network, randomly initialised: nothing is downloaded). Other
imports it never uses (``torchvision``, ``cv2``, ...) get the inert stand-ins of :mod:`.official`; its forward
needs nothing from them.

Geometry (small, so that a train step takes seconds on one CPU thread): the official YAML with the range
:data:`BENCH_RANGE` (102.4 x 51.2 m, the official z range [-3, 1]: one 4 m slice; grid 256 x 128 instead of
704 x 192) and images :data:`BENCH_IMAGE` (96 x 160, our simulator's camera size, instead of 300 x 400); 4
cameras, 48 LID depth bins over [2, 50] m, image stride 8, ResNet BEV backbone [3, 4, 5], shrink stride 2, multi-
scale attention fusion, as in the YAML; the camera grid's x / y are the point-cloud grid's and its z the YAML's
``zbound [-10, 10, 20]`` (:data:`BENCH_CAMERA_ZBOUND`: one 20 m slab, as many slices as the point-cloud grid). Ours
is BM2CP-LC (``opv2v_r/bm2cp_lc.yaml``) at the same geometry (:func:`bm2cp_official_hypes`) with the default
``img_params.lift_splat`` (the released rules), its weights the official model's initial weights through the
checkpoint layout ``bm2cp`` (strict; EfficientNet's classifier head, which neither forward runs, is the only
official tensor left out). The official model reads its inputs in its own layout: :func:`official_bm2cp_inputs`
builds them from our batch.

First forward (eval): ``max_abs_diff_first_forward`` (``psm`` / ``rm``) and, per stage, ``max_abs_diff_stages``:
the point-cloud voxels (PillarVFE + scatter) and the lifted camera voxels. ``max_abs_diff_official_send_rule``
repeats our forward with the official send rule mirrored (below), the one documented difference that shows on this
batch: what is left is float noise. Our lift-splat follows the released one by default (:mod:`opencood_radar.models.camera.lift_splat`:
frustum depths at the bin starts and pixels at ``linspace(0, W - 1, fW)``, ``create_frustum``; voxel index
truncated, ``voxel_pooling``; depth guidance from the dataset's depth levels, level 0 unguided,
``ImgCamEncode.forward``), so the camera voxels agree to float noise: the ~1.5e-5 left (camera voxels up to ~0.45)
is the official ``QuickCumsum``'s own fp32 error (running its pooling on fp64 features moves it by that much, and
ours agrees with that fp64 result to ~1e-7). What still differs by design (docs/models.md, BM2CP, "Left out"):

* communication: the official keeps every second CAV's map whole (``communication_mask_nodiag[::2] = 1``, over
  the whole batch), ours every sample's ego: with the section's 3 CAVs the third one differs, so psm / rm differ
  by ~0.08 there; with 2 CAVs (or the send rule mirrored, ``max_abs_diff_official_send_rule``) psm / rm agree to ~1e-5;
* the depth map itself: the official dataset drops points nearer than ``d_min`` before taking each pixel's
  nearest, ours keeps each pixel's nearest point (> 0.1 m); the section feeds both models the same map (our
  dataset's, as levels: :func:`official_depth_bins`), so this does not show here.

Timing as the Where2comm comparison (:func:`.official.time_official_pair`): train step (forward, our
``point_pillar_loss``, backward, Adam at the YAML's settings) and eval forward, interleaved, medians of wall and CPU
time, one torch thread. The official forward writes into its ``depth_map`` input (``depth_map[depth_map < 0] =
max + 1``), so each of its calls gets a fresh copy of that one tensor (a copy of < 1 MB, inside its time).
"""
from __future__ import annotations

import contextlib
import copy
import importlib.machinery
import os
import sys
from typing import Dict, Optional, Sequence

from .official import (OFFICIAL_WHERE2COMM, _InertModule, bench_official_train_step, check_checkout, fill_grid_size,
                       import_from_checkout, simulated_batch, time_official_pair, where2comm_rows)

#: the official model of this comparison: (module, class, YAML inside the checkout, checkpoint layout)
OFFICIAL_BM2CP = {"module": "opencood.models.point_pillar_bm2cp", "cls": "PointPillarBM2CP",
                  "hypes": "opencood/hypes_yaml/opv2v/opv2v_bm2cp.yaml", "layout": "bm2cp", "source": "byzhaoAI/BM2CP"}
#: what the official model imports that this project does not depend on (pip names = import names)
OFFICIAL_BM2CP_NEEDS = ("einops", "efficientnet_pytorch")
#: the bench geometry (module docstring): range, voxel, image (H, W)
BENCH_RANGE = (-51.2, -25.6, -3.0, 51.2, 25.6, 1.0)
BENCH_VOXEL = (0.4, 0.4, 4.0)
BENCH_IMAGE = (96, 160)
#: the camera grid's height: the official YAML's ``zbound`` (one 20 m slab; as many slices as the point-cloud grid)
BENCH_CAMERA_ZBOUND = (-10.0, 10.0, 20.0)


def is_bm2cp_checkout(repo: Optional[str]) -> bool:
    """Whether ``repo`` holds BM2CP's model and OPV2V YAML (and so is timed as BM2CP)."""
    return bool(repo) and all(os.path.isfile(os.path.join(repo, p)) for p in (
        os.path.join(*OFFICIAL_BM2CP["module"].split(".")) + ".py", OFFICIAL_BM2CP["hypes"]))


def missing_official_deps(names: Sequence[str] = OFFICIAL_BM2CP_NEEDS) -> tuple:
    """The packages of ``names`` not installed (looked up on ``sys.path`` itself, so an inert stand-in an
    earlier official build installed does not count)."""
    out = []
    for n in names:
        if isinstance(sys.modules.get(n), _InertModule) or n not in sys.modules:
            if importlib.machinery.PathFinder.find_spec(n) is None:
                out.append(n)
    return tuple(out)


def skip_reason(missing: Sequence[str]) -> str:
    """The ``skipped`` line of a run without the official model's packages."""
    names = " ".join(missing)
    return (f"BM2CP's official code needs {', '.join(missing)} (not installed; no dependency of ours): "
            f"install {'it' if len(missing) == 1 else 'them'} beside the project, e.g. pip install --target DIR "
            f"{names}, and run with PYTHONPATH=DIR")


def bm2cp_official_hypes(parse: bool = True, lidar_range: Sequence[float] = BENCH_RANGE,
                         voxel_size: Sequence[float] = BENCH_VOXEL, image_hw: Sequence[int] = BENCH_IMAGE,
                         camera_zbound: Sequence[float] = BENCH_CAMERA_ZBOUND) -> dict:
    """Our BM2CP-LC at BM2CP's ``opv2v_bm2cp.yaml`` (the shipped file already holds its recipe: 64-channel
    PillarVFE, EfficientNet-B0 with stride-8 neck, 48 LID bins over [2, 50] m, ResNet BEV [3, 4, 5], shrink
    stride 2, multi-scale attention fusion, Adam 0.002) at range ``lidar_range``, voxel ``voxel_size`` and
    images ``image_hw`` (H, W); the camera grid's x / y are the point-cloud grid's, its z ``camera_zbound``
    (the official YAML's). ``parse=False``: before the parser."""
    from opencood_radar.config.hypes_files import resolve_hypes_path
    from opencood_radar.config.load import parse_hypes, read_yaml
    from .official import set_geometry

    rng, vox = [float(v) for v in lidar_range], [float(v) for v in voxel_size]
    path = resolve_hypes_path("opv2v_r/bm2cp_lc.yaml")
    h = set_geometry(copy.deepcopy(read_yaml(path)), vox, rng)
    gc = h["model"]["args"]["img_params"]["grid_conf"]
    gc["xbound"], gc["ybound"] = [rng[0], rng[3], vox[0]], [rng[1], rng[4], vox[1]]
    gc["zbound"] = [float(v) for v in camera_zbound]
    h["camera"]["final_dim"] = [int(image_hw[0]), int(image_hw[1])]
    return parse_hypes(h, source=f"{path} at BM2CP's opv2v_bm2cp.yaml (bench geometry)") if parse else h


def official_bm2cp_yaml(repo: str, lidar_range: Sequence[float] = BENCH_RANGE,
                        image_hw: Sequence[int] = BENCH_IMAGE) -> dict:
    """The checkout's ``opv2v_bm2cp.yaml`` at the bench geometry: range (dataset, point-cloud branch, camera
    x / y bounds; its ``zbound`` is kept), ``final_dim``, device ``cpu``; the scatter grid filled as its YAML
    parser does."""
    import yaml

    with open(os.path.join(repo, OFFICIAL_BM2CP["hypes"])) as f:
        h = yaml.safe_load(f)
    rng = [float(v) for v in lidar_range]
    h["preprocess"]["cav_lidar_range"] = rng
    a = h["model"]["args"]
    a["device"] = "cpu"
    a["pc_params"]["lidar_range"] = rng
    ip = a["img_params"]
    vx, vy = ip["grid_conf"]["xbound"][2], ip["grid_conf"]["ybound"][2]
    ip["grid_conf"] = dict(ip["grid_conf"], xbound=[rng[0], rng[3], vx], ybound=[rng[1], rng[4], vy])
    ip["data_aug_conf"] = dict(ip["data_aug_conf"], final_dim=[int(image_hw[0]), int(image_hw[1])])
    a["pc_params"]["point_pillar_scatter"].pop("grid_size", None)
    fill_grid_size(a["pc_params"], h["preprocess"]["args"]["voxel_size"], rng)
    return h


@contextlib.contextmanager
def _efficientnet_from_name():
    """``EfficientNet.from_pretrained`` answered by ``from_name`` (same network, random weights, no download)."""
    from efficientnet_pytorch import EfficientNet

    orig = EfficientNet.__dict__["from_pretrained"]

    def from_pretrained(cls, model_name, weights_path=None, advprop=False, in_channels=3, num_classes=1000, **kw):
        return cls.from_name(model_name, in_channels=in_channels, num_classes=num_classes, **kw)

    EfficientNet.from_pretrained = classmethod(from_pretrained)
    try:
        yield
    finally:
        EfficientNet.from_pretrained = orig


def build_official_bm2cp(repo: str, lidar_range: Sequence[float] = BENCH_RANGE, image_hw: Sequence[int] = BENCH_IMAGE):
    """``(model, yaml)``: the checkout's ``PointPillarBM2CP`` at :func:`official_bm2cp_yaml` (seed 0, CPU).
    A checkout without the files is a ValueError; missing packages are a ModuleNotFoundError naming them."""
    import torch

    check_checkout(repo, OFFICIAL_BM2CP, "--official_bm2cp_repo")
    missing = missing_official_deps()
    if missing:
        raise ModuleNotFoundError(skip_reason(missing))
    h = official_bm2cp_yaml(repo, lidar_range, image_hw)
    cls = getattr(import_from_checkout(repo, OFFICIAL_BM2CP["module"]), OFFICIAL_BM2CP["cls"])
    with _efficientnet_from_name(), open(os.devnull, "w") as null, contextlib.redirect_stdout(null):
        torch.manual_seed(0)  # (its constructor prints parameter counts: silenced)
        model = cls(h["model"]["args"])
    return model, h


def official_depth_bins(depth_map, d_min: float, d_max: float, num_bins: int, mode: str = "LID"):
    """Our depth map (metres along the optical axis, 0 = none) as the official dataset writes its ``depth_map``:
    per pixel the depth level ``bisect_left(starts, d) - 1`` over the bin starts (so a depth on a bin start falls
    in the bin below it, and one beyond ``d_max`` in the last bin), -1 where there is no depth or it is below
    ``d_min``. Same shape, float."""
    import torch

    from opencood_radar.models.camera.depth_bins import depth_bin_edges

    starts = depth_bin_edges(d_min, d_max, num_bins, mode)[:-1].to(depth_map.device)
    d = depth_map.to(torch.float32)
    level = torch.searchsorted(starts, d.contiguous(), side="left") - 1
    return torch.where(d >= d_min, level, torch.full_like(level, -1)).to(torch.float32)


def official_bm2cp_inputs(batch: dict, grid_conf: dict) -> dict:
    """The official ``PointPillarBM2CP.forward``'s ``data_dict`` from our collated batch (``batch["ego"]``-level
    dict of :class:`RadarIntermediateFusionDataset` with cameras); ``grid_conf``: the official ``img_params``
    ``grid_conf`` (its ``ddiscr`` and ``mode`` give the depth levels).

    * ``image_inputs``: ``imgs`` (N, Ncam, 3, H, W) as ours (normalised, at ``final_dim``); ``rots`` (N, Ncam, 3, 3)
      and ``trans`` (N, Ncam, 3): the rotation and translation of our ``extrinsics`` (optical camera -> CAV LiDAR,
      what its ``get_geometry`` applies after ``intrins^-1``); ``intrins`` ours (for the H x W image); ``post_rots``
      identity, ``post_trans`` zero (no image augmentation: its dataset writes the same); ``depth_map``
      (N, Ncam, H, W) depth levels, -1 = none (:func:`official_depth_bins`);
    * ``processed_lidar`` (voxel_features, voxel_coords [cav, z, y, x], voxel_num_points), ``record_len``,
      ``pairwise_t_matrix`` (B, L, L, 4, 4): ours as they are.

    The official forward writes into ``depth_map``: give each call :func:`fresh_official_inputs`."""
    import torch

    im = batch["image_inputs"]
    E = im["extrinsics"]
    N, Ncam = E.shape[:2]
    d_min, d_max, bins = (float(v) for v in grid_conf["ddiscr"])
    depth = official_depth_bins(im["depth_map"][:, :, 0], d_min, d_max, int(bins), grid_conf.get("mode", "LID"))
    image_inputs = {"imgs": im["imgs"], "rots": E[..., :3, :3].contiguous(), "trans": E[..., :3, 3].contiguous(),
                    "intrins": im["intrins"],
                    "post_rots": torch.eye(3, dtype=E.dtype).expand(N, Ncam, 3, 3).contiguous(),
                    "post_trans": torch.zeros(N, Ncam, 3, dtype=E.dtype), "depth_map": depth}
    record_len = batch["record_len"]
    if not torch.is_tensor(record_len):
        record_len = torch.tensor(list(record_len), dtype=torch.long)
    lid = batch["processed_lidar"]
    return {"image_inputs": image_inputs,
            "processed_lidar": {k: lid[k] for k in ("voxel_features", "voxel_coords", "voxel_num_points")},
            "record_len": record_len, "pairwise_t_matrix": batch["pairwise_t_matrix"]}


def fresh_official_inputs(inputs: dict) -> dict:
    """``inputs`` with a new copy of ``image_inputs.depth_map`` (the official forward overwrites it)."""
    im = dict(inputs["image_inputs"], depth_map=inputs["image_inputs"]["depth_map"].clone())
    return dict(inputs, image_inputs=im)


def first_forward_diffs(ours, theirs, batch: dict, inputs: dict) -> Dict:
    """The eval-mode comparison of the module docstring: ``{first_forward: {psm, rm}, stages: {point_cloud_voxels,
    camera_voxels}, official_send_rule: {psm, rm}}`` (max |ours - official|)."""
    import torch

    cap: Dict = {}
    hooks = [theirs.scatter.register_forward_hook(
                 lambda m, i, o: cap.__setitem__("pc_theirs", o["spatial_features_3d"].clone())),
             theirs.fusion.register_forward_pre_hook(lambda m, a: cap.__setitem__("cam_theirs", a[0])),
             ours.pillar.register_forward_hook(lambda m, i, o: cap.__setitem__("pc_ours", o)),
             ours.camera.register_forward_hook(lambda m, i, o: cap.__setitem__("cam_ours", o["camera_voxels"]))]

    def mx(a, b):
        return float((a.reshape(b.shape).float() - b.float()).abs().max())

    ours.eval(), theirs.eval()
    try:
        with torch.no_grad():
            o_ours, o_theirs = ours(batch), theirs(fresh_official_inputs(inputs))
    finally:
        for h in hooks:
            h.remove()
    out = {"first_forward": {k: mx(o_ours[k], o_theirs[k]) for k in ("psm", "rm")},
           "stages": {"point_cloud_voxels": mx(cap["pc_ours"], cap["pc_theirs"]),
                      "camera_voxels": mx(cap["cam_ours"], cap["cam_theirs"])}}

    def every_second_cav_whole(m, i, o):  # the official send rule (module docstring)
        masks, rate = o
        masks = masks.clone()
        masks[::2] = 1.0
        return masks, rate

    hooks = [ours.pipeline.communication.register_forward_hook(every_second_cav_whole)]
    try:
        with torch.no_grad():
            o2 = ours(batch)
    finally:
        for h in hooks:
            h.remove()
    out["official_send_rule"] = {k: mx(o2[k], o_theirs[k]) for k in ("psm", "rm")}
    return out


def bench_official_bm2cp_train_step(repo: str, repeats: int, cavs: int = 3, frames: int = 3) -> Dict:
    """The figures of the module docstring (timings, parameter counts, first-forward differences)."""
    import torch

    from opencood_radar.models.official_checkpoints import load_official
    from opencood_radar.registry import create_loss, create_model
    from opencood_radar.training.optim import setup_optimizer

    theirs, off_yaml = build_official_bm2cp(repo)
    hypes = bm2cp_official_hypes()
    batch = simulated_batch(hypes, cavs, frames, cameras=True)
    inputs = official_bm2cp_inputs(batch, off_yaml["model"]["args"]["img_params"]["grid_conf"])
    torch.manual_seed(0)
    ours = create_model(hypes)
    sd = theirs.state_dict()
    layout, skipped = load_official(ours, sd, OFFICIAL_BM2CP["layout"])
    diffs = first_forward_diffs(ours, theirs, batch, inputs)
    crit = create_loss(hypes)
    opt = {"ours": setup_optimizer(hypes, ours), "official": setup_optimizer(hypes, theirs)}
    times = time_official_pair({"ours": ours, "official": theirs},
                               {"ours": lambda: ours(batch), "official": lambda: theirs(fresh_official_inputs(inputs))},
                               crit, batch["label_dict"], opt, repeats)
    params = dict(theirs.named_parameters())
    im = batch["image_inputs"]["imgs"]
    nx, ny, nz = hypes["model"]["args"]["pc_params"]["point_pillar_scatter"]["grid_size"]
    return {"official": f"{OFFICIAL_BM2CP['source']} {OFFICIAL_BM2CP['module']}.{OFFICIAL_BM2CP['cls']}",
            "hypes": OFFICIAL_BM2CP["hypes"], "layout": layout,
            "grid": f"{nx}x{ny}x{nz}", "geometry": f"range {list(BENCH_RANGE)}, voxel {list(BENCH_VOXEL)}, grid {nx}x{ny}x{nz}, images "
                        f"{im.shape[1]} x {im.shape[-2]}x{im.shape[-1]} per CAV",
            "cavs": int(batch["record_len"].sum()), "cameras": int(im.shape[1]),
            "lidar_pillars": int(batch["processed_lidar"]["voxel_num_points"].shape[0]),
            "parameters_ours": sum(p.numel() for p in ours.parameters()),
            "parameters_official": sum(p.numel() for p in theirs.parameters()),
            "parameters_official_never_run": sum(params[k].numel() for k in skipped if k in params),
            "repeats": max(1, repeats), **times,
            "max_abs_diff_first_forward": diffs["first_forward"], "max_abs_diff_stages": diffs["stages"],
            "max_abs_diff_official_send_rule": diffs["official_send_rule"]}


def bm2cp_rows(r: Dict) -> list:
    """The section rows of a BM2CP result."""
    return [{"figure": f"{what} (BM2CP-LC, bench grid {r['grid']}, "
                       f"{r['cavs']} CAVs x {r['cameras']} cameras)",
             "ours_ms": r[f"{key}_ours_ms"], "official_ms": r[f"{key}_official_ms"],
             "ours/official (wall)": r[f"{key}_ratio_wall"], "ours/official (cpu)": r[f"{key}_ratio_cpu"]}
            for what, key in (("train step", "step"), ("forward", "forward"))]


def section_official_bm2cp(repo: str, repeats: int) -> Dict:
    """The BM2CP part of the section: ``{"skipped": reason}`` without the packages, else the figures and rows
    (a folder that is no BM2CP checkout is a ValueError naming the missing file)."""
    check_checkout(repo, OFFICIAL_BM2CP, "--official_bm2cp_repo")
    missing = missing_official_deps()
    if missing:
        return {"skipped": skip_reason(missing), "rows": []}
    r = bench_official_bm2cp_train_step(repo, repeats=repeats)
    return {"rows": bm2cp_rows(r), **r}


def section_official_with_bm2cp(quick: bool, repeats: int, official_repo: Optional[str] = None,
                                official_bm2cp_repo: Optional[str] = None, **_) -> Dict:
    """The bench's ``official`` section: Where2comm-L against V2X-R's checkout ``official_repo``
    (:func:`.official.section_official`), BM2CP-LC against BM2CP's checkout ``official_bm2cp_repo`` (also when
    ``official_repo`` is a BM2CP checkout), its figures the flat ``bm2cp_*`` keys (the report prints scalars).
    Skipped with the reason when no checkout is given; the BM2CP part alone skipped (``bm2cp_skipped``) when the
    packages its official code imports are missing."""
    if official_repo and not official_bm2cp_repo and is_bm2cp_checkout(official_repo) \
            and not os.path.isfile(os.path.join(official_repo, OFFICIAL_WHERE2COMM["hypes"])):
        official_repo, official_bm2cp_repo = None, official_repo
    if not official_repo and not official_bm2cp_repo:
        return {"skipped": "no official checkout given (--official_repo CHECKOUT of "
                           f"{OFFICIAL_WHERE2COMM['source']}, --official_bm2cp_repo CHECKOUT of {OFFICIAL_BM2CP['source']})",
                "rows": []}
    n = 1 if quick else repeats
    out: Dict = {"rows": []}
    if official_repo:
        r = bench_official_train_step(official_repo, repeats=n)
        out.update(r, rows=where2comm_rows(r))
    else:
        out["where2comm"] = f"not run (no --official_repo CHECKOUT of {OFFICIAL_WHERE2COMM['source']})"
    if official_bm2cp_repo:
        b = section_official_bm2cp(official_bm2cp_repo, repeats=n)
        out["rows"] += b.pop("rows")
        for k, v in b.items():
            if isinstance(v, dict):  # the differences per output / stage
                out.update({f"bm2cp_{k}.{kk}": vv for kk, vv in v.items()})
            else:
                out[f"bm2cp_{k}"] = v
    return out
