"""A toy task for the training-engine tests (registered under engine_toy_* names).

Split folder: ``<root>/<scenario>/frames.yaml`` = ``{"centres": [[x, y], ...], "corrupt": [i, ...]}``; a frame
listed under ``corrupt`` raises :class:`CorruptFileError` naming ``<scenario>/frames.yaml`` when read.
The dataset draws from python's, numpy's and torch's global RNGs in ``__getitem__`` (input noise), the model
has dropout (the trainer's torch RNG) and, with ``unused_branch: true``, a head that never enters the loss.
``ENGINE_TOY_SLEEP`` (seconds per sample) slows reading down for the kill tests.
"""
from __future__ import annotations

import hashlib
import os
import random
import time

import numpy as np
import torch
import yaml

from opencood_radar.errors import CorruptFileError
from opencood_radar.registry import DATASETS, LOSSES, MODELS
from opencood_radar.ops.boxes import boxes_to_corners_3d

G = 12


class _Scen:
    def __init__(self, name, n):
        self.name = name
        self.timestamps = [f"{i:06d}" for i in range(n)]


def write_split(root, scenarios, frames=8, seed=0, corrupt=()):
    """``scenarios``: names; ``corrupt``: (scenario, frame) pairs that fail to read."""
    rng = np.random.default_rng(seed)
    for name in scenarios:
        d = os.path.join(root, name)
        os.makedirs(d, exist_ok=True)
        cells = rng.integers(2, G - 2, size=(frames, 2))
        cen = [[float(c[0] - G / 2 + 0.5), float(c[1] - G / 2 + 0.5)] for c in cells]
        bad = [int(f) for s, f in corrupt if s == name]
        with open(os.path.join(d, "frames.yaml"), "w") as fh:
            yaml.safe_dump({"centres": cen, "corrupt": bad}, fh)


class _Post:
    def generate_gt_bbx(self, batch):
        b = batch["ego"]["object_bbx_center"][0].cpu().numpy()
        return torch.from_numpy(boxes_to_corners_3d(b, "hwl")).float()


@DATASETS.register()
class EngineToyDataset(torch.utils.data.Dataset):
    def __init__(self, params, visualize=False, train=True):
        self.root = params["root_dir"] if train else params["validate_dir"]
        self.scenarios, self.samples, self.centres, self.corrupt = [], [], [], set()
        for si, name in enumerate(sorted(os.listdir(self.root))):
            with open(os.path.join(self.root, name, "frames.yaml")) as fh:
                rec = yaml.safe_load(fh)
            self.scenarios.append(_Scen(name, len(rec["centres"])))
            for ti, c in enumerate(rec["centres"]):
                if ti in set(rec.get("corrupt") or []):
                    self.corrupt.add(len(self.samples))
                self.samples.append((si, ti))
                self.centres.append(c)
        self.train = train
        self.post_processor = _Post()
        self.sleep = float(os.environ.get("ENGINE_TOY_SLEEP", "0"))
        self.epoch = 0

    def set_epoch(self, epoch):
        self.epoch = int(epoch)

    def __len__(self):
        return len(self.centres)

    def __getitem__(self, i):
        if self.sleep:
            time.sleep(self.sleep)
        if i in self.corrupt:
            si, _ = self.samples[i]
            raise CorruptFileError(f"{os.path.join(self.root, self.scenarios[si].name, 'frames.yaml')}: "
                                   f"frame {i} is corrupt")
        x, y = self.centres[i]
        ix, iy = int(np.floor(x + G / 2)), int(np.floor(y + G / 2))
        grid = np.zeros((1, G, G), np.float32)
        grid[0, iy, ix] = 1.0
        if self.train:  # augmentation from every global RNG
            grid += np.random.normal(0, 0.05, grid.shape).astype(np.float32) * random.random()
            grid += torch.rand(grid.shape).numpy() * 0.02
        heat = np.zeros((G, G), np.float32)
        heat[iy, ix] = 1.0
        box = np.array([[x, y, 0.8, 1.6, 2.0, 4.0, 0.0]], np.float32)
        return grid, heat, box

    def collate_batch_train(self, items):
        grid, heat, box = zip(*items)
        return {"ego": {"grid": torch.from_numpy(np.stack(grid)),
                        "label_dict": {"heat": torch.from_numpy(np.stack(heat))},
                        "object_bbx_center": torch.from_numpy(np.stack(box)),
                        "object_bbx_mask": torch.ones(len(items), 1)}}

    def collate_batch_test(self, items):
        return self.collate_batch_train(items)

    def post_process(self, batch, output_dict):
        prob = torch.sigmoid(output_dict["ego"]["psm"][0, 0])
        keep = prob > 0.3
        if not keep.any():
            return None, None
        iy, ix = torch.nonzero(keep, as_tuple=True)
        cx = ix.float() - G / 2 + 0.5
        cy = iy.float() - G / 2 + 0.5
        n = len(cx)
        boxes = np.stack([cx.numpy(), cy.numpy(), np.full(n, 0.8), np.full(n, 1.6), np.full(n, 2.0),
                          np.full(n, 4.0), np.zeros(n)], 1)
        return torch.from_numpy(boxes_to_corners_3d(boxes, "hwl")).float(), prob[iy, ix].detach()


@MODELS.register()
class EngineToyNet(torch.nn.Module):
    def __init__(self, args):
        super().__init__()
        c = int(args.get("channels", 6))
        self.body = torch.nn.Sequential(torch.nn.Conv2d(1, c, 3, padding=1), torch.nn.ReLU(),
                                        torch.nn.Dropout(0.2), torch.nn.Conv2d(c, 1, 3, padding=1))
        self.extra = torch.nn.Conv2d(1, 1, 1) if args.get("unused_branch") else None

    def forward(self, batch):
        out = {"psm": self.body(batch["grid"])}
        if self.extra is not None:
            out["unused"] = None  # the optional branch is off: its parameters get no gradient
        return out


@LOSSES.register()
class EngineToyLoss(torch.nn.Module):
    def __init__(self, args):
        super().__init__()
        self.pos_weight = float(args.get("pos_weight", 30.0))
        self.dtypes = []

    def forward(self, out, label):
        self.dtypes.append(out["psm"].dtype)
        return torch.nn.functional.binary_cross_entropy_with_logits(
            out["psm"][:, 0], label["heat"], pos_weight=torch.tensor(self.pos_weight))


def hypes(root, epochs=3, **tp_over):
    tp = {"batch_size": 4, "epoches": epochs, "eval_freq": 1, "save_freq": 1, "seed": 3, "max_cav": 1}
    tp.update(tp_over)
    return {
        "name": "engine_toy",
        "root_dir": os.path.join(root, "train"),
        "validate_dir": os.path.join(root, "validate"),
        "test_dir": os.path.join(root, "validate"),
        "train_params": tp,
        "fusion": {"core_method": "EngineToyDataset", "args": {}},
        "model": {"core_method": "engine_toy_net", "args": {"channels": 6}},
        "loss": {"core_method": "engine_toy_loss", "args": {"pos_weight": 30.0}},
        "optimizer": {"core_method": "Adam", "lr": 0.01, "args": {"eps": 1e-8}},
        # not read by the toy; present so that the run folder's config.yaml passes the hypes schema
        "preprocess": {"core_method": "SpVoxelPreprocessor", "cav_lidar_range": [-6, -6, -3, 6, 6, 1],
                       "args": {"voxel_size": [1, 1, 4], "max_points_per_voxel": 4, "max_voxel_train": 200,
                                "max_voxel_test": 200}},
        "postprocess": {"core_method": "VoxelPostprocessor", "order": "hwl", "max_num": 10, "nms_thresh": 0.15,
                        "anchor_args": {"cav_lidar_range": [-6, -6, -3, 6, 6, 1], "l": 4.0, "w": 2.0, "h": 1.6,
                                        "r": [0, 90], "feature_stride": 1, "num": 2},
                        "target_args": {"pos_threshold": 0.6, "neg_threshold": 0.45, "score_threshold": 0.3}},
        "lr_scheduler": {"core_method": "multistep", "gamma": 0.5, "step_size": [2]},
    }


def make_data(root, corrupt=()):
    write_split(os.path.join(root, "train"), ["a", "b"], frames=8, seed=0, corrupt=corrupt)
    write_split(os.path.join(root, "validate"), ["v"], frames=4, seed=1)
    return root


def weights_hash(path) -> str:
    sd = torch.load(path, map_location="cpu", weights_only=True)
    h = hashlib.sha256()
    for k in sorted(sd):
        h.update(k.encode())
        h.update(sd[k].contiguous().numpy().tobytes())
    return h.hexdigest()
