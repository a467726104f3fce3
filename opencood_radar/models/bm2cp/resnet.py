"""ResNet building blocks in plain torch with torchvision's parameter names.

:class:`ResNetTrunk` is the ImageNet ResNet body (``conv1``, ``bn1``, ``layer1``-``layer4``; no ``avgpool`` /
``fc``): a user's torchvision ``resnet18`` / ``resnet34`` / ``resnet50`` state_dict loads into it key for key
(``fc.*`` is reported and ignored) through :func:`load_resnet_weights`. Nothing is ever downloaded.
:class:`BasicBlock` / :class:`Bottleneck` are shared with the BEV backbone
(:mod:`~opencood_radar.models.bm2cp.resnet_bev_backbone`).
"""
from __future__ import annotations

import os
from typing import Dict, List, Optional, Sequence

import torch
import torch.nn as nn

from opencood_radar.errors import CheckpointError, ModelConfigError


def conv3x3(c_in: int, c_out: int, stride: int = 1) -> nn.Conv2d:
    return nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1, bias=False)


def conv1x1(c_in: int, c_out: int, stride: int = 1) -> nn.Conv2d:
    return nn.Conv2d(c_in, c_out, 1, stride=stride, bias=False)


class BasicBlock(nn.Module):
    """Two 3x3 convs with a residual (``conv1, bn1, conv2, bn2``, optional ``downsample`` = 1x1 conv + BN)."""

    expansion = 1

    def __init__(self, c_in: int, planes: int, stride: int = 1, downsample: Optional[nn.Module] = None):
        super().__init__()
        self.conv1 = conv3x3(c_in, planes, stride)
        self.bn1 = nn.BatchNorm2d(planes)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = conv3x3(planes, planes)
        self.bn2 = nn.BatchNorm2d(planes)
        self.downsample = downsample

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        idt = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + idt)


class Bottleneck(nn.Module):
    """1x1 -> 3x3 (stride here, torchvision's "V1.5") -> 1x1 x4, with a residual."""

    expansion = 4

    def __init__(self, c_in: int, planes: int, stride: int = 1, downsample: Optional[nn.Module] = None):
        super().__init__()
        self.conv1 = conv1x1(c_in, planes)
        self.bn1 = nn.BatchNorm2d(planes)
        self.conv2 = conv3x3(planes, planes, stride)
        self.bn2 = nn.BatchNorm2d(planes)
        self.conv3 = conv1x1(planes, planes * 4)
        self.bn3 = nn.BatchNorm2d(planes * 4)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = downsample

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        idt = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.relu(self.bn2(self.conv2(out)))
        out = self.bn3(self.conv3(out))
        return self.relu(out + idt)


def make_res_layer(block, c_in: int, planes: int, blocks: int, stride: int) -> nn.Sequential:
    """``blocks`` residual blocks, the first with ``stride`` and a 1x1 projection when the shape changes."""
    if blocks < 1:
        raise ModelConfigError(f"ResNet layer: expected at least one block, got {blocks}")
    down = None
    if stride != 1 or c_in != planes * block.expansion:
        down = nn.Sequential(conv1x1(c_in, planes * block.expansion, stride), nn.BatchNorm2d(planes * block.expansion))
    layers = [block(c_in, planes, stride, down)]
    layers += [block(planes * block.expansion, planes) for _ in range(1, blocks)]
    return nn.Sequential(*layers)


def init_resnet_(module: nn.Module) -> None:
    """torchvision's initialisation: Kaiming-normal (fan_out, ReLU) convs, BN weight 1 / bias 0."""
    for m in module.modules():
        if isinstance(m, (nn.Conv2d, nn.ConvTranspose2d)):
            nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
        elif isinstance(m, (nn.BatchNorm2d, nn.GroupNorm)):
            nn.init.constant_(m.weight, 1.0)
            nn.init.constant_(m.bias, 0.0)


# name -> (block, blocks per layer)
RESNET_SPECS = {
    "resnet18": (BasicBlock, (2, 2, 2, 2)),
    "resnet34": (BasicBlock, (3, 4, 6, 3)),
    "resnet50": (Bottleneck, (3, 4, 6, 3)),
}


class ResNetTrunk(nn.Module):
    """ImageNet ResNet body: ``conv1`` 7x7/2 -> ``bn1`` -> ReLU -> max-pool 3x3/2 -> ``layer1`` (stride 4) ..
    ``layer4`` (stride 32). ``base_channels`` (64 = torchvision) scales every width (a narrower trunk for tiny
    CPU runs; pretrained weights need 64). ``channels`` lists the widths of layer1..layer4."""

    def __init__(self, name: str = "resnet18", base_channels: int = 64):
        super().__init__()
        if name not in RESNET_SPECS:
            raise ModelConfigError(
                f"img_params.image_encoder.name: expected one of {', '.join(RESNET_SPECS)}, got {name!r}")
        block, layers = RESNET_SPECS[name]
        w = int(base_channels)
        if w < 1:
            raise ModelConfigError(f"img_params.image_encoder.base_channels: expected >= 1, got {base_channels!r}")
        self.name = name
        self.conv1 = nn.Conv2d(3, w, 7, stride=2, padding=3, bias=False)
        self.bn1 = nn.BatchNorm2d(w)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, stride=2, padding=1)
        c = w
        self.channels: List[int] = []
        for i, (n, s) in enumerate(zip(layers, (1, 2, 2, 2))):
            planes = w * 2 ** i
            setattr(self, f"layer{i + 1}", make_res_layer(block, c, planes, n, s))
            c = planes * block.expansion
            self.channels.append(c)
        init_resnet_(self)

    def forward(self, x: torch.Tensor) -> Dict[str, torch.Tensor]:
        """Reads (M, 3, H, W); writes ``{layer1: stride 4, layer2: 8, layer3: 16, layer4: 32}`` feature maps."""
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        out = {}
        for i in range(1, 5):
            x = getattr(self, f"layer{i}")(x)
            out[f"layer{i}"] = x
        return out


IGNORED_PREFIXES = ("fc.",)  # torchvision's classifier: not part of the trunk


def _unwrap_state_dict(obj, path: str) -> Dict[str, torch.Tensor]:
    if isinstance(obj, dict) and obj and all(isinstance(v, torch.Tensor) for v in obj.values()):
        sd = obj
    elif isinstance(obj, dict):
        for key in ("state_dict", "model", "model_state_dict"):
            if isinstance(obj.get(key), dict):
                return _unwrap_state_dict(obj[key], path)
        raise CheckpointError(f"{path}: expected a ResNet state_dict (name -> tensor), got a dict with keys "
                              f"{sorted(map(str, obj))[:8]}")
    else:
        raise CheckpointError(f"{path}: expected a ResNet state_dict, got {type(obj).__name__}")
    return {(k[7:] if k.startswith("module.") else k): v for k, v in sd.items()}


def load_resnet_weights(trunk: ResNetTrunk, state_dict_or_path, source: str = "state_dict") -> dict:
    """Load torchvision-named ResNet weights into ``trunk`` (strict on the trunk's keys and shapes).

    Accepts a state_dict or a path to a ``torch.save``'d one (plain, or under ``state_dict`` / ``model``;
    ``module.`` prefixes stripped). ``fc.*`` keys are ignored. Raises :class:`CheckpointError` naming the
    file and the missing / unexpected / mis-shaped keys. Returns ``{loaded: [keys], ignored: [keys]}``.
    """
    if isinstance(state_dict_or_path, (str, os.PathLike)):
        path = os.fspath(state_dict_or_path)
        if not os.path.isfile(path):
            raise CheckpointError(f"img_params.image_encoder.pretrained: {path}: file not found (weights are never "
                                  f"downloaded; save a torchvision state_dict there, or set pretrained: null)")
        try:
            obj = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as exc:
            raise CheckpointError(f"{path}: cannot read the ResNet weights ({type(exc).__name__}: {exc})") from exc
        source = path
    else:
        obj = state_dict_or_path
    sd = _unwrap_state_dict(obj, source)
    own = trunk.state_dict()
    ignored = sorted(k for k in sd if k.startswith(IGNORED_PREFIXES))
    given = {k: v for k, v in sd.items() if not k.startswith(IGNORED_PREFIXES)}
    missing = sorted(set(own) - set(given))
    unexpected = sorted(set(given) - set(own))
    bad = sorted(k for k in set(own) & set(given) if tuple(own[k].shape) != tuple(given[k].shape))
    if missing or unexpected or bad:
        parts = []
        if missing:
            parts.append(f"missing {len(missing)} key(s) (e.g. {', '.join(missing[:4])})")
        if unexpected:
            parts.append(f"unexpected {len(unexpected)} key(s) (e.g. {', '.join(unexpected[:4])})")
        if bad:
            parts.append("shape mismatch for " + ", ".join(
                f"{k} {tuple(given[k].shape)} vs {tuple(own[k].shape)}" for k in bad[:4]))
        raise CheckpointError(f"{source}: not a torchvision {trunk.name} state_dict for this trunk: " + "; ".join(parts))
    trunk.load_state_dict(given, strict=True)
    return {"loaded": sorted(given), "ignored": ignored}


def layer_channels(name: str, base_channels: int = 64) -> Sequence[int]:
    block, _ = RESNET_SPECS[name]
    return [base_channels * 2 ** i * block.expansion for i in range(4)]
