"""PointPillars detection loss, OpenCOOD ``point_pillar_loss`` semantics: sigmoid focal
classification + weighted smooth-L1 box regression with the sin-difference yaw encoding."""
from __future__ import annotations

import torch
from torch import nn

from opencood_radar.errors import ModelConfigError
from opencood_radar.config.model_args import check_args
from ..registry import LOSSES

POINT_PILLAR_LOSS_KEYS = ("cls_weight", "reg", "alpha", "gamma", "smooth_l1_beta")


def sigmoid_focal_loss(logits: torch.Tensor, targets: torch.Tensor, alpha: float = 0.25, gamma: float = 2.0) -> torch.Tensor:
    """Element-wise sigmoid focal loss (Lin et al.): ``alpha_t (1 - p_t)^gamma * BCE(logits, targets)``.

    Reads logits and 0/1 targets of the same shape; writes the same shape.
    """
    p = torch.sigmoid(logits)
    alpha_t = targets * alpha + (1.0 - targets) * (1.0 - alpha)
    pt = targets * (1.0 - p) + (1.0 - targets) * p  # 1 - p_t
    bce = logits.clamp(min=0) - logits * targets + torch.log1p(torch.exp(-logits.abs()))
    return alpha_t * pt.pow(gamma) * bce


def weighted_smooth_l1(pred: torch.Tensor, target: torch.Tensor, beta: float = 1.0 / 9.0) -> torch.Tensor:
    """Element-wise smooth-L1 (Huber) with transition ``beta``; NaN targets give zero loss."""
    target = torch.where(torch.isnan(target), pred.detach(), target)
    n = (pred - target).abs()
    return torch.where(n < beta, 0.5 * n * n / beta, n - 0.5 * beta)


def add_sin_difference(boxes1: torch.Tensor, boxes2: torch.Tensor, dim: int = 6) -> tuple:
    """Sin-difference yaw encoding: replaces yaw ``a`` (pred) and ``b`` (target) by ``sin(a)cos(b)`` and
    ``cos(a)sin(b)``, so the smooth-L1 on their difference acts on ``sin(a - b)``."""
    s1 = torch.sin(boxes1[..., dim:dim + 1]) * torch.cos(boxes2[..., dim:dim + 1])
    s2 = torch.cos(boxes1[..., dim:dim + 1]) * torch.sin(boxes2[..., dim:dim + 1])
    b1 = torch.cat([boxes1[..., :dim], s1, boxes1[..., dim + 1:]], dim=-1)
    b2 = torch.cat([boxes2[..., :dim], s2, boxes2[..., dim + 1:]], dim=-1)
    return b1, b2


@LOSSES.register()
class PointPillarLoss(nn.Module):
    """``args``: ``cls_weight`` (classification weight), ``reg`` (regression weight); optional
    ``alpha`` (0.25), ``gamma`` (2.0), ``smooth_l1_beta`` (1/9).

    As in OpenCOOD, every anchor that is not positive counts as negative (``neg_equal_one`` is not
    read), and both terms are normalised by the number of positives per sample (at least 1) and
    averaged over the batch. ``forward`` keeps the last terms in ``self.loss_dict`` for ``logging``
    (OpenCOOD's trainer calls ``logging`` right after ``forward``).
    """

    def __init__(self, args: dict):
        super().__init__()
        a = check_args(args, "loss.args", POINT_PILLAR_LOSS_KEYS, ("cls_weight", "reg"))
        try:
            self.cls_weight = float(a["cls_weight"])
            self.reg_coe = float(a["reg"])
            self.alpha = float(a.get("alpha", 0.25))
            self.gamma = float(a.get("gamma", 2.0))
            self.beta = float(a.get("smooth_l1_beta", 1.0 / 9.0))
        except (TypeError, ValueError) as e:
            raise ModelConfigError(f"loss.args: expected numbers for {POINT_PILLAR_LOSS_KEYS}, got {args!r}") from e
        self.loss_dict: dict = {}

    def forward(self, output_dict: dict, label_dict: dict) -> torch.Tensor:
        """Reads ``output_dict['psm']`` (B, A, H, W) logits, ``output_dict['rm']`` (B, 7A, H, W);
        ``label_dict['pos_equal_one']`` (B, H, W, A) 0/1, ``label_dict['targets']`` (B, H, W, 7A)
        box deltas. Writes the scalar total loss; ``self.loss_dict`` = {total_loss, reg_loss, conf_loss}.
        """
        for k in ("psm", "rm"):
            if k not in output_dict:
                raise KeyError(f"PointPillarLoss: output_dict has no {k!r} (keys: {sorted(output_dict)})")
        for k in ("pos_equal_one", "targets"):
            if k not in label_dict:
                raise KeyError(f"PointPillarLoss: label_dict has no {k!r} (keys: {sorted(label_dict)})")
        # always fp32 (also under AMP autocast): fp16 labels, box targets and sin/cos of yaw differences
        # lose precision, and the focal term under- / overflows
        with torch.autocast(device_type=output_dict["psm"].device.type, enabled=False):
            return self._forward_fp32(output_dict["psm"].float(), output_dict["rm"].float(), label_dict)

    def _forward_fp32(self, psm: torch.Tensor, rm: torch.Tensor, label_dict: dict) -> torch.Tensor:
        B, A, H, W = psm.shape
        pos = label_dict["pos_equal_one"]
        targets = label_dict["targets"]
        if tuple(pos.shape) != (B, H, W, A):
            raise ValueError(f"PointPillarLoss: pos_equal_one expected {(B, H, W, A)} to match psm, got {tuple(pos.shape)}")
        code = rm.shape[1] // A
        if rm.shape[1] != code * A or tuple(targets.shape) != (B, H, W, code * A):
            raise ValueError(
                f"PointPillarLoss: rm {tuple(rm.shape)} / targets {tuple(targets.shape)} do not match {A} anchors"
            )
        labels = pos.reshape(B, -1).to(torch.float32)
        positives = labels > 0
        pos_norm = positives.sum(dim=1, keepdim=True).to(psm.dtype).clamp(min=1.0)
        cls_w = torch.ones_like(labels) / pos_norm  # negatives + positives, weight 1 each
        reg_w = positives.to(psm.dtype) / pos_norm

        cls_pred = psm.permute(0, 2, 3, 1).reshape(B, -1)
        cls_loss = (sigmoid_focal_loss(cls_pred, positives.to(psm.dtype), self.alpha, self.gamma) * cls_w).sum() / B
        conf_loss = cls_loss * self.cls_weight

        box_pred = rm.permute(0, 2, 3, 1).reshape(B, -1, code)
        box_tgt = targets.reshape(B, -1, code).to(torch.float32)
        p_sin, t_sin = add_sin_difference(box_pred, box_tgt)
        reg_loss = (weighted_smooth_l1(p_sin, t_sin, self.beta) * reg_w.unsqueeze(-1)).sum() / B
        reg_loss = reg_loss * self.reg_coe

        total = conf_loss + reg_loss
        self.loss_dict = {"total_loss": total.detach(), "reg_loss": reg_loss.detach(), "conf_loss": conf_loss.detach()}
        return total

    def logging(self, epoch: int, batch_id: int, batch_len: int, writer=None, pbar=None) -> str:
        """Print (or show on ``pbar``) the last losses; add scalars to a TensorBoard ``writer``."""
        if not self.loss_dict:
            raise RuntimeError("PointPillarLoss.logging: call forward() first")
        t, r, c = (float(self.loss_dict[k]) for k in ("total_loss", "reg_loss", "conf_loss"))
        msg = f"[epoch {epoch}][{batch_id + 1}/{batch_len}] || Loss: {t:.4f} || Conf Loss: {c:.4f} || Loc Loss: {r:.4f}"
        scalars = [("Regression_loss", r), ("Confidence_loss", c)]
        for label, tag, value in self.extra_log_terms():
            msg += f" || {label}: {value:.4f}"
            scalars.append((tag, value))
        if pbar is None:
            print(msg)
        else:
            pbar.set_description(msg)
        if writer is not None:
            step = epoch * batch_len + batch_id
            for tag, value in scalars:
                writer.add_scalar(tag, value, step)
        return msg

    def extra_log_terms(self):
        """(label, TensorBoard tag, value) of the terms a subclass adds to the logging line; none here."""
        return []


@LOSSES.register()
class RadarPointPillarLoss(PointPillarLoss):
    """Same loss under the name OpenCOOD's rule maps ``radar_point_pillar_loss`` to."""
