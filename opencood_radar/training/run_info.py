"""What a run folder holds and what made its checkpoints (``opencood-radar info``): the model, the checkpoints,
the selected epoch (``selected.yaml``), the provenance stored in the train state (package version and git commit,
torch / spconv, hypes hash, training-split fingerprint, seed, command line), whether ``config.yaml`` still matches
the hypes the checkpoint was trained with, the last learning-curve row, skipped bad frames and the ``eval.yaml``
summary. Reads files only with ``weights_only`` loading; never imports the model.
"""
from __future__ import annotations

import os

from opencood_radar.errors import CheckpointError, ConfigError
from opencood_radar.utils import safe_yaml
import opencood_radar.training.provenance as prov
from opencood_radar.training.checkpoint import list_checkpoints, read_train_state, stored_hypes
from opencood_radar.training.select import read_selected, selected_epoch


def collect_info(model_dir: str, epoch=None) -> dict:
    """The facts :func:`run` prints, as plain data."""
    if not os.path.isdir(model_dir):
        raise FileNotFoundError(f"--model_dir {model_dir}: not a folder")
    info: dict = {"model_dir": os.path.abspath(model_dir)}
    cfg_path = os.path.join(model_dir, "config.yaml")
    cfg = None
    if os.path.isfile(cfg_path):
        cfg = safe_yaml.load_file(cfg_path, error=ConfigError)  # size / alias-expansion limits
        if not isinstance(cfg, dict):
            raise ConfigError(f"{cfg_path}: expected a mapping at the top level, got {type(cfg).__name__}")
        info["name"] = cfg.get("name")
        info["model"] = (cfg.get("model") or {}).get("core_method")
    epochs = list_checkpoints(model_dir)
    info["checkpoints"] = epochs
    sel = read_selected(model_dir)
    if sel:
        info["selected"] = {k: sel.get(k) for k in ("epoch", "select_by", "value", "early_stopped", "last_epoch")}
    ep = epoch if epoch is not None else (selected_epoch(model_dir) or (epochs[-1] if epochs else None))
    info["epoch"] = ep
    if ep is not None:
        try:
            ts = read_train_state(model_dir, ep)
        except CheckpointError as exc:
            ts = None
            info["train_state_error"] = str(exc)
        if ts is None:
            info.setdefault("provenance", None)
        else:
            info["provenance"] = ts.get("provenance")
            stored = stored_hypes(ts)
            if cfg is not None and stored is not None:
                info["config_matches_training"] = not prov.diff_hypes(stored, cfg, ignore=())
                info["config_changed_keys"] = prov.diff_hypes(stored, cfg, ignore=())
            hist = ts.get("history") or []
            if hist:
                info["history_last"] = hist[-1]
    bad = os.path.join(model_dir, "bad_frames.yaml")
    if os.path.isfile(bad):
        doc = safe_yaml.load_file(bad, error=ConfigError)
        info["bad_frames"] = doc.get("count") if isinstance(doc, dict) else None
    ev = os.path.join(model_dir, "eval.yaml")
    if os.path.isfile(ev):
        e = safe_yaml.load_file(ev, error=ConfigError)
        e = e if isinstance(e, dict) else {}
        info["eval"] = {k: e.get(k) for k in ("ap_30", "ap_50", "ap_70", "epoch", "split", "split_dir", "frames")}
    return info


def info_text(info: dict) -> str:
    """The text ``opencood-radar info`` prints of :func:`collect_info`'s facts."""
    lines = [f"run folder   {info['model_dir']}"]
    if "name" in info:
        lines.append(f"name         {info.get('name')}  (model {info.get('model')})")
    eps = info.get("checkpoints") or []
    lines.append(f"checkpoints  {len(eps)}: " + (", ".join(map(str, eps)) if len(eps) <= 12
                                                 else f"{eps[0]} .. {eps[-1]}"))
    s = info.get("selected")
    if s:
        val = "" if s.get("value") is None else f" = {s['value']:.4f}"
        lines.append(f"selected     epoch {s['epoch']} by {s['select_by']}{val}"
                     + (" (stopped early)" if s.get("early_stopped") else ""))
        if s.get("reason"):
            lines.append(f"selection    {s['reason']}")
    lines.append(f"described    epoch {info.get('epoch')}")
    if info.get("train_state_error"):
        lines.append(f"train state  {info['train_state_error']}")
    p = info.get("provenance")
    if p:
        split = p.get("train_split") or {}
        scen = split.get("scenarios") or {}
        lines += [
            f"package      opencood_radar {p.get('opencood_radar')}  git {p.get('git_commit') or 'unknown'}",
            f"torch        {p.get('torch')}  spconv {p.get('spconv') or 'not installed'}  python {p.get('python')}",
            f"hypes hash   {p.get('hypes_sha256')}",
            f"train split  {split.get('root')}: {split.get('frames')} frames in {len(scen)} scenario(s)"
            + (f" [{', '.join(f'{k}:{v}' for k, v in list(scen.items())[:6])}{' ...' if len(scen) > 6 else ''}]"
               if scen else "") + f"  fingerprint {split.get('sha256')}",
            f"seed         {p.get('seed')}  (world size {p.get('world_size')})",
            f"command      {p.get('command')}",
        ]
    elif "provenance" in info:
        lines.append("provenance   none recorded (no train_state_epoch<N>.pth: e.g. an OpenCOOD run folder)")
    if "config_matches_training" in info:
        lines.append("config.yaml  " + ("matches the training hypes" if info["config_matches_training"] else
                                         "CHANGED since training: " + ", ".join(info["config_changed_keys"][:12])))
    h = info.get("history_last")
    if h:
        parts = [f"{k} {h[k]:.4f}" for k in ("train_loss", "val_loss") if isinstance(h.get(k), float)]
        if isinstance(h.get("val_ap50"), float):
            parts.append(f"val AP@0.5 {100.0 * h['val_ap50']:.2f} %")
        lines.append(f"last epoch   {h.get('epoch')}: " + ", ".join(parts))
    if info.get("bad_frames") is not None:
        lines.append(f"bad frames   {info['bad_frames']} skipped (bad_frames.yaml)")
    e = info.get("eval")
    if e:
        ap50 = e.get("ap_50")
        ap50 = f"{100.0 * ap50:.2f} %" if isinstance(ap50, (int, float)) else "n/a"
        lines.append(f"eval.yaml    AP@0.5 {ap50} (epoch {e.get('epoch')}, {e.get('frames')} frames, "
                     f"{e.get('split') or e.get('split_dir')})")
    return "\n".join(lines)
