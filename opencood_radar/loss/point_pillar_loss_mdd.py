"""Loss of AttFuse w/MDD (V2X-R): the PointPillars detection loss plus the feature loss of the denoiser.

The feature loss compares the masked denoised LiDAR map ``pred_feature`` with the clean-weather LiDAR map
``gt_feature`` (both (N, C, H, W)): the squared difference summed over the channels and averaged over agents and
cells, weighted by a factor that decays with the training epoch (V2X-R's schedule).
"""
from __future__ import annotations

import math

import torch

from opencood_radar.errors import ModelConfigError
from opencood_radar.config.model_args import check_args
from ..registry import LOSSES
from .point_pillar_loss import POINT_PILLAR_LOSS_KEYS, PointPillarLoss

MDD_LOSS_KEYS = ("diff_max_weight", "diff_weight_decay")


def feature_loss(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """L_feat = mean over (agent, cell) of sum_c (F_clean - F_denoised)^2 (V2X-R's ``diff_loss``), in fp32."""
    if pred.shape != target.shape:
        raise ValueError(f"feature_loss: pred_feature {tuple(pred.shape)} and gt_feature {tuple(target.shape)} differ")
    return (target.float() - pred.float()).pow(2).sum(dim=1).mean()


def feature_loss_weight(max_weight: float, epoch: float) -> float:
    """w(epoch) = max_weight / 2 * (1 - tanh(epoch / 4 - 5)) (V2X-R's ``sigmoid_weight``): ~max_weight in the first
    epochs, max_weight / 2 at epoch 20, ~0 after epoch 30."""
    return max_weight / 2.0 * (1.0 - math.tanh(epoch / 4.0 - 5.0))


@LOSSES.register()
class PointPillarLossMDD(PointPillarLoss):
    """``args``: PointPillarLoss's (``cls_weight``, ``reg``, optional ``alpha``, ``gamma``, ``smooth_l1_beta``) plus
    ``diff_max_weight`` (3.0, V2X-R's) and ``diff_weight_decay`` (true: the epoch schedule of
    :func:`feature_loss_weight`; false: the constant ``diff_max_weight``).

    The schedule reads the epoch given to ``forward(..., epoch=)`` or last set by :meth:`set_epoch` (0 until then).
    Without ``gt_feature`` in the outputs (evaluation: no clean reference) the loss is the detection loss alone, as
    V2X-R's (whose evaluation weight of the feature term is 0).
    """

    def __init__(self, args: dict):
        a = check_args(args, "loss.args", POINT_PILLAR_LOSS_KEYS + MDD_LOSS_KEYS, ("cls_weight", "reg"))
        super().__init__({k: v for k, v in a.items() if k in POINT_PILLAR_LOSS_KEYS})
        try:
            self.diff_max_weight = float(a.get("diff_max_weight", 3.0))
        except (TypeError, ValueError) as e:
            raise ModelConfigError(f"loss.args.diff_max_weight: expected a number, got {a.get('diff_max_weight')!r}") from e
        decay = a.get("diff_weight_decay", True)
        if not isinstance(decay, bool):
            raise ModelConfigError(f"loss.args.diff_weight_decay: expected true or false, got {decay!r}")
        self.diff_weight_decay = decay
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        """The training epoch the feature-loss weight is computed for."""
        self.epoch = int(epoch)

    def diff_weight(self) -> float:
        """The current weight of the feature loss."""
        if not self.diff_weight_decay:
            return self.diff_max_weight
        return feature_loss_weight(self.diff_max_weight, self.epoch)

    def forward(self, output_dict: dict, label_dict: dict, epoch=None) -> torch.Tensor:
        """Reads what :class:`PointPillarLoss` reads, plus ``output_dict['pred_feature']`` and
        ``output_dict['gt_feature']`` (N, C, H, W) when present. Writes the scalar total; ``self.loss_dict`` adds
        ``diff_loss`` (weighted) when the feature term was computed."""
        if epoch is not None:
            self.set_epoch(epoch)
        total = super().forward(output_dict, label_dict)
        if output_dict.get("gt_feature") is None:
            return total
        if output_dict.get("pred_feature") is None:
            raise KeyError(f"PointPillarLossMDD: output_dict has gt_feature but no 'pred_feature' (keys: {sorted(output_dict)})")
        with torch.autocast(device_type=output_dict["psm"].device.type, enabled=False):
            diff = feature_loss(output_dict["pred_feature"], output_dict["gt_feature"]) * self.diff_weight()
        total = total + diff
        self.loss_dict.update({"total_loss": total.detach(), "diff_loss": diff.detach()})
        return total

    def extra_log_terms(self):
        """The feature term on PointPillarLoss's logging line (`` || Diff Loss: ...``) when it was computed."""
        if "diff_loss" not in self.loss_dict:
            return []
        return [("Diff Loss", "Diffusion_loss", float(self.loss_dict["diff_loss"]))]
