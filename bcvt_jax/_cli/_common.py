"""Option parsing and output helpers shared by the subcommands."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from .. import PARAMETER_NAMES, BcvtError, Params, write_csv  # noqa: F401

#: Most values one list or range on the command line may give.
MAX_VALUES = 10_000
#: Most operating points one simulation run may hold.
MAX_POINTS = 100_000


def number_list(text: str) -> np.ndarray:
    """``"200,250,300"`` or ``"200:600:50"`` (start:stop:step, stop included);
    finite numbers, at most :data:`MAX_VALUES` of them."""
    bad = argparse.ArgumentTypeError(
        f"{text!r} is not a list like 200,250,300 or a range like 200:600:50")
    try:
        if ":" in text:
            parts = [float(x) for x in text.split(":")]
            if len(parts) != 3 or not np.all(np.isfinite(parts)):
                raise bad
            start, stop, step = parts
            if step <= 0 or stop < start:
                raise bad
            n = (stop - start) / step + 1
            if n > MAX_VALUES:
                raise argparse.ArgumentTypeError(
                    f"{text!r} gives {n:.3g} values; at most {MAX_VALUES}")
            return start + step * np.arange(int(np.floor(n - 1 + 1e-9)) + 1)
        values = np.array([float(x) for x in text.split(",") if x.strip()])
    except ValueError:
        raise bad from None
    if not np.all(np.isfinite(values)):
        raise argparse.ArgumentTypeError(f"{text!r}: values must be finite numbers")
    if values.size > MAX_VALUES:
        raise argparse.ArgumentTypeError(f"{text!r} gives {values.size} values; at most "
                                         f"{MAX_VALUES}")
    return values


def add_params_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--params", metavar="FILE.toml", default=None,
        help="parameter file (TOML, [params] table; SI units; keys: "
             + ", ".join(PARAMETER_NAMES) + "; a tabulated spring gives both spring_deflection "
             "[rad] and spring_torque [N m] as lists, see docs/model.md section 4); missing "
             "keys take the seed defaults",
    )
    parser.add_argument(
        "--set", action="append", default=[], metavar="NAME=VALUE",
        help="change one parameter after --params, e.g. --set load_fan=2e-3 (a fan load, "
             "N m s^2/rad^2); repeat for several",
    )


def _setting(item: str) -> tuple[str, float]:
    name, eq, value = item.partition("=")
    if not eq:
        raise BcvtError(f"--set {item!r}: give NAME=VALUE, e.g. --set load_fan=2e-3")
    try:
        return name.strip(), float(value)
    except ValueError:
        raise BcvtError(f"--set {item!r}: {value.strip()!r} is not a number") from None


def apply_sets(p: Params, args: argparse.Namespace) -> Params:
    """``p`` with every ``--set NAME=VALUE`` applied and the result checked."""
    from .. import params_from_dict

    sets = dict(_setting(item) for item in getattr(args, "set", []))
    if "n_units" in sets:
        raise BcvtError("--set n_units: use --units (or n_units in --params)")
    return params_from_dict(sets, p) if sets else p


def read_params(args: argparse.Namespace) -> tuple[Params, dict]:
    """The ``--params`` file's parameters (seed defaults without one) with every
    ``--set`` applied, and the file's other tables."""
    from .. import read_parameter_file

    p, tables = read_parameter_file(args.params) if args.params else (Params(), {})
    return apply_sets(p, args), tables


def params_from_args(args: argparse.Namespace) -> Params:
    return read_params(args)[0]


def print_table(header: list[str], rows: np.ndarray, fmt: str = "{:.6g}") -> None:
    widths = [max(12, len(h) + 2) for h in header]
    print("".join(f"{h:>{w}}" for h, w in zip(header, widths)))
    for row in np.atleast_2d(rows):
        print("".join(f"{fmt.format(v):>{w}}" for v, w in zip(row, widths)))


def save_figure(fig, path) -> None:
    """:func:`bcvt_jax.save_figure` (imports matplotlib only when a figure is saved)."""
    from .. import save_figure as save

    save(fig, path)


#: File formats a figure can be saved in (matplotlib's Agg and vector backends).
FIGURE_FORMATS = ("png", "pdf", "svg", "svgz", "eps", "ps", "jpg", "jpeg", "tif", "tiff",
                  "webp", "pgf")


def check_figure(path: Path) -> Path:
    """``path`` if matplotlib can write a figure in its format, else a one-line error."""
    if path.suffix.lstrip(".").lower() not in FIGURE_FORMATS:
        raise BcvtError(f"figure {str(path)!r}: unknown format {path.suffix or '(none)'!r} "
                        f"(use .{', .'.join(FIGURE_FORMATS)})")
    return path


def plan_outputs(args: argparse.Namespace) -> None:
    """Refuse, before anything is computed or written, outputs that would clash:
    a figure in an unknown format, two outputs on one path, an output on an input
    (the options a subcommand names in ``set_defaults(inputs=...)``), an output onto
    something that is not a regular file (a device, a fifo)."""
    outs = [Path(p) for p in (getattr(args, "out", None),) if p]
    fig = figure_path(args) if hasattr(args, "no_figure") else None
    if fig is not None:
        outs.append(check_figure(fig))
    if getattr(args, "plot", None) is not None:
        outs.append(check_figure(plot_path(args)))
    ins = []
    for name in getattr(args, "inputs", ()):  # each subcommand declares its input files
        value = getattr(args, name, None)
        ins += value if isinstance(value, list) else [value] if value else []
    ins = {Path(p).resolve() for p in ins}
    seen: dict[Path, Path] = {}
    for out in outs:
        key = out.resolve()
        if key in seen:
            raise BcvtError(f"two outputs would be written to {str(out)!r}: give --figure "
                            "(or --plot) another name")
        if key in ins:
            raise BcvtError(f"output {str(out)!r} is also an input: it would be replaced")
        if out.exists() and not out.is_file():
            raise BcvtError(f"output {str(out)!r} is not a regular file")
        seen[key] = out


def plot_path(args: argparse.Namespace) -> Path:
    """``--plot FILE``, or with a bare ``--plot`` the ``--out`` path with ``.png``."""
    if args.plot:
        return Path(args.plot)
    return Path(args.out).with_suffix(".png") if args.out else Path("simulate.png")


def figure_path(args: argparse.Namespace) -> Path | None:
    """``--figure`` if given, else the ``--out`` path with ``.png``; None with --no-figure."""
    if getattr(args, "no_figure", False):
        return None
    if getattr(args, "figure", None):
        return Path(args.figure)
    if getattr(args, "out", None):
        return Path(args.out).with_suffix(".png")
    return None


def add_figure_options(parser: argparse.ArgumentParser) -> None:
    """``--figure`` and ``--no-figure``; resolve them with :func:`figure_path`."""
    parser.add_argument("--figure", metavar="FILE.png",
                        help="write the figure here (default: next to --out, as .png)")
    parser.add_argument("--no-figure", action="store_true", help="do not draw the figure")


def add_output_options(parser: argparse.ArgumentParser, what: str) -> None:
    parser.add_argument("--out", metavar="FILE.csv", help=f"write the {what} table here")
    add_figure_options(parser)


def require(cond: bool, message: str) -> None:
    if not cond:
        raise BcvtError(message)
