"""Gain margin on K1 = K_s K_d / (N J_d), the loop gain from U_d to the torque's acceleration.

The plant's K_d (a torque drive's: its torque gain k_T, K1 = K_s k_T / (N J_d)) is scaled by g while the controller keeps its nominal model (as a plant that is
really stronger than identified would do to it), and g is bisected to the edge of stability on
a given scenario. The loop is nonlinear (saturation, friction, the STSMC's sqrt), so stability
is judged on the trajectory the scenario drives, and the loop is unstable at g when either:
- it diverges (|T| > 1e6 N.m or not finite);
- it does not forget a kick: a one-sample pulse of PULSE_NM on the measured torque at
  PULSE_AT of the run leaves a difference max |T_pulsed - T| over the run's last WINDOW of at
  least DECAY of its value over the WINDOW after the pulse (a growing or undamped oscillation:
  what the Ziegler-Nichols ultimate gain marks on the linear loop);
- it oscillates on its own: the RMS of the torque error above OSC_HZ over the run's second half
  exceeds OSC_FRACTION of the rated torque (the saturating limit cycles a too-strong plant puts
  the loop in are discrete-time orbits that lock to the sample grid and forget a kick).
OSC_HZ sits above the forced response's harmonics of a 1 Hz scenario (0.04-0.7 N.m on the
shipped gains) and below the limit cycles (70-90 Hz, 9-500 N.m): scan on rated-sine-1hz.
Protections are off during the scan: it measures the loop, not the bench's trips.
"""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from elsd.sim.engine import SimSetup, simulate_fast
from elsd.scenario import SIG_NOISE
from plant_emulator.params import DRIVE_GAIN_FIELD

PULSE_NM = 10.0         # 10 % of the rated torque, one sample: well above the STSMC's chatter
PULSE_AT = 0.4          # fraction of the run where the pulse comes
WINDOW = 0.1            # fraction of the run each pulse window spans
DECAY = 0.5             # stable: the pulse's effect at the end is below half its first swing
OSC_HZ = 30.0           # the error above this is oscillation, not tracking of the scenario
OSC_FRACTION = 0.05     # ... and more than 5 % of T_rated RMS of it is a sustained oscillation


def high_passed_rms(x: np.ndarray, dt: float, f_hz: float) -> float:
    """RMS of x's content above f_hz (FFT, bins below zeroed)."""
    spectrum = np.fft.rfft(x - np.mean(x))
    spectrum[np.fft.rfftfreq(x.size, dt) < f_hz] = 0.0
    return float(np.sqrt(np.mean(np.fft.irfft(spectrum, x.size) ** 2)))


def instability(setup: SimSetup, controller: str, gains, g: float) -> str | None:
    """Why the loop is unstable with the plant's drive gain (K_d or torque_gain) x g (None: it is stable)."""
    field = DRIVE_GAIN_FIELD[setup.command]
    s = replace(setup.on(replace(setup.params, **{field: getattr(setup.params, field) * g})), protect=False)
    sig = s.signals()
    n = sig.shape[1]
    base = simulate_fast(s, controller, gains, sig=sig)
    if base.tripped:
        return "diverged"
    osc = high_passed_rms(base.error[n // 2:], s.dt, OSC_HZ)
    if osc > OSC_FRACTION * s.controller_model.T_rated:
        return f"oscillation: {osc:.3g} N.m rms above {OSC_HZ:g} Hz"
    k0, w = int(PULSE_AT * n), max(1, int(WINDOW * n))
    kicked = sig.copy()
    kicked[SIG_NOISE, k0] += PULSE_NM
    pulsed = simulate_fast(s, controller, gains, sig=kicked)
    if pulsed.tripped:
        return "diverged"
    d = np.abs(pulsed.torque - base.torque)
    first, last = float(np.max(d[k0:k0 + w])), float(np.max(d[n - w:]))
    if not last < DECAY * first:
        return f"undamped: a kick's effect {last:.3g} N.m at the end, {first:.3g} N.m after it"
    return None


def gain_margin(setup: SimSetup, controller: str, gains, g_max: float = 64.0,
                rel_tol: float = 0.01) -> float:
    """The factor on K1 at the edge of stability (geometric bisection to rel_tol): stable at
    g = 1 up to it. inf if still stable at g_max, 0 if unstable down to 1/g_max."""
    def stable(g: float) -> bool:
        return instability(setup, controller, gains, g) is None

    if stable(1.0):
        lo, hi = 1.0, 2.0
        while stable(hi):
            lo, hi = hi, 2.0 * hi
            if lo >= g_max:
                return math.inf
    else:
        lo, hi = 0.5, 1.0
        while not stable(lo):
            lo, hi = 0.5 * lo, lo
            if hi <= 1.0 / g_max:
                return 0.0
    while hi / lo > 1.0 + rel_tol:
        mid = math.sqrt(lo * hi)
        if stable(mid):
            lo = mid
        else:
            hi = mid
    return math.sqrt(lo * hi)
