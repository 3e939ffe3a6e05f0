"""Errors a user can act on. Each carries one line that names the problem.

The CLI prints ``bcvt: error: <message>`` for any :class:`BcvtError` and exits
with status 2; nothing else reaches the user as a traceback.
"""


class BcvtError(ValueError):
    """Base class: bad input or a failed computation the user can fix."""


class ParameterError(BcvtError):
    """A parameter file or value is malformed or non-physical."""


class LinkageError(ParameterError):
    """The link lengths do not make a Grashof crank-rocker that assembles."""


class SolverError(BcvtError):
    """The dynamic solver failed (max steps, non-finite state)."""


class LogFormatError(BcvtError):
    """A rig log cannot be read or decoded."""


class FitError(BcvtError):
    """A fit or design optimisation failed or diverged."""
