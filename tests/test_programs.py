"""Programs kept across processes (bcvt_jax._programs): never stale, never corrupt,
safe to share, and giving the same numbers as a fresh trace."""

import os
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import bcvt_jax as bcvt
from bcvt_jax import _programs
from bcvt_jax._programs import CacheWarning, Program

ROOT = Path(__file__).resolve().parents[1]
CALLS = []


def _poly(x, c, *, power):
    CALLS.append(power)  # runs only when the program is traced
    return {"y": c * x**power, "sum": jnp.sum(x)}


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("BCVT_CACHE_DIR", str(tmp_path))
    monkeypatch.setenv("BCVT_NO_CACHE", "0")
    CALLS.clear()
    return tmp_path / "programs"


def test_a_new_program_object_loads_instead_of_tracing(cache):
    x = np.linspace(0.0, 1.0, 5)
    first = Program(_poly, "poly")(x, 2.0, power=3)
    assert CALLS == [3] and len(list(cache.iterdir())) == 1
    second = Program(_poly, "poly")(x, 2.0, power=3)  # as a new process would
    assert CALLS == [3]
    np.testing.assert_array_equal(first["y"], second["y"])
    np.testing.assert_array_equal(second["y"], 2.0 * x**3)


def test_a_static_option_or_version_change_never_loads_a_stale_program(cache, monkeypatch):
    x = np.linspace(0.0, 1.0, 5)
    Program(_poly, "poly")(x, 2.0, power=3)
    np.testing.assert_array_equal(Program(_poly, "poly")(x, 2.0, power=2)["y"], 2.0 * x**2)
    assert CALLS == [3, 2]
    key = _programs._source_key()
    monkeypatch.setattr(_programs, "_source_key", lambda: key.replace("|", "|9.9.9|", 1))
    Program(_poly, "poly")(x, 2.0, power=3)
    assert CALLS == [3, 2, 3]  # another package version: traced afresh
    Program(_poly, "poly")(x.astype(np.float32), 2.0, power=3)
    assert CALLS == [3, 2, 3, 3]  # another dtype: another program
    assert len(list(cache.iterdir())) == 4


@pytest.mark.parametrize("damage", ["truncate", "garbage", "empty"])
def test_a_corrupt_entry_warns_and_is_rebuilt(cache, damage):
    x = np.arange(4.0)
    Program(_poly, "poly")(x, 1.5, power=2)
    (entry,) = cache.iterdir()
    blob = entry.read_bytes()
    entry.write_bytes({"truncate": blob[: len(blob) // 2], "garbage": os.urandom(len(blob)),
                       "empty": b""}[damage])
    with pytest.warns(CacheWarning, match="corrupt cache entry"):
        out = Program(_poly, "poly")(x, 1.5, power=2)
    np.testing.assert_array_equal(out["y"], 1.5 * x**2)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        np.testing.assert_array_equal(Program(_poly, "poly")(x, 1.5, power=2)["y"], 1.5 * x**2)


def test_no_cache_writes_nothing(cache, monkeypatch):
    monkeypatch.setenv("BCVT_NO_CACHE", "1")
    Program(_poly, "poly")(np.arange(3.0), 1.0, power=1)
    assert not cache.exists()


FILL = """
import numpy as np, jax.numpy as jnp
from bcvt_jax._programs import Program
def f(x, *, n):
    return jnp.cumsum(x) ** n
x = np.arange(50.0)
for n in range(1, 9):
    np.testing.assert_allclose(Program(f, "race")(x, n=n), np.cumsum(x) ** n)
print("OK")
"""


def test_two_processes_filling_one_cache_both_succeed(tmp_path):
    env = {**os.environ, "BCVT_CACHE_DIR": str(tmp_path), "BCVT_NO_CACHE": "0",
           "BCVT_QUIET": "1", "PYTHONPATH": str(ROOT), "JAX_PLATFORMS": "cpu"}
    procs = [subprocess.Popen([sys.executable, "-c", textwrap.dedent(FILL)], env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for _ in range(2)]
    outs = [p.communicate(timeout=600) for p in procs]
    assert all(p.returncode == 0 for p in procs), outs
    assert all(o[0].strip() == "OK" and "Warning" not in o[1] for o in outs)
    entries = list((tmp_path / "programs").iterdir())
    assert len(entries) == 8 and not any(e.name.startswith(".") for e in entries)
    assert subprocess.run([sys.executable, "-c", textwrap.dedent(FILL)], env=env,
                          capture_output=True, text=True).stdout.strip() == "OK"


def test_a_run_is_the_same_with_and_without_the_cache(cache, monkeypatch):
    """A run of the dynamic model from rest (the solver's loop and its custom
    derivative in the kept program) gives the fresh trace's numbers to the last bit."""
    p, ts = bcvt.Params(), jnp.linspace(0.0, 0.3, 4)
    cached = bcvt.run_trace(p, 450.0, 2.5, ts)
    (entry,) = cache.iterdir()
    # the drive's options given at their defaults: the same program, not a second one
    again = bcvt.run_trace(p, 450.0, 2.5, ts, ripple=0.0, phase=0.0)
    assert list(cache.iterdir()) == [entry]
    np.testing.assert_array_equal(np.asarray(again.tho), np.asarray(cached.tho))
    monkeypatch.setenv("BCVT_NO_CACHE", "1")
    fresh = bcvt.run_trace(p, 450.0, 2.5, ts)
    assert np.all(np.isfinite(np.asarray(cached.wo))) and float(cached.tho[-1]) > 0
    for a, b in zip(jax.tree.leaves(cached), jax.tree.leaves(fresh)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
