"""Super-twisting sliding-mode controller for the loading torque (thesis ch. 4.3, signs fixed).

With e = T_ref - T and the loading model of eq. 3.21,
    T'' = K1 U - K2 T' - K3 T - Gamma - Psi,   Gamma = K4 theta_a'' + K5 theta_a',  Psi = K6 T_f,
the sliding variable s = e' + q e has
    s' = T_ref'' - K1 U + K2 T' + K3 T + q e' + Gamma + Psi.
U_equ = (T_ref'' + K2 T' + K3 T + q e') / K1 cancels the known part, leaving
    s' = Gamma + Psi - K1 U_co,
so the switching part must carry the sign of s:
    U_co = + Y1 |s|^(1/2) sgn(s) + Y2 * integral(sgn(s)).
The thesis (4.24-4.33) writes q(T_ref' - x2') for q e' and U_co with a minus sign; with its own
U_equ that gives s' = +K1 v + ..., i.e. s s' > 0 (divergence). docs/model.md has the derivation.

Discrete time at the control period dt, command held between samples; the super-twisting
integral is forward Euler and clamped to the command limit (anti-windup); T' comes from the
state-variable-filter differentiator (stsmc_step) or, with `filter: kalman | none` in the gain file,
from controller_step's filter (stsmc_law takes T and T' estimates); the reference derivatives come
from the reference generator.

Bumpless retune: none. The super-twisting integral and the differentiator state are kept as they
are: the integral is the controller's estimate of the lumped disturbance, and shifting it to hide
a step would corrupt that estimate; the switching term is discontinuous by design anyway. So u
may step once by the change of U_equ (through q) and of Y1 |s|^(1/2) at the current s; no state
is reset, nothing re-converges from zero.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from elsd.control.differentiator import (
    N_COEF as SVF_N_COEF, N_STATE as SVF_N_STATE, svf_coefficients, svf_reset, svf_update,
)
from elsd.control.spec import ControllerSpec, GainSpec, LawOption

# coefficient vector: the gains and model, the SVF's block, then the boundary layer phi and
# 1 / sqrt(phi) (both 0: none, the law of the thesis)
C_Q, C_Y1, C_Y2, C_K1, C_K2, C_K3, C_UMAX, C_DT, C_SVF = range(9)
C_PHI = C_SVF + SVF_N_COEF
C_RPHI = C_PHI + 1
N_COEF = C_RPHI + 1
# state vector: differentiator, super-twisting integral, initialized flag
S_DIFF, S_INT, S_INIT = 0, SVF_N_STATE, SVF_N_STATE + 1
N_STATE = SVF_N_STATE + 2


@njit(cache=True)
def stsmc_svf(state, coef, torque):
    """The law's own SVF differentiator on the measured torque: T' estimate at this sample."""
    if state[S_INIT] == 0.0:
        svf_reset(state, S_DIFF, torque)
        state[S_INIT] = 1.0
    return svf_update(state, S_DIFF, coef, C_SVF, torque)


@njit(cache=True)
def stsmc_step(state, coef, torque, t_ref, dt_ref, ddt_ref):
    """The law on the measured torque and its SVF derivative (filter: svf)."""
    return stsmc_law(state, coef, torque, stsmc_svf(state, coef, torque), t_ref, dt_ref, ddt_ref)


@njit(cache=True)
def stsmc_law(state, coef, torque, d_torque, t_ref, dt_ref, ddt_ref):
    """The law on a torque estimate and its rate (controller_step's chosen filter)."""
    q = coef[C_Q]
    e = t_ref - torque
    de = dt_ref - d_torque
    s = de + q * e
    sgn = 1.0 if s > 0.0 else (-1.0 if s < 0.0 else 0.0)
    u_equ = (ddt_ref + coef[C_K2] * d_torque + coef[C_K3] * torque + q * de) / coef[C_K1]
    u_max = coef[C_UMAX]
    if abs(s) < coef[C_PHI]:
        # inside the boundary layer (phi > 0 only): the switching part's secant through
        # (+-phi, +-Y1 sqrt(phi)) and sgn(s) -> s / phi, continuous at |s| = phi, its local gain
        # finite (Y1 / sqrt(phi), Y2 / phi): docs/measurements/issue19-margin.md
        switching = coef[C_Y1] * s * coef[C_RPHI]
        sgn = s / coef[C_PHI]
    else:
        switching = coef[C_Y1] * math.sqrt(abs(s)) * sgn
    u = u_equ + switching + state[S_INT]
    integral = state[S_INT] + coef[C_Y2] * sgn * coef[C_DT]
    state[S_INT] = max(-u_max, min(u_max, integral))
    return max(-u_max, min(u_max, u))


def stsmc_coefficients(q, Y1, Y2, loading_model, u_max, dt, diff_bandwidth_hz, boundary_layer=0.0):
    """boundary_layer: phi [N*m/s of s], 0 for none (the thesis' law, bit for bit)."""
    K1, K2, K3 = loading_model[:3]
    if not (math.isfinite(boundary_layer) and boundary_layer >= 0.0):
        raise ValueError(f"boundary_layer must be a finite number >= 0 N*m/s, got {boundary_layer!r}")
    rphi = 1.0 / math.sqrt(boundary_layer) if boundary_layer > 0.0 else 0.0
    return np.array([q, Y1, Y2, K1, K2, K3, u_max, dt,
                     *svf_coefficients(diff_bandwidth_hz, dt), boundary_layer, rphi], dtype=np.float64)


def _pack(gains, loading_model, u_max, dt, diff_bandwidth_hz, boundary_layer_nm_s=0.0):
    return stsmc_coefficients(*gains, loading_model, u_max, dt, diff_bandwidth_hz, boundary_layer_nm_s)


# The gain file's field of the boundary layer phi (N*m/s, the unit of s)
BOUNDARY_LAYER = "boundary_layer_nm_s"
BOUNDARY_LAYER_MAX = 1e6

# Gains: the project's tuning box is Table 4.4's except q: q <= 10 1/s caps the error dynamics
# on the surface (de/dt = -q e) and the optimum lies on that bound (IAE 1.8 on rated-sine-1hz);
# up to 1000 1/s GWO finds q = 360-500 1/s and IAE 1.1-1.3 (docs/model.md, "Tuning").
# q, Y1, Y2 must stay positive (q > 0 makes e decay on s = 0, Y1, Y2 > 0 make s converge), so
# admissible keeps Table 4.4's lower bound and allows 10x its upper bound, except q: up to the
# project's bound, since the loader must accept what the tuner writes. Y1, Y2 are in command units
# (V, or N*m of motor torque for a torque drive, spec.py); q is the surface's, either drive.
SPEC = ControllerSpec(
    name="stsmc", kind=0,
    gains=(
        GainSpec("q", "1/s", (1e-4, 1000.0), (1e-4, 10.0), (1e-4, 1000.0)),
        GainSpec("Y1", "V/(N*m/s)^0.5", (1e-4, 15.0), (1e-4, 15.0), (1e-4, 150.0), "N*m/(N*m/s)^0.5"),
        GainSpec("Y2", "V/s", (1e-4, 30.0), (1e-4, 30.0), (1e-4, 300.0), "N*m/s"),
    ),
    n_coef=N_COEF, n_state=N_STATE, step=stsmc_step, pack=_pack, default_gain_file="stsmc_gwo",
    # the boundary layer: 0 (absent) the thesis' law; at most 1e6 N*m/s (an error rate of
    # 1e6 N*m/s is 10^4 rated torques a second: beyond, the law is linear everywhere it runs)
    law_options=(LawOption(BOUNDARY_LAYER, "N*m/s", (0.0, BOUNDARY_LAYER_MAX)),),
)
