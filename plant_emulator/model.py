"""ELS plant physics: loading motor, reducer, torsion-shaft torque sensor, tested actuator with
its position PID, LuGre friction on the loading-motor shaft. Pure numerics, SI units, no I/O.

Sign convention (docs/model.md): the shaft torque T = K_s (theta_m / N - theta_a) is what the
torque sensor measures. By Newton's third law the actuator receives +T and the reducer output
-T, i.e. -T/N on the motor shaft:

    J_d w_m' = T_m - B_d w_m - T_f(w_m, z) + (T_dist - T) / N
    J_a w_a' = K_a U_a - B_a w_a + T

T_m is the loading motor's torque. The DBC drive is commanded the armature voltage: T_m = K_d U_d,
|U_d| <= min(U_d_max, T_m_max / K_d) under LIMITS (the drive's current limit, the motor's peak).
A torque drive (flag TORQUE_INPUT, a CiA 402 drive in cyclic synchronous torque mode) is
commanded T_cmd, which its current loop follows as a first-order lag of bandwidth f_bw:
T_m' = 2 pi f_bw (k_T T_cmd - T_m), T_m the state X_T_M, k_T the drive's torque gain (1 but in
the plant corners; docs/model.md, "Torque input").

U_a comes from the actuator's own position PID on theta_a with the commanded angle and speed
(a servo drive in cyclic-synchronous-position mode with velocity offset), conditional-integration
anti-windup. The kernels are numba-compiled so the same code runs in
the real-time emulator and, batched, in the tuner's fast simulation engine.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

# the plant switches (LIMITS, FRICTION: one bit mask) are defined with the scenarios that set them
from elsd.scenario import ALL_EFFECTS, FRICTION, LIMITS, TORQUE_INPUT
from plant_emulator.params import (
    P_B_A, P_B_D, P_BW_I, P_F_C, P_F_S, P_J_A, P_J_D, P_K_A, P_K_D, P_K_S, P_KD_A, P_KI_A, P_KP_A,
    P_N, P_SIGMA0, P_SIGMA1, P_SIGMA2, P_T_M_MAX, P_TORQUE_GAIN, P_U_A_MAX, P_U_D_MAX, P_V_S, PlantParams,
)

# State vector layout. X_T_M: the motor torque; the current loop's state with TORQUE_INPUT,
# else K_d U_d of the voltage applied (set each period, for Plant.motor_torque).
X_THETA_M, X_OMEGA_M, X_THETA_A, X_OMEGA_A, X_Z, X_INT_A, X_T_M = range(7)
N_STATE = 7


@njit(cache=True)
def lugre_stribeck(v, p):
    """g(v) of eq. 3.26 (bristle deflection at steady sliding, rad)."""
    r = v / p[P_V_S]
    return (p[P_F_C] + (p[P_F_S] - p[P_F_C]) * math.exp(-r * r)) / p[P_SIGMA0]


@njit(cache=True)
def lugre_update(z, v, h, p):
    """Advance the bristle state over h at constant velocity v; return (z_new, friction torque).

    dz/dt = v - |v| z / g(v) is linear in z for fixed v, so the exact solution is
    z(h) = z_ss + (z - z_ss) exp(-|v| h / g), z_ss = g sgn(v). Explicit Euler would need
    h << g/|v| (microseconds at speed); this update is exact and keeps |z| <= max(|z0|, g).
    expm1 keeps it accurate as v -> 0, where it tends to z + v h (the stuck bristle spring).
    The sigma1 term uses the mean rate (z_new - z)/h over the step, so the friction impulse
    over the step is consistent with the bristle motion.
    """
    if v == 0.0:
        z_new = z
    else:
        g = lugre_stribeck(v, p)
        em1 = math.expm1(-abs(v) * h / g)
        z_new = z * (1.0 + em1) - math.copysign(g, v) * em1
    zdot = (z_new - z) / h
    return z_new, p[P_SIGMA0] * z_new + p[P_SIGMA1] * zdot + p[P_SIGMA2] * v


@njit(cache=True)
def _derivatives(th_m, w_m, th_a, w_a, i_a, drive, theta_ref, omega_ref, t_f, t_dist, p, flags):
    """The mechanical states' derivatives; drive: U_d (V), or with TORQUE_INPUT the motor torque
    T_m (N*m) at the stage."""
    t_m = drive if flags & TORQUE_INPUT else p[P_K_D] * drive
    torque = p[P_K_S] * (th_m / p[P_N] - th_a)
    err = theta_ref - th_a
    u_a = p[P_KP_A] * err + p[P_KI_A] * i_a + p[P_KD_A] * (omega_ref - w_a)
    di = err
    if flags & LIMITS:
        u_max = p[P_U_A_MAX]
        if u_a > u_max or u_a < -u_max:
            u_a = max(-u_max, min(u_max, u_a))
            if err * u_a > 0.0:       # integrating would drive deeper into saturation
                di = 0.0
    dw_m = (t_m - p[P_B_D] * w_m - t_f + (t_dist - torque) / p[P_N]) / p[P_J_D]
    dw_a = (p[P_K_A] * u_a - p[P_B_A] * w_a + torque) / p[P_J_A]
    return w_m, dw_m, w_a, dw_a, di


@njit(cache=True)
def advance(x, p, u, theta_ref, omega_ref, t_dist, h, n_sub, flags):
    """Advance state x in place by n_sub substeps of h with the inputs held (ZOH); u is the
    loading command, U_d (V), or T_cmd (N*m) with TORQUE_INPUT, clamped to its limit under LIMITS
    (PlantParams.command_limit: |T_cmd| <= T_m_max, |U_d| <= min(U_d_max, T_m_max / K_d)).

    Per substep: exact LuGre update at the substep's starting motor speed, then classical RK4
    on the mechanical states with that friction torque held. The current loop's lag is linear
    with T_cmd held, so T_m is evaluated exactly at the RK4 stage times (no step-size limit
    however high f_bw is). Returns the shaft torque at the end.
    """
    torque_input = flags & TORQUE_INPUT
    if flags & LIMITS:
        # both drives' current limit: the motor's peak torque T_m_max; the DBC drive's as a
        # voltage, min(U_d_max, T_m_max / K_d) (PlantParams.command_limit, of this plant's K_d)
        u_max = p[P_T_M_MAX] if torque_input else min(p[P_U_D_MAX], p[P_T_M_MAX] / p[P_K_D])
        u = max(-u_max, min(u_max, u))
    if torque_input:
        u *= p[P_TORQUE_GAIN]       # the torque the current loop makes of the target
        decay_half = math.exp(-math.pi * p[P_BW_I] * h)        # exp(-2 pi f_bw h / 2)
        decay = decay_half * decay_half
    else:
        x[X_T_M] = p[P_K_D] * u
    for _ in range(n_sub):
        t_f = 0.0
        if flags & FRICTION:
            x[X_Z], t_f = lugre_update(x[X_Z], x[X_OMEGA_M], h, p)
        a0, a1, a2, a3, a5 = x[X_THETA_M], x[X_OMEGA_M], x[X_THETA_A], x[X_OMEGA_A], x[X_INT_A]
        d0, dh, d1 = u, u, u         # the drive's input at the RK4 stages: U_d, or T_m
        if torque_input:
            d0 = x[X_T_M]
            dh = u + (d0 - u) * decay_half
            d1 = u + (d0 - u) * decay
            x[X_T_M] = d1
        k1 = _derivatives(a0, a1, a2, a3, a5, d0, theta_ref, omega_ref, t_f, t_dist, p, flags)
        hh = 0.5 * h
        k2 = _derivatives(a0 + hh * k1[0], a1 + hh * k1[1], a2 + hh * k1[2], a3 + hh * k1[3],
                          a5 + hh * k1[4], dh, theta_ref, omega_ref, t_f, t_dist, p, flags)
        k3 = _derivatives(a0 + hh * k2[0], a1 + hh * k2[1], a2 + hh * k2[2], a3 + hh * k2[3],
                          a5 + hh * k2[4], dh, theta_ref, omega_ref, t_f, t_dist, p, flags)
        k4 = _derivatives(a0 + h * k3[0], a1 + h * k3[1], a2 + h * k3[2], a3 + h * k3[3],
                          a5 + h * k3[4], d1, theta_ref, omega_ref, t_f, t_dist, p, flags)
        s = h / 6.0
        x[X_THETA_M] = a0 + s * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0])
        x[X_OMEGA_M] = a1 + s * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1])
        x[X_THETA_A] = a2 + s * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2])
        x[X_OMEGA_A] = a3 + s * (k1[3] + 2.0 * k2[3] + 2.0 * k3[3] + k4[3])
        x[X_INT_A] = a5 + s * (k1[4] + 2.0 * k2[4] + 2.0 * k3[4] + k4[4])
    return shaft_torque(x, p)


@njit(cache=True)
def shaft_torque(x, p):
    return p[P_K_S] * (x[X_THETA_M] / p[P_N] - x[X_THETA_A])


class Plant:
    """Stateful wrapper for the emulator and the reference simulation (one period per call)."""

    def __init__(self, params: PlantParams, substep_s: float = 1e-4, flags: int = ALL_EFFECTS):
        self.params = params
        self.p = params.vector()
        self.substep_s = substep_s
        self.flags = flags
        self.x = np.zeros(N_STATE)

    def advance(self, u: float, theta_ref: float, omega_ref: float, t_dist: float,
                dt: float) -> float:
        """One period with the loading command u held: U_d (V), or T_cmd (N*m) with TORQUE_INPUT."""
        n_sub = max(1, round(dt / self.substep_s))
        return advance(self.x, self.p, u, theta_ref, omega_ref, t_dist, dt / n_sub, n_sub,
                       self.flags)

    @property
    def torque(self) -> float:
        return shaft_torque(self.x, self.p)

    @property
    def motor_torque(self) -> float:
        """The loading motor's torque (N*m): the current loop's T_m with TORQUE_INPUT, else K_d
        times the voltage applied over the last period (0 before the first)."""
        return float(self.x[X_T_M])
