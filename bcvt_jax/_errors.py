"""What can go wrong, in one vocabulary.

Exceptions are what a user can act on; each carries one line that names the
problem. The CLI prints ``bcvt: error: <message>`` for any :class:`BcvtError`
and exits with status 2.

:class:`RESULTS` is the outcome of a computation that may fail without
raising (inside ``jit``/``vmap``, or with ``throw=False``): an
``equinox.Enumeration`` carried by orbits, simulations, sweeps, least squares,
fits and designs. Each member's message says what to change.
"""

from __future__ import annotations

import equinox as eqx
import jax
import numpy as np


class BcvtError(ValueError):
    """Base class: bad input or a failed computation the user can fix."""


class ParameterError(BcvtError):
    """A parameter file or value, or an operating point, is malformed or non-physical."""


class LinkageError(ParameterError):
    """The link lengths do not make a Grashof crank-rocker that assembles."""


class SolverError(BcvtError):
    """The dynamic solver failed (max steps, non-finite state, no orbit)."""


class LogFormatError(BcvtError):
    """A rig log cannot be read or decoded."""


class FitError(BcvtError):
    """A fit or design optimisation failed or diverged."""


_SOLVER_HINT = ("raise max_steps (reverse_steps under jax.grad), loosen rtol/atol, or check "
                "the parameters (a very stiff kappa_sprag or tiny w_reg)")


class BcvtWarning(UserWarning):
    """Base class: something worked around or to take with care; the CLI prints
    each as one line ``bcvt: warning: <message>``."""


class FitWarning(BcvtWarning):
    """A fit that ran, whose error estimate the user should take with care."""


class RESULTS(eqx.Enumeration):
    """Outcome of a solve, an orbit search or an optimisation."""

    successful = ""
    solver_failed = f"solver error (maximum steps or a non-finite state): {_SOLVER_HINT}"
    no_orbit = ("no periodic orbit found (Newton shooting did not converge): raise "
                "warmup_cycles or newton_steps, or check the parameters")
    not_crank_rocker = "the linkage is not a Grashof crank-rocker, so it cannot be simulated"
    motor_saturated = ("the motor cannot turn the crank this fast under this load: it would "
                       "need a PWM duty above 1 (lower the speed or the load, or raise "
                       "motor_voltage)")
    max_steps = "the optimiser used all its iterations: raise max_steps or give a better start"
    stalled = ("no step lowers the loss any further: the model's accuracy limits the "
               "optimum (tighten rtol/atol) or the problem is poorly scaled")
    infeasible = "no design meets the target within the constraints"


def failed(result) -> jax.Array:
    """True where ``result`` is not :attr:`RESULTS.successful` (array-valued)."""
    return result != RESULTS.successful


def messages(result) -> list[str]:
    """The message of every entry of a (concrete) ``result``, flattened."""
    (value,) = jax.tree.leaves(result)
    flat = np.asarray(value).reshape(-1)
    return [RESULTS[jax.tree.map(lambda _, i=i: np.asarray(flat[i]), result)]
            for i in range(flat.size)]
