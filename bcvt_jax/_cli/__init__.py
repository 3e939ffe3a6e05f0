"""The ``bcvt`` command line: one entry point, one module per subcommand.

Each subcommand module defines ``add_parser(subparsers)`` and ``run(args)``;
they stay thin over the library. Any :class:`~bcvt_jax.BcvtError` (or a
missing file) becomes one line on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys

SUBCOMMANDS = ("kinematics", "pseudostatic", "simulate")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="bcvt",
        description="Beale CVT simulator and design optimizer (bcvt-jax).",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in SUBCOMMANDS:
        importlib.import_module(f"{__name__}.{name}").add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    from .._errors import BcvtError

    args = build_parser().parse_args(argv)
    try:
        args.run(args)
    except BcvtError as e:
        print(f"bcvt: error: {e}", file=sys.stderr)
        return 2
    except (FileNotFoundError, IsADirectoryError, PermissionError) as e:
        print(f"bcvt: error: {e.strerror}: {e.filename}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("bcvt: interrupted", file=sys.stderr)
        return 130
    return 0
