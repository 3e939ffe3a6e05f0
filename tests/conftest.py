"""Test settings: float64 (set by the package), a headless plotting backend."""

import os

os.environ.setdefault("MPLBACKEND", "Agg")

import bcvt_jax  # noqa: E402,F401  (enables float64 before any test builds arrays)
