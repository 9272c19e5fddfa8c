"""The ``headfit`` command: a thin dispatcher over ``adapt.cli.<name>``.

Each command module defines ``register(subparsers)`` (argparse only, no heavy imports) and
``run(args) -> int``; heavy modules are imported inside ``run`` so start-up stays fast.
User errors (:class:`headfit.errors.HeadfitError`) become one line on stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import importlib
import re
import sys

# Order is the order shown in --help: the pipeline's stages first.
COMMANDS = [
    "demo",
    "adapt",
    "mesh",
    "simulate",
    "click",
    "landmarks",
    "prototype",
    "export",
    "view",
    "animate",
    "batch",
]


def build_parser() -> argparse.ArgumentParser:
    from headfit import __version__

    parser = argparse.ArgumentParser(
        prog="headfit",
        description="Turn 3D face scans into animatable, muscle-rigged heads.",
    )
    parser.add_argument("--version", action="version", version=f"headfit {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        mod = importlib.import_module(f"adapt.cli.{name}")
        p = mod.register(sub)
        p.set_defaults(_module=mod)
    return parser


#: A value that starts with a minus sign and holds a comma: a list of numbers ("-10,5,0"), which
#: argparse would take for an option.
_NUMBER_LIST = re.compile(r"^-\d*\.?\d+(e[-+]?\d+)?(,\s*-?\d*\.?\d+(e[-+]?\d+)?)+$", re.IGNORECASE)


def _join_number_lists(argv: list[str]) -> list[str]:
    """``--pose -10,5,0`` → ``--pose=-10,5,0``, so a negative first number works as typed."""
    out: list[str] = []
    for tok in argv:
        if out and _NUMBER_LIST.match(tok) and out[-1].startswith("--") and "=" not in out[-1]:
            out[-1] = f"{out[-1]}={tok}"
        else:
            out.append(tok)
    return out


def _flags_of(options, parser, args) -> str:
    """`` (--landmarks, --auto-landmarks)``: this command's spelling of the parameters an error
    names (the library's messages name none)."""
    if not options:
        return ""
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    command = sub.choices.get(getattr(args, "command", None))
    flags = [a.option_strings[-1] for name in options for a in (command._actions if command else [])
             if a.dest == name and a.option_strings]
    return f" ({', '.join(flags)})" if flags else ""


def main(argv=None) -> int:
    from headfit.errors import HeadfitError

    parser = build_parser()
    args = parser.parse_args(_join_number_lists(list(sys.argv[1:] if argv is None else argv)))
    if not getattr(args, "_module", None):
        parser.print_help()
        return 2
    try:
        return int(args._module.run(args) or 0)
    except HeadfitError as e:
        print(f"headfit {args.command}: error: {e}{_flags_of(e.options, parser, args)}", file=sys.stderr)
        return e.exit_code
    except KeyboardInterrupt:
        print("headfit: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0
