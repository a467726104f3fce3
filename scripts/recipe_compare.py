"""Equal-CPU comparison of training recipes for the tiny presets: more simulated scenarios vs more epochs.

Every recipe gets the same number of sample passes (training frames x epochs, hence the same number of
optimisation steps and about the same training CPU time); they differ in how many distinct simulated scenarios
those passes are spent on. Each recipe's data is simulated here (its simulation CPU time is counted), the model
is trained with checkpoint selection by validation loss (``train_params.select_by: val_loss``, a separately
simulated validate split), and evaluated on a *held-out comparison set* (simulated with other seeds, clear and a
30 m fog copy; never the reproduce/demo test sets). AP@0.5 carries its 95 % scenario-bootstrap interval and
the difference to the first recipe a paired interval (same held-out scenarios).

    python scripts/recipe_compare.py --out /tmp/recipes --model where2comm_lra --passes 960 \\
        --recipes 5x8 10x8 20x8        # <sparse+dense scenarios per density> x <frames per scenario>

Prints a Markdown table (also written to ``<out>/recipe_compare.md``) with CPU seconds (process time, one torch
thread) for simulation and training, the selected epoch, and the held-out APs.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time


def parse_recipe(text: str):
    try:
        scen, frames = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise SystemExit(f"--recipes: expected <scenarios per density>x<frames>, e.g. 10x8; got {text!r}")
    if scen < 1 or frames < 1:
        raise SystemExit(f"--recipes: {text!r}: counts must be >= 1")
    return scen, frames


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--model", default="where2comm_lra", help="tiny variant (default: %(default)s)")
    ap.add_argument("--passes", type=int, default=960, help="training sample passes per recipe (frames x epochs)")
    ap.add_argument("--recipes", nargs="+", default=["5x8", "10x8", "20x8"],
                    help="<scenarios per density>x<frames per scenario> (default: %(default)s)")
    ap.add_argument("--heldout", default="6x3", help="held-out comparison set, same syntax (default: %(default)s)")
    ap.add_argument("--fog", type=float, default=30.0, help="fog visibility (m) of the held-out fog copy")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--bootstrap", type=int, default=1000)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args(argv)

    import torch

    torch.set_num_threads(args.threads)
    from opencood_radar import training
    from opencood_radar.eval import bootstrap as B
    from opencood_radar.eval import runner, tables
    from opencood_radar.config.hypes_files import resolve_hypes_path
    from opencood_radar.paper.datasets import convert_weather, simulate_root
    from opencood_radar.paper.presets import SimSpec
    from opencood_radar.paper.variants import uses_camera, variant_hypes

    os.makedirs(args.out, exist_ok=True)
    hypes_dir = resolve_hypes_path("hypes_yaml/tiny")
    cams = uses_camera(variant_hypes(args.model, hypes_dir))

    # held-out comparison set (seeds far from the recipes' and from reproduce's) + its fog copy
    hs, hf = parse_recipe(args.heldout)
    held = os.path.join(args.out, "heldout")
    if not os.path.isdir(os.path.join(held, "test")):
        simulate_root(held, {"test": SimSpec(hs, hs, hf, 2)}, 900 + args.seed, (96, 64), cams, False)
    fog = os.path.join(args.out, "heldout_fog")
    if not os.path.isdir(os.path.join(fog, "test")):
        convert_weather(held, fog, "fog", args.seed, False, True, args.fog, "on")
    sets = {"clear": os.path.join(held, "test"), "fog": os.path.join(fog, "test")}

    rows, arms = [], {}
    for text in args.recipes:
        scen, frames = parse_recipe(text)
        n_train = 2 * scen * frames
        epochs = max(1, round(args.passes / n_train))
        rdir = os.path.join(args.out, f"recipe_{text}")
        data = os.path.join(rdir, "data")
        t0 = time.process_time()
        if not os.path.isdir(os.path.join(data, "train")):
            simulate_root(data, {"train": SimSpec(scen, scen, frames, 2), "validate": SimSpec(1, 1, 2, 2)},
                            100 + args.seed, (96, 64), cams, False)
        sim_cpu = time.process_time() - t0
        h = training.override_data_dirs(variant_hypes(args.model, hypes_dir), data)
        freq = max(1, epochs // 6)
        h["train_params"].update(eval_freq=freq, save_freq=freq, select_by="val_loss")
        run = os.path.join(rdir, "run")
        os.makedirs(run, exist_ok=True)
        t0, w0 = time.process_time(), time.time()
        training.train(h, model_dir=run, epochs=epochs, seed=args.seed, device="cpu", progress=False,
                          log=lambda *_: None)
        train_cpu, train_wall = time.process_time() - t0, time.time() - w0
        from opencood_radar.training.checkpoint import load_trained

        hy, model, ep = load_trained(run, torch.device("cpu"))
        res = {}
        for w, d in sets.items():
            r = runner.evaluate_split(model, hy, d, "cpu", progress=False)
            arms[(text, w)] = r["scenario_stats"]["C"]
            res[w] = B.bootstrap_ap(arms[(text, w)], 0.5, n=args.bootstrap, seed=0)
        rows.append({"recipe": text, "train_frames": n_train, "scenarios": 2 * scen, "epochs": epochs,
                     "selected_epoch": ep, "sim_cpu_s": round(sim_cpu, 1), "train_cpu_s": round(train_cpu, 1),
                     "train_wall_s": round(train_wall, 1), "clear": res["clear"], "fog": res["fog"]})
        print(json.dumps({k: (v if not isinstance(v, dict) else tables.fmt_cell(v)) for k, v in rows[-1].items()}),
              flush=True)

    base = args.recipes[0]
    lines = [f"### Equal-CPU recipe comparison: {args.model}, {args.passes} sample passes per recipe",
             "", "| recipe (scen/density x frames) | train frames | scenarios | epochs | selected epoch | "
                 "sim CPU s | train CPU s | held-out clear AP@0.5 | held-out fog AP@0.5 | clear vs first | fog vs first |",
             "|---|" + ":---:|" * 10]
    for r in rows:
        eff = []
        for w in ("clear", "fog"):
            if r["recipe"] == base:
                eff.append("")
                continue
            e = B.bootstrap_effect(arms[(base, w)], arms[(r["recipe"], w)], "diff", n=args.bootstrap, seed=0)
            eff.append(f"{100 * e['value']:+.2f} [{100 * e['lo']:+.2f}, {100 * e['hi']:+.2f}]")
        lines.append(f"| {r['recipe']} | {r['train_frames']} | {r['scenarios']} | {r['epochs']} | {r['selected_epoch']} | "
                     f"{r['sim_cpu_s']} | {r['train_cpu_s']} | {tables.fmt_cell(r['clear'])} | "
                     f"{tables.fmt_cell(r['fog'])} | {eff[0]} | {eff[1]} |")
    lines += ["", f"held-out set: {2 * hs} scenarios x {hf} frames (clear, and fog of {args.fog:g} m visibility), "
                  f"simulated with other seeds; intervals: 95 % bootstrap over the held-out scenarios (paired for the "
                  f"differences); CPU = process time, {args.threads} torch thread(s)"]
    md = "\n".join(lines) + "\n"
    from opencood_radar.utils.atomic import atomic_write_text

    atomic_write_text(os.path.join(args.out, "recipe_compare.md"), md)
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
