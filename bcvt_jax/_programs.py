"""Compiled programs that outlive the process: trace once, keep the program on disk.

Tracing the dynamic model (building its jaxpr: the solver loop, the orbit's
Newton loop, vmap) takes far longer than running it, and JAX's own
persistent compilation cache keeps only the compiled executable, so every new
process traces again. A :class:`Program` is a jitted function whose traced
form is also serialized with ``jax.export`` (StableHLO) into a per-user
cache. A new process loads it instead of tracing, and the persistent
compilation cache beside it spares the compile.

The cache directory is ``$BCVT_CACHE_DIR``, else ``$XDG_CACHE_HOME/bcvt-jax``
(``~/.cache/bcvt-jax``): ``programs/`` holds the exported programs,
``xla/`` JAX's compilation cache. ``BCVT_NO_CACHE=1`` turns both off.
An entry is named by a hash of everything that could change the program:
package version and source, jax and jaxlib versions, platform, the program's
name, its static options and the structure, shapes and dtypes of its
arguments (so the number of sprag units and every solver option are in it);
a stale entry is never loaded. A corrupt or unreadable entry is ignored with
a one-line warning and rebuilt. Entries are written to a temporary name and
renamed, so processes sharing the directory never see half an entry.

Programs run from the cache only on concrete inputs; under a user's
``jit``/``grad``/``vmap`` they are traced as usual.
"""

from __future__ import annotations

import functools
import hashlib
import importlib
import importlib.metadata
import json
import os
import sys
import time
import warnings
from pathlib import Path

import equinox as eqx
import jax
import numpy as np

from ._errors import RESULTS, BcvtWarning
from ._io import atomic_write

_FORMAT = 1  # bump when the entry layout changes


class CacheWarning(BcvtWarning):
    """A cache entry could not be read or written; the program was rebuilt."""


def cache_dir() -> Path | None:
    """Where programs are kept, or None when ``BCVT_NO_CACHE`` is set."""
    if os.environ.get("BCVT_NO_CACHE", "0").strip() not in ("", "0"):
        return None
    if os.environ.get("BCVT_CACHE_DIR"):
        return Path(os.environ["BCVT_CACHE_DIR"]).expanduser()
    root = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(root).expanduser() / "bcvt-jax"


@functools.lru_cache(maxsize=1)
def _source_key() -> str:
    """Package version, a hash of its source, and the JAX stack."""
    h = hashlib.sha256()
    root = Path(__file__).parent
    for f in sorted(root.rglob("*.py")):
        h.update(str(f.relative_to(root)).encode())
        h.update(f.read_bytes())
    try:
        version = importlib.metadata.version("bcvt-jax")
    except importlib.metadata.PackageNotFoundError:
        version = "local"
    parts = [version, h.hexdigest()[:16], jax.__version__,
             importlib.metadata.version("jaxlib"), jax.default_backend(),
             str(jax.config.jax_enable_x64), os.environ.get("EQX_ON_ERROR", "")]
    return "|".join(parts)


_xla_cache_on = False


def enable_compilation_cache(root: Path) -> None:
    """JAX's persistent compilation cache under ``root/xla``, unless the user set one."""
    global _xla_cache_on
    if _xla_cache_on:
        return
    _xla_cache_on = True
    if jax.config.jax_compilation_cache_dir:
        return
    jax.config.update("jax_compilation_cache_dir", str(root / "xla"))
    if "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS" not in os.environ:
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.2)


# --- outputs as plain structures: jax.export keeps lists, dicts and arrays -----------


def _skeleton(x, leaves: list):
    """A JSON-able description of ``x`` (leaves replaced by their index)."""
    if isinstance(x, eqx.Enumeration) or type(x).__name__ == "EnumerationItem":
        (v,) = jax.tree.leaves(x)
        leaves.append(v)
        return {"enum": len(leaves) - 1}
    if isinstance(x, eqx.Module):
        cls = type(x)
        fields = {k: _skeleton(getattr(x, k), leaves) for k in x.__dataclass_fields__}
        return {"module": f"{cls.__module__}:{cls.__qualname__}", "fields": fields}
    if isinstance(x, dict):
        return {"dict": {k: _skeleton(v, leaves) for k, v in x.items()}}
    if isinstance(x, (tuple, list)):
        return {"seq": [_skeleton(v, leaves) for v in x]}
    if x is None:
        return None
    leaves.append(x)
    return len(leaves) - 1


def _rebuild(sk, leaves):
    if sk is None:
        return None
    if isinstance(sk, int):
        return leaves[sk]
    if "enum" in sk:
        return jax.tree.unflatten(jax.tree.structure(RESULTS.successful), [leaves[sk["enum"]]])
    if "module" in sk:
        mod, _, name = sk["module"].partition(":")
        if not mod.startswith("bcvt_jax."):
            raise ValueError(f"foreign class {sk['module']}")
        cls = getattr(importlib.import_module(mod), name)
        obj = object.__new__(cls)
        for k, v in sk["fields"].items():
            object.__setattr__(obj, k, _rebuild(v, leaves))
        return obj
    if "dict" in sk:
        return {k: _rebuild(v, leaves) for k, v in sk["dict"].items()}
    return tuple(_rebuild(v, leaves) for v in sk["seq"])


# --- programs ----------------------------------------------------------------------


def _say(message: str) -> None:
    """A notice on stderr when it is a terminal (pipes and logs stay clean), unless
    ``BCVT_QUIET=1``."""
    quiet = os.environ.get("BCVT_QUIET", "0").strip() not in ("", "0")
    if not quiet and hasattr(sys.stderr, "isatty") and sys.stderr.isatty():
        print(message, file=sys.stderr, flush=True)


class _Entry:
    """One loaded or freshly exported program of one signature."""

    def __init__(self, exported, skeleton):
        self.call = jax.jit(exported.call)
        self.skeleton = skeleton

    def __call__(self, leaves):
        return _rebuild(self.skeleton, self.call(*leaves))


def padded_chunks(n: int, size: int) -> list[np.ndarray]:
    """Indices of ``n`` items in chunks of ``size``, the last padded with copies of
    its first item, so that one compiled program of ``size`` lanes serves any ``n``."""
    out = []
    for start in range(0, n, size):
        idx = np.arange(start, start + size)
        out.append(np.where(idx < n, idx, start))
    return out


class Program:
    """``fn(*args, **static)`` jitted, with its traced program kept across processes.

    ``describe(*args, **static)`` says in words what is being prepared, for the
    one-line notice printed when a program must be traced (first run only).
    """

    def __init__(self, fn, name: str, describe=None):
        self.fn = fn
        self.name = name
        self.describe = describe
        self._entries: dict[str, _Entry] = {}
        self._jits: dict[tuple, object] = {}
        functools.update_wrapper(self, fn)

    def __call__(self, *args, **static):
        leaves, treedef = jax.tree.flatten(args)
        root = cache_dir()
        if root is None or any(isinstance(x, jax.core.Tracer) for x in leaves):
            return self._traced(*args, **static)
        leaves = [np.asarray(x) if not isinstance(x, jax.Array) else x for x in leaves]
        sig = "\n".join([
            f"format {_FORMAT}", self.name, _source_key(), str(treedef),
            repr(sorted(static.items())),
            ";".join(f"{np.dtype(x.dtype).str}{tuple(np.shape(x))}" for x in leaves),
        ])
        if "0x" in sig:  # an object's address in the structure: not reproducible
            return self._traced(*args, **static)
        key = hashlib.sha256(sig.encode()).hexdigest()[:32]
        entry = self._entries.get(key)
        if entry is None:
            enable_compilation_cache(root)
            path = root / "programs" / f"{self.name}-{key}.bin"
            entry = self._load(path, sig)
            if entry is None:
                entry = self._export(treedef, leaves, static, path, sig, args)
            self._entries[key] = entry
        return entry(leaves)

    def _traced(self, *args, **static):
        names = tuple(sorted(static))
        jitted = self._jits.get(names)
        if jitted is None:
            jitted = self._jits[names] = jax.jit(self.fn, static_argnames=names)
        return jitted(*args, **static)

    def _load(self, path: Path, sig: str) -> _Entry | None:
        try:
            blob = path.read_bytes()
        except FileNotFoundError:
            return None
        except OSError as e:
            warnings.warn(f"cannot read cache entry {path}: {e.strerror}; rebuilding",
                          CacheWarning, stacklevel=3)
            return None
        try:
            n = int.from_bytes(blob[:8], "little")
            head = json.loads(blob[8 : 8 + n].decode())
            if head["sig"] != sig:  # a hash collision or a foreign file: never load it
                return None
            exported = jax.export.deserialize(bytearray(blob[8 + n :]))
            return _Entry(exported, head["skeleton"])
        except Exception as e:  # noqa: BLE001  (any corruption: rebuild)
            warnings.warn(f"ignoring corrupt cache entry {path.name} ({type(e).__name__}); "
                          "rebuilding it", CacheWarning, stacklevel=3)
            return None

    def _export(self, treedef, leaves, static, path: Path, sig: str, args) -> _Entry:
        what = self.describe(*args, **static) if self.describe else self.name
        _say(f"bcvt: preparing {what} (first run only) ...")
        t0 = time.perf_counter()
        box = {}

        def flat(*xs):
            out = self.fn(*jax.tree.unflatten(treedef, xs), **static)
            out_leaves: list = []
            box["skeleton"] = _skeleton(out, out_leaves)
            return out_leaves

        exported = jax.export.export(jax.jit(flat))(
            *[jax.ShapeDtypeStruct(np.shape(x), x.dtype) for x in leaves])
        entry = _Entry(exported, box["skeleton"])
        _write(path, sig, box["skeleton"], exported.serialize())
        _say(f"bcvt: prepared in {time.perf_counter() - t0:.1f} s; kept in {path.parent}")
        return entry


def _write(path: Path, sig: str, skeleton, payload: bytes) -> None:
    """Write an entry whole or not at all; a failure to write only costs the next
    process the time to trace again."""
    head = json.dumps({"sig": sig, "skeleton": skeleton}).encode()
    try:
        atomic_write(path, len(head).to_bytes(8, "little") + head + bytes(payload), hold=False)
    except OSError as e:
        warnings.warn(f"cannot keep the compiled program in {path.parent}: {e.strerror}",
                      CacheWarning, stacklevel=4)
