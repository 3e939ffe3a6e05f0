"""Signal tools shared by rig processing and identification: Savitzky-Golay
derivatives (scipy's coefficients), the FFT low-pass of whole cycles, and the
speed of an angle over a periodic cycle.

Identification estimates the model's output speed with the same filter as the
measured one (:func:`cycle_speed`), so the filter's smoothing of every
engagement cancels between the two.
"""

from __future__ import annotations

import functools

import jax.numpy as jnp
import numpy as np

from .._errors import LogFormatError


@functools.lru_cache(maxsize=16)
def _derivative_coefficients(window: int, order: int) -> np.ndarray:
    from scipy.signal import savgol_coeffs

    return savgol_coeffs(window, order, deriv=1, use="dot")


def savgol_derivative(y: np.ndarray, window: int = 25, order: int = 3) -> np.ndarray:
    """d y / d(index) by local least-squares polynomials (Savitzky-Golay) of
    ``order`` over ``window`` (odd) points; the ends use the polynomial fitted
    to the first / last ``window`` points."""
    from scipy.signal import savgol_filter

    y = np.asarray(y, dtype=float)
    if window % 2 == 0 or window <= order:
        raise ValueError("savgol window must be odd and longer than the order")
    if len(y) < window:
        raise LogFormatError(f"too few points ({len(y)}) for a {window}-point speed estimate")
    return savgol_filter(y, window, order, deriv=1, mode="interp")


def fft_lowpass(y: np.ndarray, n_cycles: int, multiple: float) -> np.ndarray:
    """Keep harmonics up to ``multiple`` times the cycle frequency of a series of
    ``n_cycles`` whole cycles sampled evenly per cycle."""
    spec = np.fft.rfft(y)
    spec[int(np.floor(multiple * n_cycles)) + 1:] = 0.0
    return np.fft.irfft(spec, n=len(y))


def cycle_speed(theta, advance, period, savgol=(25, 3)):
    """Speed [rad/s] of an angle sampled at ``k`` even instants of a periodic cycle
    of ``period`` [s] (``theta[k]`` would be ``theta[0] + advance``), by the
    Savitzky-Golay derivative of ``savgol = (window, order)`` taken around the
    cycle. Works on numpy and traced JAX arrays alike."""
    h, k = savgol[0] // 2, theta.shape[-1]
    coef = jnp.asarray(_derivative_coefficients(*savgol))
    ext = jnp.concatenate([theta[-h:] - advance, theta, theta[:h] + advance])
    return jnp.convolve(ext, coef[::-1], mode="valid") * (k / period)
