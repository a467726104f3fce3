"""``opencood-radar hypes convert``: rewrite an official Where2comm / BM2CP hypes YAML into ours.

``opencood-radar hypes convert --src opv2v_bm2cp.yaml --variant RCA --out bm2cp_rca_mine.yaml`` writes the
converted YAML (to stdout without ``--out``) and prints the table of every key it kept, moved, changed,
derived, added, dropped (with why) or did not understand (see :mod:`opencood_radar.config.convert`).
"""
from __future__ import annotations

import argparse
import sys

from opencood_radar.errors import ConfigError
from opencood_radar.tools.cli import error_line


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from opencood_radar.config.convert import VARIANTS

    sub = parser.add_subparsers(dest="hypes_command", metavar="ACTION")
    c = sub.add_parser("convert", help="convert a Where2comm / BM2CP hypes YAML into one of ours",
                       description="Convert an official Where2comm or BM2CP hypes YAML into our hypes of one "
                                   "variant, keeping its training parameters, ranges, anchors and fusion settings.")
    c.add_argument("--src", required=True, help="the Where2comm, BM2CP, AttFuse w/MDD or Scope hypes YAML")
    c.add_argument("--variant", required=True, type=str.upper, choices=list(VARIANTS),
                   help="our variant: Where2comm L / LR / LRA / R / R_A (R: 4D radar only), BM2CP LC / RC / RCA, LR_MDD (AttFuse w/MDD) or "
                        "SCOPE_L / SCOPE_LR (Scope, with the ego's previous frames)")
    c.add_argument("--out", default=None, help="output YAML (default: the YAML goes to stdout, the table to stderr)")
    c.add_argument("--template", default="opv2v_r",
                   help="shipped hypes group whose YAML of the variant is the base (opv2v_r: paper geometry, "
                        "tiny), or a YAML path (default opv2v_r)")
    c.add_argument("--show_kept", action="store_true", help="list the kept keys in the table too")
    c.add_argument("--no_augment", action="store_true",
                   help="drop the source's data_augment list (our paper recipes use no geometric augmentation)")
    c.add_argument("--scale", default=None, choices=["tiny"],
                   help="tiny: a CPU-sized model (range, voxel size and channel widths of our tiny template) with the "
                        "source's structure (levels, blocks, strides, backbone kind, communication) kept")
    c.add_argument("--strict", action="store_true",
                   help="refuse a conversion that changes what the model does compared with the source's code (exit "
                        "2, one line per key; --scale's own changes excepted), or exit 3 when a key was not understood")
    c.add_argument("--build", action="store_true",
                   help="also build the model of the converted file (create_model) to check it")


def run(args: argparse.Namespace) -> int:
    if getattr(args, "hypes_command", None) != "convert":
        from opencood_radar.config.convert import VARIANTS

        return error_line("hypes", f"usage: opencood-radar hypes convert --src FILE --variant "
                                    f"{'|'.join(VARIANTS)} [--out FILE]")
    from opencood_radar.config.convert import conversion_text, convert_file
    try:
        conv = convert_file(args.src, args.variant, args.template, keep_augment=not args.no_augment,
                            scale=args.scale)
    except ConfigError as exc:
        return error_line("hypes convert", exc)
    if args.strict and conv.effects():
        for ch in conv.effects():
            print(f"opencood-radar hypes convert --strict: {args.src}: {ch.key}: {ch.effect}", file=sys.stderr)
        return 2
    text = conversion_text(conv, args.src)
    table = conv.table(show_kept=args.show_kept)
    if args.out:
        from opencood_radar.utils.atomic import atomic_write_text
        atomic_write_text(args.out, text)
        print(table)
        print(f"wrote {args.out}")
    else:
        sys.stdout.write(text)
        print(table, file=sys.stderr)
    if args.build:
        from opencood_radar.config import parse_hypes
        from opencood_radar.registry import create_model
        model = create_model(parse_hypes(conv.hypes, source=args.out or args.src))
        n = sum(p.numel() for p in model.parameters())
        print(f"built {type(model).__name__}: {n} parameters", file=sys.stderr if not args.out else sys.stdout)
    if args.strict and conv.by_status("unknown"):
        return 3
    return 0
