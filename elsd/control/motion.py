"""Motion compensation (structure invariance): the feed-forward of the actuator's motion.

In the loading model T'' = K1 U - K2 T' - K3 T - Gamma - K6 T_f the actuator's motion enters as
Gamma = K4 theta_a'' + K5 theta_a' (docs/model.md, "Motion compensation"), so the command
    U_Gamma = Gamma / K1 = (N J_d theta_a'' + N B_d theta_a') / K_d
cancels it: the loading motor then turns with N theta_a' and the shaft is not twisted by the
actuator's motion. The command computed at t_k acts over [t_{k+1}, t_{k+2}) (one period of
transport delay, elsd/sim/engine.py), so U_Gamma must be the motion over that interval. Held
constant over it, the value that cancels Gamma's impulse exactly is

    U_Gamma,k = (K4 (w_a(t_{k+2}) - w_a(t_{k+1})) + K5 (theta_a(t_{k+2}) - theta_a(t_{k+1}))) / (K1 dt)

and the sources below differ in how they predict the actuator's motion over that interval:

- MOTION_REFERENCE: the profile's references theta_ref, w_ref at k+1 and k+2, as if the actuator
  followed them exactly;
- MOTION_ENCODER: the encoder's w_a at t_k (ACT_FB) and its acceleration through the project's
  state-variable-filter differentiator, extrapolated to the interval;
- MOTION_MODEL: the encoder's theta_a, w_a at t_k as the initial state of a model of the
  actuator's position loop, run over [t_k, t_{k+2}) with the references the actuator is sent
  (held per period, as it holds them) and the measured shaft torque on it.

The comparison is `python tests/bench/bench_compensation.py`; `compensation: motion` in a gain file is
the best of them (MOTION_DEFAULT).
"""
from __future__ import annotations

import numpy as np
from numba import njit

MOTION_NONE, MOTION_REFERENCE, MOTION_ENCODER, MOTION_MODEL = 0, 1, 2, 3
MOTION_SOURCES = {"reference": MOTION_REFERENCE, "encoder": MOTION_ENCODER, "model": MOTION_MODEL}
MOTION_DEFAULT = MOTION_MODEL        # by measurement: docs/model.md, "Motion compensation"

# actuator-model coefficients (a block of the controller's coefficient vector)
A_JA, A_BA, A_KA, A_KP, A_KI, A_KD, A_UMAX, A_NSUB = range(8)
N_ACTUATOR_COEF = 8
MODEL_SUBSTEPS = 5                   # RK4 substeps per period: the loop's fast pole is 2,000 1/s


def actuator_model(params) -> np.ndarray:
    """The tested actuator and its position loop as the motion model uses them (docs/model.md §4)."""
    return np.array([params.J_a, params.B_a, params.K_a, params.Kp, params.Ki, params.Kd,
                     params.U_a_max, MODEL_SUBSTEPS], dtype=np.float64)


@njit(cache=True)
def _actuator_derivatives(th, w, i, theta_ref, omega_ref, torque, a, j):
    err = theta_ref - th
    u = a[j + A_KP] * err + a[j + A_KI] * i + a[j + A_KD] * (omega_ref - w)
    di = err
    u_max = a[j + A_UMAX]
    if u > u_max or u < -u_max:
        u = max(-u_max, min(u_max, u))
        if err * u > 0.0:
            di = 0.0
    return w, (a[j + A_KA] * u - a[j + A_BA] * w + torque) / a[j + A_JA], di


@njit(cache=True)
def actuator_predict(th, w, i, theta_ref, omega_ref, torque, d_torque, t0, dt, a, j):
    """Advance the actuator model over [t0, t0 + dt) with the references held and the shaft torque
    torque + d_torque * t (t from the prediction's start, t0 into it at the start of this
    period); returns (theta_a, w_a, integrator) at its end."""
    n = int(a[j + A_NSUB])
    h = dt / n
    for s in range(n):
        t = t0 + s * h
        k1 = _actuator_derivatives(th, w, i, theta_ref, omega_ref, torque + d_torque * t, a, j)
        tm = torque + d_torque * (t + 0.5 * h)
        k2 = _actuator_derivatives(th + 0.5 * h * k1[0], w + 0.5 * h * k1[1], i + 0.5 * h * k1[2],
                                   theta_ref, omega_ref, tm, a, j)
        k3 = _actuator_derivatives(th + 0.5 * h * k2[0], w + 0.5 * h * k2[1], i + 0.5 * h * k2[2],
                                   theta_ref, omega_ref, tm, a, j)
        k4 = _actuator_derivatives(th + h * k3[0], w + h * k3[1], i + h * k3[2],
                                   theta_ref, omega_ref, torque + d_torque * (t + h), a, j)
        th += h / 6.0 * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0])
        w += h / 6.0 * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1])
        i += h / 6.0 * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2])
    return th, w, i
