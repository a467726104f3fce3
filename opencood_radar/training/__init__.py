"""The training engine: run folders, optimiser and scheduler, checkpoints and exact resume, data-parallel
training, checkpoint selection by validation, learning curves and provenance.

Modules, by role:

- :mod:`~opencood_radar.training.params` reading the trainer's hypes keys (errors name file and key)
- :mod:`~opencood_radar.training.run_folder` run folders, ``config.yaml``, stale temporaries, bad-frame lists
- :mod:`~opencood_radar.training.optim` optimiser and learning-rate scheduler (OpenCOOD semantics)
- :mod:`~opencood_radar.training.rng` seeding and RNG states as tensors
- :mod:`~opencood_radar.training.checkpoint` save / safe load / resume with fallback; ``load_trained``,
  ``choose_epoch`` and the checkpoint record of ``eval.yaml``
- :mod:`~opencood_radar.training.data` epoch-seeded sampler, per-sample seeding, skipping bad frames
- :mod:`~opencood_radar.training.ddp` devices, ``torchrun``, ``find_unused_parameters`` probe
- :mod:`~opencood_radar.training.select` ``select_by``, early stop, ``selected.yaml``, learning curves
- :mod:`~opencood_radar.training.provenance` versions, commit, hypes hash, split fingerprint
- :mod:`~opencood_radar.training.run_info` what a run folder holds (``opencood-radar info``)
- :mod:`~opencood_radar.training.setup` the run: keys, datasets, loaders, model, optimiser, resume, DDP wrapper
- :mod:`~opencood_radar.training.epoch` one training epoch (forward, loss in fp32, optimiser step)
- :mod:`~opencood_radar.training.validate` validation loss; validation AP through a callable handed in
- :mod:`~opencood_radar.training.loop` :func:`train`: setup, then epoch, validate, select per epoch
"""
from opencood_radar.errors import CheckpointError, TrainConfigError
from opencood_radar.training.checkpoint import (CHECKPOINT_RE, checkpoint_record, choose_epoch, find_last_checkpoint,
                                                list_checkpoints, load_model_weights, load_train_state, load_trained,
                                                read_train_state, resolve_resume, safe_load, save_checkpoint,
                                                stored_hypes)
from opencood_radar.training.data import (EpochSampler, default_num_workers, frame_label, make_loader,
                                          make_train_loader, read_frames, split_fingerprint)
from opencood_radar.training.ddp import dist_env, init_distributed, resolve_device, to_device, unwrap
from opencood_radar.training.epoch import forward_loss, outputs_to_float
from opencood_radar.training.loop import train
from opencood_radar.training.optim import (SCHEDULER_KEYS, Scheduler, cosine_warmup_factor, setup_lr_scheduler,
                                           setup_optimizer)
from opencood_radar.training.params import SELECT_BY
from opencood_radar.training.provenance import check_hypes, diff_hypes, hypes_hash
from opencood_radar.training.rng import seed_everything
from opencood_radar.training.run_folder import (DEFAULT_LOGS_DIR, create_run_dir, dump_hypes, override_data_dirs,
                                                plain, remove_stale_temporaries)
from opencood_radar.training.select import (plot_learning_curves, read_learning_curves, read_selected,
                                            select_epoch, selected_epoch, should_stop, write_learning_curves)
from opencood_radar.training.setup import load_hypes_for
from opencood_radar.training.validate import validation_loss

__all__ = [
    "CheckpointError", "TrainConfigError",
    "CHECKPOINT_RE", "checkpoint_record", "choose_epoch", "find_last_checkpoint", "list_checkpoints",
    "load_model_weights", "load_train_state", "load_trained", "read_train_state", "resolve_resume", "safe_load",
    "save_checkpoint", "stored_hypes",
    "EpochSampler", "default_num_workers", "frame_label", "make_loader", "make_train_loader", "read_frames",
    "split_fingerprint",
    "dist_env", "init_distributed", "resolve_device", "to_device", "unwrap",
    "forward_loss", "outputs_to_float", "train", "validation_loss", "load_hypes_for",
    "SCHEDULER_KEYS", "Scheduler", "cosine_warmup_factor", "setup_lr_scheduler", "setup_optimizer",
    "SELECT_BY", "check_hypes", "diff_hypes", "hypes_hash", "seed_everything",
    "DEFAULT_LOGS_DIR", "create_run_dir", "dump_hypes", "override_data_dirs", "plain", "remove_stale_temporaries",
    "plot_learning_curves", "read_learning_curves", "read_selected", "select_epoch", "selected_epoch",
    "should_stop", "write_learning_curves",
]
