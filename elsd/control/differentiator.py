"""Estimate dT/dt of the measured shaft torque: a critically damped second-order state-variable
filter, discretized exactly for a first-order-hold (piecewise-linear) input at the control period.

    x1' = x2,  x2' = wf^2 (T - x1) - 2 wf x2      ->  x1 ~ T low-passed, x2 ~ dT/dt

First-order hold rather than zero-order hold: with wf close to the sampling rate, a ZOH
staircase makes x2 ripple within each period and the sampled x2 under-reads a ramp's slope
(by 7 % at 150 Hz, 1 kHz); with FOH a ramp's slope is exact and the estimate refers to the
current sample instead of half a period earlier.

Chosen over Levant's robust exact differentiator by measurement (docs/model.md, "Torque
differentiator"; `python tests/bench/bench_differentiator.py`).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

N_COEF = 8      # Phi (row-major 2x2), Gamma0, Gamma1
N_STATE = 3     # x1, x2, previous input


def svf_coefficients(bandwidth_hz: float, dt: float) -> np.ndarray:
    """Phi, Gamma0, Gamma1 of x[k+1] = Phi x[k] + Gamma0 T[k] + Gamma1 (T[k+1] - T[k])."""
    w = 2.0 * math.pi * bandwidth_hz
    e = math.exp(-w * dt)
    phi = np.array([[e * (1.0 + w * dt), e * dt], [-e * w * w * dt, e * (1.0 - w * dt)]])
    eye = np.eye(2)
    a_inv_b = np.array([-1.0, 0.0])            # A^-1 B
    a_inv2_b = np.array([2.0 / w, -1.0])       # A^-2 B
    gamma0 = (phi - eye) @ a_inv_b             # integral of e^(A s) B over one period
    # Gamma1 = (1/dt) * integral_0^dt e^(A (dt - tau)) B tau dtau
    gamma1 = gamma0 - phi @ a_inv_b + (phi - eye) @ a_inv2_b / dt
    return np.concatenate([phi.ravel(), gamma0, gamma1])


@njit(cache=True)
def svf_reset(state, i, value):
    state[i] = value
    state[i + 1] = 0.0
    state[i + 2] = value


@njit(cache=True)
def svf_update(state, i, coef, j, value):
    """Advance the filter held in state[i:i+3] (coefficients coef[j:j+8]) to this sample and
    return the derivative estimate; it lags the true derivative by about 2/wf."""
    x1, x2, prev = state[i], state[i + 1], state[i + 2]
    du = value - prev
    state[i] = coef[j] * x1 + coef[j + 1] * x2 + coef[j + 4] * prev + coef[j + 6] * du
    state[i + 1] = coef[j + 2] * x1 + coef[j + 3] * x2 + coef[j + 5] * prev + coef[j + 7] * du
    state[i + 2] = value
    return state[i + 1]
