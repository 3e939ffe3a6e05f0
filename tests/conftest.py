"""Test settings: float64 (set by the package), a headless plotting backend."""

import os

os.environ.setdefault("MPLBACKEND", "Agg")

import bcvt_jax  # noqa: E402,F401  (enables float64 before any test builds arrays)

# The longest files first, so that two workers (pytest-xdist, one file each at a
# time) end together instead of one waiting on the notebooks at the end.
_FIRST = ("test_notebooks.py", "test_design_dynamic.py", "test_identify.py", "test_simulate.py")


def pytest_collection_modifyitems(items):
    rank = {name: i for i, name in enumerate(_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(_FIRST)))
