"""Independent references for the tests (numpy/scipy only, no code shared with bcvt_jax)."""
