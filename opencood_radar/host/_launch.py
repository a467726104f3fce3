"""Shared code of the host launchers: rebuild OpenCOOD's argv and run one of its tool mains."""
from __future__ import annotations

import argparse
import importlib
import sys
from typing import List, Sequence, Tuple

# (flag, kind, help): kind "value" takes one argument, "switch" is store_true
Flag = Tuple[str, str, str]


def add_flags(parser: argparse.ArgumentParser, flags: Sequence[Flag], tool: str) -> None:
    """Declare OpenCOOD's own flags of ``tool`` (so they parse under the opencood-radar dispatcher) plus a
    pass-through list for any other flag of a fork's parser, given after ``--``."""
    for flag, kind, help_text in flags:
        if kind == "switch":
            parser.add_argument(flag, action="store_true", default=None, help=help_text)
        else:
            parser.add_argument(flag, default=None, help=help_text)
    parser.add_argument(
        "opencood_extra", nargs=argparse.REMAINDER,
        help=f"further flags for {tool}, after `--` (e.g. `-- --half` for a fork whose parser has it)",
    )


def opencood_argv(args: argparse.Namespace, flags: Sequence[Flag]) -> List[str]:
    """The argv OpenCOOD's parser sees: the flags that were given, then the pass-through list."""
    out: List[str] = []
    for flag, kind, _ in flags:
        val = getattr(args, flag.lstrip("-").replace("-", "_"), None)
        if val is None or val is False:
            continue
        out += [flag] if kind == "switch" else [flag, str(val)]
    extra = list(getattr(args, "opencood_extra", None) or [])
    if extra and extra[0] == "--":
        extra = extra[1:]
    return out + extra


def run_tool(module_name: str, argv: List[str], verbose: bool = True) -> int:
    """``register_opencood()``, then ``<module_name>.main()`` with ``sys.argv = [module_name] + argv``.

    OpenCOOD's argparse errors (SystemExit) come back as the return code instead of ending the process;
    a missing ``opencood`` prints the install command and returns 2.
    """
    from opencood_radar.host.opencood import register_opencood

    try:
        register_opencood(verbose=verbose)
    except ImportError as exc:  # opencood not installed: the message names the install command
        print(f"opencood-radar: {exc}", file=sys.stderr)
        return 2
    module = importlib.import_module(module_name)  # imported after registration: binds our builders
    register_opencood()  # rebinds names a first import of the tool module took from OpenCOOD's packages
    old = sys.argv
    sys.argv = [module_name] + list(argv)
    print(f"opencood-radar: running {module_name}.main() with argv {argv}", flush=True)
    try:
        module.main()
    except SystemExit as exc:  # argparse inside OpenCOOD
        code = exc.code
        return code if isinstance(code, int) else (0 if code is None else 1)
    finally:
        sys.argv = old
    return 0


def standalone(add_arguments, run, prog: str, argv=None) -> int:
    parser = argparse.ArgumentParser(prog=prog)
    add_arguments(parser)
    return int(run(parser.parse_args(argv)) or 0)
