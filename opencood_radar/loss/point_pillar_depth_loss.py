"""``point_pillar_depth_loss``: the detection loss plus BM2CP's optional depth supervision.

Use with ``model.args.img_params.depth_supervision: true`` (the model then returns ``depth_logits`` and
``depth_target``). ``loss.args``: those of ``point_pillar_loss`` plus ``depth_weight`` (default 1.0).
The depth term (:func:`depth_supervision_loss`) is the optional depth supervision of BM2CP's camera branch (not an
equation of our paper): where a LiDAR (or radar) point projects into a feature cell, BM2CP's guidance replaces the
predicted depth distribution by the measured bin, so the detection loss gives the depth head no gradient at those
cells; the supervision acts on the *unguided* depth logits instead: the cross-entropy of the measured bin, averaged
over the cells that have a measurement.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F

from opencood_radar.errors import ModelConfigError
from opencood_radar.registry import LOSSES
from .point_pillar_loss import PointPillarLoss


def depth_supervision_loss(depth_logits: torch.Tensor, depth_target: torch.Tensor) -> torch.Tensor:
    """Mean cross-entropy ``-log softmax(logits)[bin*]`` over the cells with a projected depth.

    Reads depth_logits (M, D, fH, fW) (the encoder's raw logits, before guidance), depth_target (M, fH, fW)
    long bin index, -1 = no measurement. Returns a 0-dim fp32 tensor; 0 (still attached to the graph) when
    no cell has a measurement. Computed in fp32 (log-softmax over 48 bins under autocast would lose bits).
    """
    if depth_logits.dim() != 4 or depth_target.shape != (depth_logits.shape[0],) + tuple(depth_logits.shape[2:]):
        raise ValueError(f"depth_supervision_loss: logits (M, D, H, W) and target (M, H, W) expected, got "
                         f"{tuple(depth_logits.shape)} and {tuple(depth_target.shape)}")
    logits = depth_logits.float()
    valid = depth_target >= 0
    ce = F.cross_entropy(logits, depth_target.clamp(min=0).long(), reduction="none")  # (M, H, W)
    n = valid.sum().clamp(min=1).to(ce.dtype)
    return (ce * valid.to(ce.dtype)).sum() / n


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
