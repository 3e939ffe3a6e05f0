"""Files in and out: CSV tables read with clear errors, every output written whole or not at all."""

from __future__ import annotations

import contextlib
import io
import os
import tempfile
import threading
import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ._errors import ParameterError


def load_numbers(stream, **kw) -> np.ndarray:
    """``np.loadtxt(stream, ndmin=2, **kw)`` without its warning about an empty
    input (callers check the shape and say what is wrong in their own words)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        return np.loadtxt(stream, ndmin=2, **kw)


def read_csv_columns(path, required: Sequence[str]) -> dict[str, np.ndarray]:
    """Columns of a CSV file by header name; ``required`` names must be present.

    Raises :class:`ParameterError` naming the file and the problem (missing file
    or column, a non-numeric or short row, no data rows).
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ParameterError(f"table {str(path)!r} not found") from None
    except UnicodeDecodeError as e:
        raise ParameterError(f"table {str(path)!r} is not UTF-8 text (byte {e.start}); save "
                             "it as UTF-8 CSV") from None
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise ParameterError(f"{path.name}: the table is empty")
    header = [h.strip() for h in lines[0].split(",")]
    missing = [c for c in required if c not in header]
    if missing:
        raise ParameterError(
            f"{path.name}: missing column {missing[0]!r} (header is {','.join(header)})"
        )
    if len(lines) < 2:
        raise ParameterError(f"{path.name}: no data rows after the header")
    for i, ln in enumerate(lines[1:], start=2):
        if len(ln.split(",")) != len(header):
            raise ParameterError(
                f"{path.name}: row {i} has {len(ln.split(','))} values, the header has "
                f"{len(header)}"
            )
    try:
        data = load_numbers(io.StringIO("\n".join(lines[1:])), delimiter=",")
    except ValueError as e:
        raise ParameterError(f"{path.name}: not a numeric table ({e})") from None
    if not np.all(np.isfinite(data)):
        row = int(np.argwhere(~np.isfinite(data))[0, 0]) + 2
        raise ParameterError(f"{path.name}: row {row} holds a NaN or infinite value")
    return {h: data[:, j] for j, h in enumerate(header)}


#: Temporary files not yet renamed into place, removed by :func:`discard_pending`
#: (an interrupted ``bcvt`` run leaves none behind).
_PENDING: set[str] = set()
#: The renames of the open :func:`outputs_together` block, if one is open.
_HELD: list[tuple[str, Path]] | None = None
#: Held while files are being renamed into place, so a signal waits for the last one.
COMMIT_LOCK = threading.RLock()


def atomic_write(path: str | os.PathLike, data: bytes | str, *, hold: bool = True) -> None:
    """Write a file whole or not at all (temporary file, then rename); a file that
    is replaced keeps its permissions. Inside :func:`outputs_together` (and with
    ``hold``) the rename waits for the end of the block."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    raw = data.encode() if isinstance(data, str) else data
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    _PENDING.add(tmp)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(raw)
        try:  # an existing file keeps its mode
            mode = path.stat().st_mode & 0o7777
        except FileNotFoundError:  # mkstemp makes it private; give it the usual mode
            umask = os.umask(0)
            os.umask(umask)
            mode = 0o666 & ~umask
        os.chmod(tmp, mode)
        if hold and _HELD is not None:
            _HELD.append((tmp, path))
            return
        os.replace(tmp, path)
        _PENDING.discard(tmp)
    except BaseException:
        _remove(tmp)
        raise


@contextlib.contextmanager
def outputs_together():
    """Every file written inside the block lands at its end, or (on any error) none
    does: a run that writes a table and a figure never leaves only the table."""
    global _HELD
    outer, _HELD = _HELD, []
    held = _HELD
    try:
        yield
    except BaseException:
        for tmp, _ in held:
            _remove(tmp)
        raise
    finally:
        _HELD = outer
    with COMMIT_LOCK:
        for tmp, path in held:
            os.replace(tmp, path)
            _PENDING.discard(tmp)


def discard_pending() -> None:
    """Remove every temporary output not yet renamed into place (interrupted run)."""
    for tmp in list(_PENDING):
        _remove(tmp)


def _remove(tmp: str) -> None:
    _PENDING.discard(tmp)
    with contextlib.suppress(FileNotFoundError):
        os.unlink(tmp)


def write_csv(path: str | Path, header: list[str], rows: np.ndarray, fmt: str = "%.10g") -> None:
    """Write a CSV table whole or not at all."""
    buf = io.StringIO()
    np.savetxt(buf, np.atleast_2d(rows), delimiter=",", header=",".join(header),
               comments="", fmt=fmt)
    atomic_write(path, buf.getvalue())
