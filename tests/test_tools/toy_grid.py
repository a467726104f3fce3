"""Toy dataset / model / loss / post-processing registered for the engine and protocol tests.

The toy task: each frame holds one 4 m x 2 m box (yaw 0) at a random cell of a 16 x 16 grid of 1 m cells
covering [-8, 8] m; the input is a one-hot occupancy grid. The model (two 3 x 3 convs) predicts a per-cell
objectness logit (``psm``) and a 2-d centre offset (``rm``). It learns the task in a few epochs, which is
enough to exercise training, checkpoints, resume, DDP and the AP plumbing without the real detectors.
"""
from __future__ import annotations

import os

import numpy as np
import pytest
import torch
import yaml

from opencood_radar.registry import DATASETS, LOSSES, MODELS
from opencood_radar.ops.boxes import boxes_to_corners_3d

G = 16  # grid cells per side, 1 m each, centred on the ego


def _frames(root):
    """A toy split folder: ``<root>/<scenario>/frames.yaml`` with box centres; density from data_protocol.yaml."""
    out = []
    for scen in sorted(os.listdir(root)):
        with open(os.path.join(root, scen, "frames.yaml")) as fh:
            out += yaml.safe_load(fh)["centres"]
    return out


def write_toy_split(root, scenarios, frames=6, seed=0):
    """``scenarios``: list of (name, density or None)."""
    rng = np.random.default_rng(seed)
    for name, density in scenarios:
        d = os.path.join(root, name)
        os.makedirs(d, exist_ok=True)
        cells = rng.integers(2, G - 2, size=(frames, 2))
        cen = [[float(c[0] - G / 2 + 0.5), float(c[1] - G / 2 + 0.5)] for c in cells]
        with open(os.path.join(d, "frames.yaml"), "w") as fh:
            yaml.safe_dump({"centres": cen}, fh)
        if density is not None:
            with open(os.path.join(d, "data_protocol.yaml"), "w") as fh:
                yaml.safe_dump({"density": density}, fh)


class _ToyPost:
    def generate_gt_bbx(self, batch):
        b = batch["ego"]["object_bbx_center"][0].cpu().numpy()
        return torch.from_numpy(boxes_to_corners_3d(b, "hwl")).float()


@DATASETS.register()
class ToyGridDataset(torch.utils.data.Dataset):
    def __init__(self, params, visualize=False, train=True):
        root = params["root_dir"] if train else params["validate_dir"]
        self.centres = _frames(root)
        self.post_processor = _ToyPost()
        self.noise = float((params.get("wild_setting") or {}).get("xyz_std", 0.0))

    def __len__(self):
        return len(self.centres)

    def __getitem__(self, i):
        x, y = self.centres[i]
        ix, iy = int(np.floor(x + G / 2)), int(np.floor(y + G / 2))
        grid = np.zeros((1, G, G), np.float32)
        grid[0, iy, ix] = 1.0
        heat = np.zeros((G, G), np.float32)
        heat[iy, ix] = 1.0
        off = np.zeros((2, G, G), np.float32)
        off[:, iy, ix] = [x - (ix - G / 2 + 0.5), y - (iy - G / 2 + 0.5)]
        box = np.array([[x + self.noise, y, 0.8, 1.6, 2.0, 4.0, 0.0]], np.float32)
        return grid, heat, off, box

    def _collate(self, items):
        grid, heat, off, box = zip(*items)
        return {"ego": {"grid": torch.from_numpy(np.stack(grid)),
                        "label_dict": {"heat": torch.from_numpy(np.stack(heat)), "off": torch.from_numpy(np.stack(off))},
                        "object_bbx_center": torch.from_numpy(np.stack(box)),
                        "object_bbx_mask": torch.ones(len(items), 1)}}

    collate_batch_train = _collate

    def collate_batch_test(self, items):
        if len(items) != 1:
            raise ValueError("test collate takes batch size 1")
        return self._collate(items)

    def post_process(self, batch, output_dict):
        out = output_dict["ego"]
        prob = torch.sigmoid(out["psm"][0, 0])
        keep = prob > 0.3
        if not keep.any():
            return None, None
        iy, ix = torch.nonzero(keep, as_tuple=True)
        dx, dy = out["rm"][0, 0][iy, ix], out["rm"][0, 1][iy, ix]
        cx = ix.float() - G / 2 + 0.5 + dx
        cy = iy.float() - G / 2 + 0.5 + dy
        boxes = np.stack([cx.cpu().numpy(), cy.cpu().numpy(), np.full(len(cx), 0.8), np.full(len(cx), 1.6),
                          np.full(len(cx), 2.0), np.full(len(cx), 4.0), np.zeros(len(cx))], 1)
        return torch.from_numpy(boxes_to_corners_3d(boxes, "hwl")).float(), prob[iy, ix].detach().cpu()


@MODELS.register()
class ToyGridNet(torch.nn.Module):
    def __init__(self, args):
        super().__init__()
        c = int(args["channels"])
        self.conv = torch.nn.Sequential(torch.nn.Conv2d(1, c, 3, padding=1), torch.nn.ReLU(),
                                        torch.nn.Conv2d(c, 3, 3, padding=1))

    def forward(self, batch):
        """Reads grid (B, 1, 16, 16); writes psm (B, 1, 16, 16), rm (B, 2, 16, 16), comm_rate 0-dim."""
        y = self.conv(batch["grid"])
        return {"psm": y[:, :1], "rm": y[:, 1:], "comm_rate": torch.tensor(0.25)}


@LOSSES.register()
class ToyGridLoss(torch.nn.Module):
    def __init__(self, args):
        super().__init__()
        self.pos_weight = float(args["pos_weight"])
        self.last = None

    def forward(self, out, label):
        heat = label["heat"]
        cls = torch.nn.functional.binary_cross_entropy_with_logits(
            out["psm"][:, 0], heat, pos_weight=torch.tensor(self.pos_weight))
        reg = (torch.abs(out["rm"] - label["off"]) * heat[:, None]).sum() / heat.sum().clamp(min=1)
        self.last = float((cls + reg).detach())
        return cls + reg

    def logging(self, epoch, batch_id, batch_len, writer=None, pbar=None):
        if pbar is not None:
            pbar.set_postfix(loss=self.last)


def toy_hypes(data_root, epochs=3, **train_over):
    tp = {"batch_size": 4, "epoches": epochs, "eval_freq": 1, "save_freq": 1, "max_cav": 1}
    tp.update(train_over)
    return {
        "name": "toy_grid",
        "root_dir": os.path.join(data_root, "train"),
        "validate_dir": os.path.join(data_root, "validate"),
        "test_dir": os.path.join(data_root, "test"),
        "train_params": tp,
        "fusion": {"core_method": "ToyGridDataset", "args": {}},
        "model": {"core_method": "toy_grid_net", "args": {"channels": 8}},
        "loss": {"core_method": "toy_grid_loss", "args": {"pos_weight": 50.0}},
        "optimizer": {"core_method": "Adam", "lr": 0.02, "args": {"eps": 1e-8}},
        "lr_scheduler": {"core_method": "multistep", "gamma": 0.5, "step_size": [20]},
    }
