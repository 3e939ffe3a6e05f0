"""The ``bcvt`` command line: one entry point, one module per subcommand.

Each subcommand module defines ``add_parser(subparsers)`` and ``run(args)``;
they stay thin over the library. Any :class:`~bcvt_jax.BcvtError` (or a
missing file) becomes one line on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from pathlib import Path

SUBCOMMANDS = ("kinematics", "pseudostatic", "simulate", "process", "synth", "fit", "design",
               "sweep")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="bcvt",
        description="Beale CVT simulator and design optimizer (bcvt-jax).",
    )
    parser.add_argument(
        "--no-cache", action="store_true",
        help="do not use the persistent compilation cache (also: BCVT_NO_CACHE=1)",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in SUBCOMMANDS:
        importlib.import_module(f"{__name__}.{name}").add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    from .. import BcvtError

    args = build_parser().parse_args(argv)
    try:
        _enable_compilation_cache(args, command_line=argv is None)
        args.run(args)
    except BcvtError as e:
        print(f"bcvt: error: {e}", file=sys.stderr)
        return 2
    except (FileNotFoundError, IsADirectoryError, PermissionError) as e:
        print(f"bcvt: error: {e.strerror}: {e.filename}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # output piped into `head` and the like
        sys.stderr.close()
        return 0
    except KeyboardInterrupt:
        print("bcvt: interrupted", file=sys.stderr)
        return 130
    return 0


# --- persistent compilation cache -----------------------------------------------------


def compilation_cache_dir() -> Path:
    """``$BCVT_CACHE_DIR``, else ``$XDG_CACHE_HOME/bcvt-jax/xla`` (``~/.cache/...``)."""
    if os.environ.get("BCVT_CACHE_DIR"):
        return Path(os.environ["BCVT_CACHE_DIR"]).expanduser()
    root = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(root).expanduser() / "bcvt-jax" / "xla"


def _enable_compilation_cache(args: argparse.Namespace, command_line: bool) -> None:
    """Keep compiled programs on disk so that the next ``bcvt`` call with the same
    shapes skips XLA compilation (JAX's persistent compilation cache). Off with
    ``--no-cache`` or ``BCVT_NO_CACHE=1``. Programs that compile in under 0.2 s
    are not kept, unless ``JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS`` says
    otherwise. JAX never caches a program that calls back to Python; the
    solvers' runtime checks are no such callbacks because bcvt_jax sets
    ``EQX_ON_ERROR=nan``.

    Only where ``bcvt`` is the process (``command_line``): ``main([...])`` called
    from Python leaves the session's JAX settings alone.
    """
    off = args.no_cache or os.environ.get("BCVT_NO_CACHE", "0").strip() not in ("", "0")
    if off or not command_line:
        return
    import jax

    jax.config.update("jax_compilation_cache_dir", str(compilation_cache_dir()))
    if "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS" not in os.environ:
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.2)
