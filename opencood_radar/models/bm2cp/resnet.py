"""ResNet building blocks in plain torch with torchvision's parameter names.

:class:`ResNetTrunk` is the ImageNet ResNet body (``conv1``, ``bn1``, ``layer1``-``layer4``; no ``avgpool`` /
``fc``): a user's torchvision ``resnet18`` / ``resnet34`` / ``resnet50`` state_dict loads into it key for key
(``fc.*`` is reported and ignored) through :func:`load_resnet_weights`. Nothing is ever downloaded.
:class:`BasicBlock` / :class:`Bottleneck` live in :mod:`opencood_radar.models.bev.resblock` (shared with the BEV
backbones).
"""
from __future__ import annotations

from typing import Dict, List

import torch
import torch.nn as nn

from opencood_radar.errors import ModelConfigError
from ..bev.resblock import BasicBlock, Bottleneck, init_resnet_, make_res_layer
from ..camera.trunk_weights import load_trunk_weights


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

    def pyramid(self, x: torch.Tensor) -> List[torch.Tensor]:
        """The stride-4, -8, -16 and -32 maps (``layer1`` .. ``layer4``), widths :attr:`channels`."""
        f = self.forward(x)
        return [f[f"layer{i}"] for i in range(1, 5)]

    def forward(self, x: torch.Tensor) -> Dict[str, torch.Tensor]:
        """Reads (M, 3, H, W); writes ``{layer1: stride 4, layer2: 8, layer3: 16, layer4: 32}`` feature maps."""
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        out = {}
        for i in range(1, 5):
            x = getattr(self, f"layer{i}")(x)
            out[f"layer{i}"] = x
        return out


IGNORED_PREFIXES = ("fc.",)  # torchvision's classifier: not part of the trunk


def load_resnet_weights(trunk: ResNetTrunk, state_dict_or_path, source: str = "state_dict") -> dict:
    """Load torchvision-named ResNet weights into ``trunk`` (:func:`load_trunk_weights`; ``fc.*`` ignored)."""
    return load_trunk_weights(trunk, state_dict_or_path, IGNORED_PREFIXES, f"a torchvision {trunk.name} state_dict")
