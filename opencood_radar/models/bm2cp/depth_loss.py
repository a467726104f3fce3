"""``point_pillar_depth_loss``: the detection loss plus BM2CP's optional depth supervision.

Use with ``model.args.img_params.depth_supervision: true`` (the model then returns ``depth_logits`` and
``depth_target``). ``loss.args``: those of ``point_pillar_loss`` plus ``depth_weight`` (default 1.0).
This module is imported by the loss registry (not by the model package), so that it may import the loss.
"""
from __future__ import annotations

import torch

from opencood_radar.errors import ModelConfigError
from opencood_radar.loss.point_pillar_loss import PointPillarLoss
from opencood_radar.registry import LOSSES
from .depth import depth_supervision_loss


@LOSSES.register()
class PointPillarDepthLoss(PointPillarLoss):
    def __init__(self, args: dict):
        a = dict(args or {})
        try:
            weight = float(a.pop("depth_weight", 1.0))
        except (TypeError, ValueError):
            raise ModelConfigError(f"loss.args.depth_weight: expected a number, got {args.get('depth_weight')!r}") from None
        if weight < 0:
            raise ModelConfigError(f"loss.args.depth_weight: expected >= 0, got {weight}")
        super().__init__(a)
        self.depth_weight = weight

    def forward(self, output_dict: dict, label_dict: dict) -> torch.Tensor:
        """Detection loss (:class:`PointPillarLoss`) + ``depth_weight`` x :func:`depth_supervision_loss`."""
        for k in ("depth_logits", "depth_target"):
            if k not in output_dict:
                raise KeyError(f"PointPillarDepthLoss: output_dict has no {k!r}; set model.args.img_params."
                               f"depth_supervision: true (and give the camera a depth_map)")
        det = super().forward(output_dict, label_dict)
        depth = depth_supervision_loss(output_dict["depth_logits"], output_dict["depth_target"])
        total = det + self.depth_weight * depth.to(det.dtype)
        self.loss_dict = dict(self.loss_dict, total_loss=total.detach(), depth_loss=depth.detach())
        return total

    def logging(self, epoch: int, batch_id: int, batch_len: int, writer=None, pbar=None) -> str:
        msg = super().logging(epoch, batch_id, batch_len, writer=writer, pbar=pbar)
        if writer is not None:
            writer.add_scalar("Depth_loss", float(self.loss_dict["depth_loss"]), epoch * batch_len + batch_id)
        return msg
