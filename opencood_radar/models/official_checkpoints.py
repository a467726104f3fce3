"""Load a checkpoint saved by an official code base (MediaBrain's Where2comm, OpenCOOD / V2X-R, BM2CP) into ours.

A layout is a table of module groups: ``(official prefix, our prefix)``, and where the two code bases name or
order a module's layers differently (Scope's temporal LSTM and deformable fusion) a list of ``renames``
(official regex -> our name) applied first, by name. Within a group the two models hold the
same modules (the same layers, declared in the same order: that is how each pair below was read off the official
module definitions), so the official tensors are taken in their state-dict order and given our names in ours,
each pair checked for equal shape. Official tensors that carry no learned state in our model (fixed Gaussian
smoothing kernels, which ours computes from the YAML; EfficientNet's classifier head, which neither model runs)
are listed per layout as ``skip``; fixed buffers of ours that the YAML determines (``keep_ours``) keep their
built values. Nothing else may be left over, and every one of our keys must be filled (a strict load). tests/test_models/test_official_checkpoints.py loads key lists
produced by the official constructors (scripts/official_checkpoint_fixture.py) for every layout.

``load_official(model, path_or_state_dict, layout)``; ``layout="auto"`` picks the layout whose key groups match.
"""
from __future__ import annotations

import re
from typing import Dict, List, Mapping, Sequence, Tuple

import torch

from opencood_radar.errors import CheckpointError

# (official prefix, our prefix); "" our prefix never occurs
_PILLAR = ("pillar_vfe.", "branches.lidar.vfe.")
_W2C_TAIL = [
    ("shrink_conv.", "pipeline.shrink."),
    ("cls_head.", "pipeline.head.cls_head."),
    ("reg_head.", "pipeline.head.reg_head."),
    ("dir_head.", "pipeline.head.dir_head."),
]

_UNET_STAGE = {"1": "down1", "2": "down2", "7": "up1", "8": "up2"}  # Scope's STPN stages -> ours


def _scope_unet(m: "re.Match") -> str:
    """``lstmcell.U_i.conv7_2.weight`` -> ``temporal.U.i.up1.1.0.weight`` (a conv; ``bn`` -> ``.1``)."""
    gate, kind, stage, j, rest = m.group(1), m.group(2), m.group(3), m.group(4), m.group(5)
    return f"temporal.{gate[0]}.{gate[2]}.{_UNET_STAGE[stage]}.{int(j) - 1}.{0 if kind == 'conv' else 1}.{rest}"


def _stage_pair(ours: str):
    def sub(m: "re.Match") -> str:
        return f"temporal.{ours}.{int(m.group(2)) - 1}.{0 if m.group(1) == 'conv' else 1}.{m.group(3)}"
    return sub


#: Scope (V2X-R ``point_pillar_scope.py``): renamed by name (regex -> ours), the rest by the groups
_SCOPE_RENAMES = [
    (r"^temporal_fusion\.mtf_attention\.conv1\.(.+)$", r"temporal.gate_conv.\1"),
    (r"^temporal_fusion\.sync_lstm\.init_c$", "temporal.init_c"),
    (r"^temporal_fusion\.sync_lstm\.(conv|bn)_pre_(\d)\.(.+)$", _stage_pair("compress")),
    (r"^temporal_fusion\.sync_lstm\.(conv|bn)_after_(\d)\.(.+)$", _stage_pair("expand")),
    (r"^temporal_fusion\.sync_lstm\.lstmcell\.b_([ifco])$", r"temporal.b.\1"),
    (r"^temporal_fusion\.sync_lstm\.lstmcell\.([UV]_[ifco])\.(conv|bn)(\d)_(\d)\.(.+)$", _scope_unet),
    (r"^fusion_net\.fuse_modules\.(\d+)\.pos_embedding\.(.+)$", r"collaboration.fusers.\1.pos_embedding.\2"),
    (r"^fusion_net\.fuse_modules\.(\d+)\.transformer_layer\.layers\.0\.1\.norm\.(.+)$", r"collaboration.fusers.\1.norm.\2"),
    (r"^fusion_net\.fuse_modules\.(\d+)\.transformer_layer\.layers\.0\.1\.fn\.cross_attn\.(.+)$",
     r"collaboration.fusers.\1.attn.\2"),
    (r"^fusion_net\.fuse_modules\.(\d+)\.transformer_layer\.layers\.0\.2\.norm\.(.+)$", r"collaboration.fusers.\1.ffn_norm.\2"),
    (r"^fusion_net\.fuse_modules\.(\d+)\.transformer_layer\.layers\.0\.2\.fn\.net\.(.+)$", r"collaboration.fusers.\1.ffn.\2"),
]

LAYOUTS: Dict[str, dict] = {
    # MediaBrain-SJTU/Where2comm point_pillar_where2comm.py (ResNet or plain BaseBEVBackbone)
    "where2comm_mediabrain": {
        "groups": [_PILLAR, ("backbone.", "pipeline.backbone."), *_W2C_TAIL],
        "skip": [r"^fusion_net\.naive_communication\.gaussian_filter\."],
    },
    # OpenCOOD's / V2X-R's point_pillar_where2comm.py: the same module names as MediaBrain's
    "where2comm_opencood": {
        "groups": [_PILLAR, ("backbone.", "pipeline.backbone."), *_W2C_TAIL],
        "skip": [r"^fusion_net\.naive_communication\.gaussian_filter\."],
    },
    # byzhaoAI/BM2CP point_pillar_bm2cp.py
    "bm2cp": {
        "groups": [
            ("camencode.trunk.", "camera.encoder.trunk."),
            ("camencode.up1.", "camera.encoder.up1."),
            ("camencode.up2.", "camera.encoder.up2."),
            ("camencode.depth_head.", "camera.encoder.depth_head."),
            ("camencode.image_head.", "camera.encoder.image_head."),
            ("pillar_vfe.", "pillar.vfe."),
            ("fusion.img_fusion.", "modality_fusion.img_fusion."),
            ("fusion.multigate.", "modality_fusion.multigate."),
            ("fusion.multifuse.", "modality_fusion.multifuse."),
            ("backbone.", "pipeline.backbone."),
            ("shrink_conv.", "pipeline.shrink."),
            ("cls_head.", "pipeline.head.cls_head."),
            ("reg_head.", "pipeline.head.reg_head."),
            ("dir_head.", "pipeline.head.dir_head."),
        ],
        # EfficientNet-B0's classifier head (conv head, its BN, fc): built by efficientnet_pytorch, never run
        "skip": [r"^camencode\.trunk\._(conv_head|bn1|fc)\."],
    },
    # ylwhxht/V2X-R point_pillar_scope.py (LiDAR Scope)
    "v2xr_scope": {
        "renames": _SCOPE_RENAMES,
        "groups": [("pillar_vfe.", "lidar.vfe."), ("backbone.", "backbone."),
                   ("shrink_conv.", "shrink."), ("cls_head.", "head.cls_head."), ("reg_head.", "head.reg_head."),
                   ("dir_head.", "head.dir_head.")],
        # built by the official constructor, never run in its forward: the second VFE / backbone, the deformable
        # transformer's self-attention block (``out_attention`` off); fixed Gaussian kernels
        "skip": [r"^(pillar_vfe_2|backbone_2)\.", r"^fusion_net\.fuse_modules\.\d+\.transformer_layer\.layers\.0\.0\.",
                 r"^fusion_net\.naive_communication\.gaussian_filter\.", r"^late_fusion\.gaussian_filter\."],
    },
    # ylwhxht/V2X-R point_pillar_intermediate_lrf_MDD.py (AttFuse with MDD)
    "v2xr_attfuse_mdd": {
        "groups": [
            ("lidar_pillar_vfe.", "lidar.vfe."),
            ("radar_pillar_vfe.", "radar.vfe."),
            ("mdd.denoiser.", "mdd.denoiser."),
            ("backbone.", "backbone."),
            ("cls_head.", "head.cls_head."),
            ("reg_head.", "head.reg_head."),
            ("dir_head.", "head.dir_head."),
        ],
        # the diffusion schedule: fixed buffers computed from the YAML (ours computes them too)
        # ours holds the schedule as buffers computed from the YAML too (9 of them): kept as built
        "keep_ours": [r"^mdd\.schedule\."],
        "skip": [r"^mdd\.(betas|alphas_cumprod|alphas_cumprod_prev|sqrt_alphas_cumprod|sqrt_one_minus_alphas_cumprod|"
                 r"log_one_minus_alphas_cumprod|sqrt_recip_alphas_cumprod|sqrt_recipm1_alphas_cumprod|"
                 r"posterior_variance|posterior_log_variance_clipped|posterior_mean_coef1|posterior_mean_coef2)$"],
    },
}


def _unwrap(obj) -> Dict[str, torch.Tensor]:
    """A state dict from a checkpoint object: ``{state_dict|model_state_dict|model: ...}`` or the dict itself;
    a DataParallel ``module.`` prefix is dropped."""
    if isinstance(obj, Mapping):
        for k in ("state_dict", "model_state_dict", "model"):
            if isinstance(obj.get(k), Mapping):
                obj = obj[k]
                break
    if not isinstance(obj, Mapping) or not all(isinstance(v, torch.Tensor) for v in obj.values()):
        raise CheckpointError("official checkpoint: expected a state dict (name -> tensor)")
    return {(k[7:] if k.startswith("module.") else k): v for k, v in obj.items()}


def map_official_state_dict(official: Mapping[str, torch.Tensor], ours: Mapping[str, torch.Tensor],
                            layout: str) -> Dict[str, torch.Tensor]:
    """Official tensors renamed to our keys (see the module docstring); raises :class:`CheckpointError` naming
    the first group that does not pair up, and listing leftover official keys and unfilled keys of ours."""
    if layout not in LAYOUTS:
        raise CheckpointError(f"official checkpoint layout: expected one of {', '.join(LAYOUTS)}, got {layout!r}")
    spec = LAYOUTS[layout]
    skip = [re.compile(p) for p in spec.get("skip", [])]
    off_keys = [k for k in official if not any(p.search(k) for p in skip)]
    out: Dict[str, torch.Tensor] = {}
    used = set()
    for k in off_keys:  # by name first
        for pat, repl in spec.get("renames", []):
            if re.search(pat, k):
                b = re.sub(pat, repl, k)
                if b not in ours or tuple(ours[b].shape) != tuple(official[k].shape):
                    have = tuple(ours[b].shape) if b in ours else "absent"
                    raise CheckpointError(f"official checkpoint ({layout}): {k} {tuple(official[k].shape)} maps to "
                                          f"{b} ({have} in ours)")
                out[b] = official[k]
                used.add(k)
                break
    off_keys = [k for k in off_keys if k not in used]
    for op, mp in spec["groups"]:
        ok = [k for k in off_keys if k.startswith(op)]
        mk = [k for k in ours if k.startswith(mp)]
        if not ok and not mk:
            continue
        if len(ok) != len(mk):
            raise CheckpointError(f"official checkpoint ({layout}): group {op}* holds {len(ok)} tensors, "
                                  f"ours {mp}* holds {len(mk)} (different model configuration?)")
        for a, b in zip(ok, mk):
            if tuple(official[a].shape) != tuple(ours[b].shape):
                raise CheckpointError(f"official checkpoint ({layout}): {a} {tuple(official[a].shape)} does not fit "
                                      f"{b} {tuple(ours[b].shape)} (different model configuration?)")
            out[b] = official[a]
            used.add(a)
    for k in ours:
        if k not in out and any(re.search(p, k) for p in spec.get("keep_ours", [])):
            out[k] = ours[k]
    left = [k for k in off_keys if k not in used]
    missing = [k for k in ours if k not in out]
    if left or missing:
        raise CheckpointError(f"official checkpoint ({layout}): {len(left)} official key(s) with no place in ours "
                              f"{left[:5]}, {len(missing)} key(s) of ours not filled {missing[:5]}")
    return out


def guess_layout(official: Mapping[str, torch.Tensor], ours: Mapping[str, torch.Tensor]) -> str:
    """The layout whose mapping succeeds (MediaBrain's first of the identical Where2comm layouts)."""
    errors = []
    for name in LAYOUTS:
        try:
            map_official_state_dict(official, ours, name)
            return name
        except CheckpointError as exc:
            errors.append(f"{name}: {exc}")
    raise CheckpointError("official checkpoint: no layout fits this model; " + "; ".join(errors))


def load_official(model: torch.nn.Module, path_or_state_dict, layout: str = "auto") -> Tuple[str, List[str]]:
    """Load an official checkpoint (a path or a state dict) strictly into ``model``.

    Returns ``(layout, skipped)``: the layout used and the official keys left out by its ``skip`` list."""
    if isinstance(path_or_state_dict, (str, bytes)) or hasattr(path_or_state_dict, "__fspath__"):
        try:
            obj = torch.load(path_or_state_dict, map_location="cpu", weights_only=True)
        except (OSError, RuntimeError, ValueError) as exc:
            raise CheckpointError(f"{path_or_state_dict}: cannot read the official checkpoint ({exc})") from exc
    else:
        obj = path_or_state_dict
    official = _unwrap(obj)
    ours = model.state_dict()
    if layout == "auto":
        layout = guess_layout(official, ours)
    mapped = map_official_state_dict(official, ours, layout)
    result = model.load_state_dict(mapped, strict=True)
    if result.missing_keys or result.unexpected_keys:  # strict raises first; kept for clarity
        raise CheckpointError(f"official checkpoint ({layout}): {result}")
    skip = [re.compile(p) for p in LAYOUTS[layout].get("skip", [])]
    return layout, [k for k in official if any(p.search(k) for p in skip)]


def official_layouts() -> Sequence[str]:
    return tuple(LAYOUTS)
