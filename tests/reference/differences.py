"""Central differences combined by Richardson extrapolation (truncation O(h^4)),
computed in one compiled program with the derivative they check."""

import jax
import jax.numpy as jnp
import numpy as np


def derivative_and_differences(derivative, f, x, h):
    """``(derivative(x), fd)``: ``fd[..., i]`` is the derivative of ``f`` along
    coordinate ``i`` from central differences at steps ``h[i]`` and ``2 h[i]``,
    ``(4 D(h) - D(2 h)) / 3``, laid out as ``jax.jacfwd(f)(x)`` (for a scalar
    ``f``, as its gradient). One ``jax.jit`` holds both, so they compile once."""
    e = jnp.diag(jnp.asarray(h, float))
    shifts = jnp.concatenate([e, -e, 2 * e, -2 * e])
    d, vals = jax.jit(lambda x: (derivative(x), jax.vmap(f)(x + shifts)))(x)
    n = len(h)
    plus, minus, plus2, minus2 = (np.asarray(vals[k * n:(k + 1) * n]) for k in range(4))
    h = np.asarray(h, float).reshape((n,) + (1,) * (plus.ndim - 1))
    fd = (4 * (plus - minus) / (2 * h) - (plus2 - minus2) / (4 * h)) / 3
    return np.asarray(d), np.moveaxis(fd, 0, -1)
