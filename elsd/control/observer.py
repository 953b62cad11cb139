"""Extended-state observer (ESO) on the loading model, for what the feed-forward leaves.

Model (docs/model.md, "Disturbance observer"): x = (T, T', d) with

    T'' = K1 v - K2 T' - K3 T + d,   d' = 0,

v the part of the applied command the observer is told about (the command minus the motion
feed-forward, so d is what the feed-forward leaves: friction -K6 T_f, the feed-forward's
prediction error, unmodelled terms, parameter mismatch). v is piecewise constant (the drive holds
it over a period), so the discrete model x[k+1] = Phi x[k] + G v[k] is exact; the observer is in
filter form (predict with the command that was actually applied over the last period, which the
one-period transport delay makes the command computed two periods ago, then correct with the
torque sampled now):

    x- = Phi x + G v_applied,   x = x- + M (T_k - x-_1)

with M placing the error dynamics e[k+1] = (I - M C) Phi e[k] at a triple pole
z = exp(-w_o dt): a constant d is estimated with the time constant 1/w_o (triple).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

N_ESO_COEF = 15          # Phi (3x3, row-major), G (3), M (3)
DEFAULT_BANDWIDTH_HZ = 50.0


def _expm(a: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring of a Taylor series (small matrices, off line)."""
    norm = np.max(np.sum(np.abs(a), axis=1))
    squarings = max(0, int(math.ceil(math.log2(norm))) + 1) if norm > 0.5 else 0
    a = a / 2.0**squarings
    out = np.eye(a.shape[0])
    term = np.eye(a.shape[0])
    for n in range(1, 30):
        term = term @ a / n
        out = out + term
    for _ in range(squarings):
        out = out @ out
    return out


def eso_matrices(loading_model, bandwidth_hz: float, dt: float):
    """(Phi, G, M) of the discrete observer; eig((I - M C) Phi) = exp(-2 pi f_o dt), triple."""
    K1, K2, K3 = loading_model[:3]
    a = np.array([[0.0, 1.0, 0.0], [-K3, -K2, 1.0], [0.0, 0.0, 0.0]])
    b = np.array([0.0, K1, 0.0])
    aug = np.zeros((4, 4))
    aug[:3, :3], aug[:3, 3] = a * dt, b * dt
    e = _expm(aug)
    phi, g = e[:3, :3], e[:3, 3]
    c = np.array([1.0, 0.0, 0.0])
    z = math.exp(-2.0 * math.pi * bandwidth_hz * dt)
    # Ackermann: L = p(Phi) O^-1 e3 places eig(Phi - L C) at the roots of p(z) = (z - z0)^3;
    # with L = Phi M, (I - M C) Phi has the same eigenvalues as Phi - L C.
    eye = np.eye(3)
    p_phi = (phi - z * eye) @ (phi - z * eye) @ (phi - z * eye)
    obs = np.vstack([c, c @ phi, c @ phi @ phi])
    gain_l = p_phi @ np.linalg.solve(obs, np.array([0.0, 0.0, 1.0]))
    m = np.linalg.solve(phi, gain_l)
    return phi, g, m


def eso_coefficients(loading_model, bandwidth_hz: float, dt: float) -> np.ndarray:
    phi, g, m = eso_matrices(loading_model, bandwidth_hz, dt)
    return np.concatenate([phi.ravel(), g, m])


@njit(cache=True)
def eso_reset(state, i, torque):
    state[i] = torque
    state[i + 1] = 0.0
    state[i + 2] = 0.0


@njit(cache=True)
def eso_update(state, i, coef, j, torque, v_applied):
    """Advance the estimate (T, T', d) in state[i:i+3] over the last period with the command
    applied over it, correct with the torque sampled now; return the disturbance estimate d."""
    x0, x1, x2 = state[i], state[i + 1], state[i + 2]
    p0 = coef[j] * x0 + coef[j + 1] * x1 + coef[j + 2] * x2 + coef[j + 9] * v_applied
    p1 = coef[j + 3] * x0 + coef[j + 4] * x1 + coef[j + 5] * x2 + coef[j + 10] * v_applied
    p2 = coef[j + 6] * x0 + coef[j + 7] * x1 + coef[j + 8] * x2 + coef[j + 11] * v_applied
    r = torque - p0
    state[i] = p0 + coef[j + 12] * r
    state[i + 1] = p1 + coef[j + 13] * r
    state[i + 2] = p2 + coef[j + 14] * r
    return state[i + 2]
