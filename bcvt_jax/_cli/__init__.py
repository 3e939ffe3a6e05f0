"""The ``bcvt`` command line: one entry point, one module per subcommand.

Each subcommand module defines ``add_parser(subparsers)`` and ``run(args)``;
they stay thin over the library. ``run`` returns None, or 3 when it wrote its
outputs but they do not meet what was asked (a design target that cannot be met).
Any :class:`~bcvt_jax.BcvtError` (or a missing file) becomes one line on stderr
and exit status 2. The files a command
writes land together at its end, or none does.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import warnings

SUBCOMMANDS = ("kinematics", "pseudostatic", "simulate", "process", "synth", "fit", "compare",
               "design", "sweep", "continuation")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="bcvt",
        description="Beale CVT simulator and design optimizer (bcvt-jax).",
    )
    parser.add_argument("--version", action="version", version=_version())
    parser.add_argument(
        "--no-cache", action="store_true",
        help="do not use the persistent compilation cache (also: BCVT_NO_CACHE=1)",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in SUBCOMMANDS:
        importlib.import_module(f"{__name__}.{name}").add_parser(sub)
    return parser


def _version() -> str:
    """``bcvt-jax X (jax Y, diffrax Z, Python W)``: what a bug report needs."""
    import platform
    from importlib.metadata import version

    from .. import __version__

    return (f"bcvt-jax {__version__} (jax {version('jax')}, diffrax {version('diffrax')}, "
            f"Python {platform.python_version()})")


def main(argv: list[str] | None = None) -> int:
    """Run one ``bcvt`` command (``argv`` None: the process's own arguments; the
    ``bcvt`` script first sets up signal handling, :mod:`_bcvt_main`)."""
    from .. import BcvtError
    from .._io import outputs_together
    from ._common import plan_outputs

    args = build_parser().parse_args(argv)
    try:
        plan_outputs(args)
        _enable_compilation_cache(args, command_line=argv is None)
        with outputs_together(), warnings.catch_warnings():
            warnings.showwarning = _one_line(warnings.showwarning)
            status = args.run(args)  # a command that wrote what it could may return 3
    except BcvtError as e:
        print(f"bcvt: error: {e}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # output piped into `head` and the like
        sys.stderr.close()
        return 0
    except OSError as e:  # a missing input, a full disk, a read-only folder, ...
        where = f": {e.filename}" if e.filename else ""
        reason = e.strerror or str(e)
        if isinstance(e, (FileExistsError, NotADirectoryError)):
            reason = "a file is where a folder of the output path is needed"
        print(f"bcvt: error: {reason}{where}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("bcvt: interrupted", file=sys.stderr)
        return 130
    return status or 0


def _one_line(default):
    """``warnings.showwarning`` that prints the package's own warnings
    (:class:`~bcvt_jax.BcvtWarning`: faults in a log worked around, limits of a
    fit's error estimate, an unusable cache entry) as one line each."""
    from .. import BcvtWarning

    def show(message, category, filename, lineno, file=None, line=None):
        if issubclass(category, BcvtWarning):
            print(f"bcvt: warning: {message}", file=sys.stderr)
        else:
            default(message, category, filename, lineno, file, line)

    return show


# --- persistent compilation cache -----------------------------------------------------


def _enable_compilation_cache(args: argparse.Namespace, command_line: bool) -> None:
    """Keep compiled programs on disk so that the next ``bcvt`` call skips tracing
    and compiling what it has run before (:mod:`bcvt_jax._programs`: exported
    programs, and JAX's persistent compilation cache for the rest). Off with
    ``--no-cache`` or ``BCVT_NO_CACHE=1``.

    Only where ``bcvt`` is the process (``command_line``) does this set JAX's
    compilation cache for every program; ``main([...])`` called from Python
    leaves the session's JAX settings to the library's own programs.
    """
    if args.no_cache:
        os.environ["BCVT_NO_CACHE"] = "1"
    from .._programs import cache_dir, enable_compilation_cache

    root = cache_dir()
    if root is not None and command_line:
        enable_compilation_cache(root)
