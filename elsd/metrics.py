"""Tracking and step-response metrics over sampled traces (pure functions)."""
from __future__ import annotations

import numpy as np


def iae(error: np.ndarray, dt: float) -> float:
    """Integral of |e| (thesis eq. 4.36/5.5), trapezoidal like the thesis' listing."""
    a = np.abs(error)
    return float(np.sum(0.5 * (a[1:] + a[:-1])) * dt)


def max_abs(error: np.ndarray) -> float:
    return float(np.max(np.abs(error)))


def step_info(t: np.ndarray, y: np.ndarray, final: float, settling_band: float = 0.02,
              rise: tuple[float, float] = (0.1, 0.9)) -> dict[str, float]:
    """Rise time (10-90 %), settling time (last entry into the +-2 % band), overshoot (%)
    and peak, with the same definitions as python-control's step_info (checked in the tests);
    a response that never reaches 90 % has an infinite rise time."""
    y = np.asarray(y, dtype=float)
    lo, hi = rise[0] * final, rise[1] * final
    i_lo = int(np.argmax(y >= lo))
    i_hi = int(np.argmax(y >= hi))
    outside = np.flatnonzero(np.abs(y - final) > settling_band * abs(final))
    settle = t[outside[-1] + 1] if outside.size and outside[-1] + 1 < t.size else t[0]
    if outside.size and outside[-1] + 1 >= t.size:
        settle = np.inf
    peak = float(np.max(y))
    return {
        "rise_time_s": float(t[i_hi] - t[i_lo]) if np.any(y >= hi) else np.inf,
        "settling_time_s": float(settle),
        "overshoot_pct": float(max(0.0, (peak - final) / final * 100.0)),
        "peak": peak,
    }


def sine_fit(t: np.ndarray, y: np.ndarray, f_hz: float) -> tuple[float, float]:
    """(amplitude, phase [rad]) of y ~ a sin(2 pi f t + phase) + offset, least squares over the
    samples given (pass whole periods: then the fit is the Fourier coefficient at f, and the
    harmonics and a constant do not leak into it)."""
    w = 2.0 * np.pi * f_hz
    basis = np.column_stack([np.sin(w * t), np.cos(w * t), np.ones_like(t)])
    (s, c, _), *_ = np.linalg.lstsq(basis, np.asarray(y, dtype=float), rcond=None)
    return float(np.hypot(s, c)), float(np.arctan2(c, s))


def whole_periods(n: int, dt: float, f_hz: float, span_s: float) -> slice:
    """The last samples of an n-sample record covering a whole number of periods of f_hz, as
    close to span_s as whole periods allow (at least one)."""
    periods = max(1, int(round(span_s * f_hz)))
    m = int(round(periods / f_hz / dt))
    return slice(max(0, n - m), n)
