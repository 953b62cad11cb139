"""Parallel-form PID on the torque error (thesis eq. 4.35) with a filtered derivative, output
saturation and conditional-integration anti-windup, discrete at the control period.

The derivative of the error is T_ref' (exact, from the reference generator) minus the filtered
estimate of T' from the same state-variable filter the STSMC uses (pid_step), or with
`filter: kalman | none` the estimates of controller_step's filter (pid_law).

Bumpless retune (a gain reload between two steps), u = Kp e + I + Kd (T_ref' - T'_est): the
integrator I is shifted by (Kp - Kp') e + (Kd - Kd') e' at the last sample, so the new law
evaluated on the last sample gives the command the old one gave: u is continuous, and from there
on it moves only with the error and the new Ki. With Ki' = 0 the shifted I stays as a constant
offset.

Reference feed-forward (law options `reference_feedforward`, weight w, and `feedforward_lead_s`,
lead tau; docs/measurements/issue19-pid.md): u += w (T_ref'' + K2 T_ref' + K3 T_ref)(t + tau) / K1,
the nominal loading model's inverse on the reference advanced by tau (Taylor to T_ref''), so that
the nominal loop tracks without the error the feedback would need; it acts from the reference
only, so the loop's gain and margin are the feedback's. w = 0 (the default): the law of today,
bit for bit (the branch is not taken). A reload that changes w or tau is not bumpless in the
feed-forward (the integrator shift covers Kp and Kd).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from elsd.control.differentiator import (
    N_COEF as SVF_N_COEF, N_STATE as SVF_N_STATE, svf_coefficients, svf_reset, svf_update,
)
from elsd.control.spec import ControllerSpec, GainSpec, LawOption

C_KP, C_KI, C_KD, C_UMAX, C_DT, C_SVF = range(6)
# the reference feed-forward's coefficients on T_ref'', T_ref', T_ref (all 0: none, today's law)
C_FF2 = C_SVF + SVF_N_COEF
C_FF1, C_FF0 = C_FF2 + 1, C_FF2 + 2
N_COEF = C_FF0 + 1
S_DIFF, S_INT, S_INIT = 0, SVF_N_STATE, SVF_N_STATE + 1
N_STATE = SVF_N_STATE + 2
# The differentiator holds (x1, x2 = dT/dt estimate, previous input) from S_DIFF on; x2 is the
# estimate the last step used.
S_DIFF_RATE = S_DIFF + 1


@njit(cache=True)
def pid_svf(state, coef, torque):
    """The law's own SVF differentiator on the measured torque: T' estimate at this sample."""
    if state[S_INIT] == 0.0:
        svf_reset(state, S_DIFF, torque)
        state[S_INIT] = 1.0
    return svf_update(state, S_DIFF, coef, C_SVF, torque)


@njit(cache=True)
def pid_step(state, coef, torque, t_ref, dt_ref, ddt_ref):
    """The law on the measured torque and its SVF derivative (filter: svf)."""
    return pid_law(state, coef, torque, pid_svf(state, coef, torque), t_ref, dt_ref, ddt_ref)


@njit(cache=True)
def pid_law(state, coef, torque, d_torque, t_ref, dt_ref, ddt_ref):
    """The law on a torque estimate and its rate (controller_step's chosen filter)."""
    e = t_ref - torque
    u_max = coef[C_UMAX]
    u = coef[C_KP] * e + state[S_INT] + coef[C_KD] * (dt_ref - d_torque)
    if coef[C_FF0] != 0.0:
        u += coef[C_FF2] * ddt_ref + coef[C_FF1] * dt_ref + coef[C_FF0] * t_ref
    if u > u_max:
        u = u_max
        if e < 0.0:
            state[S_INT] += coef[C_KI] * e * coef[C_DT]
    elif u < -u_max:
        u = -u_max
        if e > 0.0:
            state[S_INT] += coef[C_KI] * e * coef[C_DT]
    else:
        state[S_INT] += coef[C_KI] * e * coef[C_DT]
    return u


def pid_coefficients(Kp, Ki, Kd, u_max, dt, diff_bandwidth_hz, loading_model=None,
                     reference_feedforward=0.0, feedforward_lead_s=0.0):
    """reference_feedforward: w, the weight of the nominal model's inverse on the reference (0:
    none, the law of today bit for bit); feedforward_lead_s: tau, how far ahead of the sample the
    feed-forward evaluates the reference (module docstring)."""
    for name, value, high in ((REFERENCE_FEEDFORWARD, reference_feedforward, FEEDFORWARD_MAX),
                              (FEEDFORWARD_LEAD, feedforward_lead_s, FEEDFORWARD_LEAD_MAX)):
        if not (math.isfinite(value) and 0.0 <= value <= high):
            raise ValueError(f"{name} must be a number in [0, {high:g}], got {value!r}")
    ff = [0.0, 0.0, 0.0]
    if reference_feedforward > 0.0:
        if loading_model is None:
            raise ValueError("the reference feed-forward needs the loading model (K1, K2, K3)")
        K1, K2, K3 = (float(k) for k in loading_model[:3])
        w, tau = reference_feedforward, feedforward_lead_s
        ff = [w * (1.0 + K2 * tau + 0.5 * K3 * tau * tau) / K1, w * (K2 + K3 * tau) / K1, w * K3 / K1]
    return np.array([Kp, Ki, Kd, u_max, dt, *svf_coefficients(diff_bandwidth_hz, dt), *ff],
                    dtype=np.float64)


def pid_retune(state, old_coef, new_coef, error, dt_ref):
    """Shift the integrator so that the new gains give the last command (module docstring)."""
    error_rate = dt_ref - state[S_DIFF_RATE]
    state[S_INT] += ((old_coef[C_KP] - new_coef[C_KP]) * error
                     + (old_coef[C_KD] - new_coef[C_KD]) * error_rate)


def _pack(gains, loading_model, u_max, dt, diff_bandwidth_hz, reference_feedforward=0.0,
          feedforward_lead_s=0.0):
    return pid_coefficients(*gains, u_max, dt, diff_bandwidth_hz, loading_model,
                            reference_feedforward, feedforward_lead_s)


REFERENCE_FEEDFORWARD = "reference_feedforward"
FEEDFORWARD_LEAD = "feedforward_lead_s"
FEEDFORWARD_MAX = 2.0
FEEDFORWARD_LEAD_MAX = 0.01


# Gains: the tuning box and the thesis' are Table 4.4's; admissible starts at 0 so that a
# hand-written P, PI or PD controller loads, and reaches far enough for Ziegler-Nichols results
# (the thesis' ZN Kp = 35.1 V/(N*m) is outside Table 4.4). For a torque drive the gains are
# motor N*m per shaft N*m of error (spec.py): "N*m/(N*m)" rather than "1", since the two torques
# are on either side of the reducer.
SPEC = ControllerSpec(
    name="pid", kind=1,
    gains=(
        GainSpec("Kp", "V/(N*m)", (1e-4, 25.0), (1e-4, 25.0), (0.0, 1e3), "N*m/(N*m)"),
        GainSpec("Ki", "V/(N*m*s)", (1e-4, 15.0), (1e-4, 15.0), (0.0, 1e4), "N*m/(N*m*s)"),
        GainSpec("Kd", "V*s/(N*m)", (1e-4, 10.0), (1e-4, 10.0), (0.0, 100.0), "N*m*s/(N*m)"),
    ),
    n_coef=N_COEF, n_state=N_STATE, step=pid_step, pack=_pack, default_gain_file="pid_gwo",
    retune=pid_retune,
    law_options=(LawOption(REFERENCE_FEEDFORWARD, "1", (0.0, FEEDFORWARD_MAX)),
                 LawOption(FEEDFORWARD_LEAD, "s", (0.0, FEEDFORWARD_LEAD_MAX))),
)
