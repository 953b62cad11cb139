"""Controllers: pure discrete-time laws with explicit state, one implementation each.

`Controller` is the object the daemon calls every period and the reference simulation calls in
its loop; the batch engine calls the same numba kernels through `controller_step`.

Each law (STSMC, PID) may be extended by two switches (`ControlOptions`, from the gain file):
`compensation: motion` adds the feed-forward of the actuator's motion (elsd/control/motion.py),
`observer: eso` subtracts the extended-state observer's estimate of what is left
(elsd/control/observer.py). Both off, the command is the law's, bit for bit. A third,
`filter: svf | kalman | none`, chooses the torque and rate estimates both laws take: the law's
own SVF differentiator on the measured torque (svf, the default: the law of today, bit for bit),
the steady-state Kalman filter on the loading model (elsd/control/kalman.py), or the raw torque
with its backward difference (none).

The laws are registered in `CONTROLLERS` (name -> `ControllerSpec`, elsd/control/spec.py): the
one place that lists them. A new law is a module with its kernel and SPEC, added to CONTROLLERS
and to controller_step's dispatch below.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit

from elsd.control.differentiator import (
    N_COEF as SVF_N_COEF, N_STATE as SVF_N_STATE, svf_coefficients, svf_reset, svf_update,
)
from elsd.control.motion import (
    A_BA, A_KA, A_KD, A_KI, A_KP, MOTION_DEFAULT, MOTION_ENCODER, MOTION_MODEL, MOTION_NONE,
    MOTION_REFERENCE, MOTION_SOURCES, N_ACTUATOR_COEF, actuator_model, actuator_predict,
)
from elsd.control.observer import (
    DEFAULT_BANDWIDTH_HZ as DEFAULT_OBSERVER_BANDWIDTH_HZ, N_ESO_COEF, eso_coefficients, eso_reset,
    eso_update,
)
from elsd.control import pid, stsmc
from elsd.control.kalman import (
    N_KALMAN_COEF, N_KALMAN_STATE, KalmanNoise, kalman_coefficients, kalman_reset, kalman_update,
)
from elsd.control.pid import pid_law, pid_svf
from elsd.control.spec import ControllerSpec, GainSpec
from elsd.control.stsmc import stsmc_law, stsmc_svf
from plant_emulator.params import ARMATURE_VOLTAGE

# The registry: every control law, by name (controller.type, a gain file's `controller`).
CONTROLLERS: dict[str, ControllerSpec] = {spec.name: spec for spec in (stsmc.SPEC, pid.SPEC)}
# controller_step's dispatch codes (plain ints: numba freezes them into the kernel)
KIND_STSMC, KIND_PID = stsmc.SPEC.kind, pid.SPEC.kind
if len({spec.kind for spec in CONTROLLERS.values()}) != len(CONTROLLERS):
    raise ImportError("two registered control laws share a kind")
COMPENSATIONS = ("none", "motion")
OBSERVERS = ("none", "eso")
# the torque and rate estimates the laws take (coef[C_FILTER] holds the index)
FILTERS = ("none", "svf", "kalman")
FILTER_NONE, FILTER_SVF, FILTER_KALMAN = range(3)
DEFAULT_DIFF_BANDWIDTH_HZ = 250.0      # by measurement: tests/bench/bench_differentiator.py, docs/model.md §8

# Coefficient vector: the law's block, then the extension's.
LAW_N_COEF = max(spec.n_coef for spec in CONTROLLERS.values())
(C_MOTION, C_OBSERVER, C_FF_ACC, C_FF_VEL, C_K1, C_DT, C_UMAX) = range(LAW_N_COEF, LAW_N_COEF + 7)
C_ACT = LAW_N_COEF + 7
C_WSVF = C_ACT + N_ACTUATOR_COEF
C_ESO = C_WSVF + SVF_N_COEF
C_ADAPT = C_ESO + N_ESO_COEF          # adaptation rate of kappa (0: off)
C_HPOLE = C_ADAPT + 1                  # the observer's pole exp(-w_o dt)
C_LEAD = C_HPOLE + 1                   # the drive's lag over the period, tau / dt (0: none, no lead)
C_FILTER = C_LEAD + 1                  # FILTER_* index: the estimates the law takes
C_KAL = C_FILTER + 1                   # the Kalman filter's Phi, G, M
C_PBETA = C_KAL + N_KALMAN_COEF        # kappa's regressor power filter: dt / FF_POWER_TIME_S
C_PFLOOR = C_PBETA + 1                 # the excitation floor P0 = FF_EXCITATION_RMS^2
N_COEF = C_PFLOOR + 1
# With both switches on, the feed-forward's gain (1 + kappa) is adapted from the observer's
# estimate (a gradient on the correlation of d_hat with the filtered feed-forward x, normalised by
# x's mean power P, docs/model.md section 13):
#     P <- P + beta (x^2 - P),   kappa <- clamp(kappa - mu d_hat x / (P + P0), KAPPA_MIN, KAPPA_MAX)
# mu: kappa's time constant 1 / (mu f_s) = FF_ADAPTATION_TIME_S while P >> P0; beta = dt / tau_P;
# P0 = FF_EXCITATION_RMS^2: without excitation (P << P0) the rate falls as P / P0 (frozen).
# Normalised by the instantaneous x^2 (until issue 19) the step was d_hat / x near x's zero
# crossings, and which samples fall there beats with the sine's phase against the sample grid:
# kappa swung between its clamps between the bandwidth grid's points. Rates by measurement
# (docs/model.md section 13); kappa kept to a plausible plant (feed-forward gain 0.5 .. 2).
FF_ADAPTATION_TIME_S = 0.5             # kappa's time constant on a sustained excitation
FF_POWER_TIME_S = 0.2                  # the regressor's mean power: low-pass time constant
FF_EXCITATION_RMS = 1e5                # N.m/s^2: below this regressor RMS kappa freezes
KAPPA_MIN, KAPPA_MAX = -0.5, 1.0
# State vector: the law's block (its differentiator's T' estimate at index 1 for both laws), then
# the observer's estimate (T, T', d), the observer inputs computed one and two periods ago, the
# actuator-integrator estimate, the encoder-speed differentiator, the extension's init flag.
LAW_N_STATE = max(spec.n_state for spec in CONTROLLERS.values())
S_LAW_DT = 1
S_ESO = LAW_N_STATE
S_V1, S_V2, S_ACT_I = S_ESO + 3, S_ESO + 4, S_ESO + 5
S_WSVF = S_ESO + 6
S_EXT_INIT = S_WSVF + SVF_N_STATE
# the feed-forward's gain correction kappa, the unscaled feed-forward computed one and two periods
# ago, the regressor's three filter stages
S_KAPPA, S_F1, S_F2, S_H = S_EXT_INIT + 1, S_EXT_INIT + 2, S_EXT_INIT + 3, S_EXT_INIT + 4
S_U_PREV = S_H + 3                     # the last command before the drive-lag lead
# the Kalman filter's (T, T', d, d'), the previous measured torque (filter none's backward
# difference), and what the law took at the last step against the measured torque and the
# law's SVF rate (t_est - T, rate_est - T'_svf; 0 with filter svf), for a bumpless retune
S_KAL = S_H + 4
S_T_PREV = S_KAL + N_KALMAN_STATE
S_OFF_T, S_OFF_R = S_T_PREV + 1, S_T_PREV + 2
S_PX = S_OFF_R + 1                     # the mean power of kappa's regressor x
N_STATE = S_PX + 1


@dataclass(frozen=True, repr=False)
class ControlOptions:
    """compensation: none | motion (the default motion source) | one of MOTION_SOURCES (for the
    comparison in tests/bench/bench_compensation.py). observer: none | eso, with its bandwidth.
    filter: svf | kalman | none (FILTERS), with the Kalman filter's noise parameters.
    law_options: ((name, value), ...) of the law's LawOptions (ControllerSpec.law_options, e.g.
    the STSMC's boundary_layer_nm_s) that differ from their defaults; () the law of today."""
    compensation: str = "none"
    observer: str = "none"
    observer_bandwidth_hz: float = DEFAULT_OBSERVER_BANDWIDTH_HZ
    filter: str = "svf"
    kalman: KalmanNoise = KalmanNoise()
    law_options: tuple[tuple[str, float], ...] = ()

    def __repr__(self) -> str:
        # the filter fields only when not the default: a campaign's digest (elsd/campaign/spec.py)
        # holds repr(options), and the campaigns started before the filter existed must resume
        text = (f"ControlOptions(compensation={self.compensation!r}, observer={self.observer!r}, "
                f"observer_bandwidth_hz={self.observer_bandwidth_hz!r}")
        if self.filter != "svf" or self.kalman != KalmanNoise():
            text += f", filter={self.filter!r}, kalman={self.kalman!r}"
        if self.law_options:
            text += f", law_options={self.law_options!r}"
        return text + ")"

    @property
    def motion(self) -> int:
        if self.compensation == "none":
            return MOTION_NONE
        if self.compensation == "motion":
            return MOTION_DEFAULT
        if self.compensation in MOTION_SOURCES:
            return MOTION_SOURCES[self.compensation]
        raise ValueError(f"compensation must be one of {', '.join(COMPENSATIONS + tuple(MOTION_SOURCES))}, "
                         f"got {self.compensation!r}")


@njit(cache=True)
def controller_step(kind, state, coef, torque, t_ref, dt_ref, ddt_ref,
                    theta_a, omega_a, theta_ref0, omega_ref0, theta_ref1, omega_ref1,
                    theta_ref2, omega_ref2):
    """One period: the command to apply over [t_{k+1}, t_{k+2}) from the samples at t_k.

    torque: measured at t_k; t_ref, dt_ref, ddt_ref: the torque reference and its derivatives at
    t_k; theta_a, omega_a: the encoder at t_k; theta_ref0..2, omega_ref0..2: the actuator's
    references acting over [t_k, t_{k+1}), [t_{k+1}, t_{k+2}) and from t_{k+2}."""
    # The estimates the law takes: the law's SVF runs whatever coef[C_FILTER] says (its own state
    # block), the Kalman filter only with filter kalman (Controller.retune seeds it on a reload
    # into it).
    if kind == KIND_STSMC:
        d_svf = stsmc_svf(state, coef, torque)
    else:
        d_svf = pid_svf(state, coef, torque)
    if state[S_EXT_INIT] == 0.0:
        eso_reset(state, S_ESO, torque)
        svf_reset(state, S_WSVF, omega_a)
        kalman_reset(state, S_KAL, torque)
        state[S_T_PREV] = torque
        state[S_EXT_INIT] = 1.0
    # the command applied over the last period is the one computed two periods ago (the delay)
    filt = coef[C_FILTER]
    d_kal = 0.0
    if filt == FILTER_KALMAN:
        d_kal = kalman_update(state, S_KAL, coef, C_KAL, torque, state[S_V2])
    d_raw = (torque - state[S_T_PREV]) / coef[C_DT]
    state[S_T_PREV] = torque
    if filt == FILTER_KALMAN:
        t_est, r_est = state[S_KAL], state[S_KAL + 1]
    elif filt == FILTER_NONE:
        t_est, r_est = torque, d_raw
    else:
        t_est, r_est = torque, d_svf
    state[S_OFF_T] = t_est - torque
    state[S_OFF_R] = r_est - d_svf
    if kind == KIND_STSMC:
        u = stsmc_law(state, coef, t_est, r_est, t_ref, dt_ref, ddt_ref)
    else:
        u = pid_law(state, coef, t_est, r_est, t_ref, dt_ref, ddt_ref)
    # The observer and the integrator estimate run whatever the switches say, so that a reload
    # turning them on finds them converged.
    d_hat = eso_update(state, S_ESO, coef, C_ESO, torque, state[S_V2])
    alpha_a = svf_update(state, S_WSVF, coef, C_WSVF, omega_a)
    dt = coef[C_DT]
    motion = coef[C_MOTION]
    ff = 0.0
    if motion == MOTION_MODEL:
        # the shaft torque on the actuator over the prediction: the loading reference, not the
        # measurement (through the measurement the feed-forward would close a delayed loop of
        # stiffness K_s/J_a on T)
        th1, w1, i1 = actuator_predict(theta_a, omega_a, state[S_ACT_I], theta_ref0, omega_ref0,
                                       t_ref, dt_ref, 0.0, dt, coef, C_ACT)
        th2, w2, _ = actuator_predict(th1, w1, i1, theta_ref1, omega_ref1, t_ref, dt_ref, dt, dt,
                                      coef, C_ACT)
        state[S_ACT_I] = i1
        ff = (coef[C_FF_ACC] * (w2 - w1) + coef[C_FF_VEL] * (th2 - th1)) / dt
    else:
        state[S_ACT_I] += (theta_ref0 - theta_a) * dt
        if motion == MOTION_REFERENCE:
            ff = (coef[C_FF_ACC] * (omega_ref2 - omega_ref1) + coef[C_FF_VEL] * (theta_ref2 - theta_ref1)) / dt
        elif motion == MOTION_ENCODER:
            ff = coef[C_FF_ACC] * alpha_a + coef[C_FF_VEL] * (omega_a + 1.5 * dt * alpha_a)
    if motion != MOTION_NONE:
        # The residual the observer estimates is mostly (plant/model - 1) x the feed-forward
        # (J_d, K_d mismatch scale U_Gamma): correlate d_hat with the feed-forward that acted over
        # the last period, passed through the observer's own lag (its d -> d_hat response is
        # w_o^3/(s + w_o)^3: three first-order stages at its pole), and correct the gain.
        zp = coef[C_HPOLE]
        x = coef[C_K1] * state[S_F2]
        for i in range(3):
            x = zp * state[S_H + i] + (1.0 - zp) * x
            state[S_H + i] = x
        # normalised by the regressor's mean power, not its instantaneous square (docs/model.md
        # section 13): the step is a low-pass of the correlation d_hat x, whatever the phase of
        # the samples against x's zero crossings
        power = state[S_PX] + coef[C_PBETA] * (x * x - state[S_PX])
        state[S_PX] = power
        rate = coef[C_ADAPT]
        if rate != 0.0:
            kappa = state[S_KAPPA] - rate * d_hat * x / (power + coef[C_PFLOOR])
            state[S_KAPPA] = max(KAPPA_MIN, min(KAPPA_MAX, kappa))
        # A torque drive's current loop lags the command by tau (first order): lead the
        # feed-forward by its inverse 1 + tau s, s as the backward difference over the period.
        state[S_F2] = state[S_F1]
        state[S_F1] = ff
        ff *= 1.0 + state[S_KAPPA]
    if filt == FILTER_KALMAN:
        # the Kalman filter is an observer of the same model with the optimal gain: its estimate
        # of d replaces the ESO's in the compensation (the ESO's state runs on)
        d_hat = d_kal
    if coef[C_OBSERVER] != 0.0:
        u -= d_hat / coef[C_K1]
    u_max = coef[C_UMAX]
    u = max(-u_max, min(u_max, u + ff))
    state[S_V2] = state[S_V1]
    state[S_V1] = u - ff                  # what the observer is told the drive applies
    if coef[C_LEAD] != 0.0:
        # A torque drive's current loop (first order, tau) makes of a command u held over the
        # period, after u_prev, the mean torque u - (u - u_prev) tau / dt (e^(-dt/tau) neglected):
        # sending u + (u - u_prev) tau / dt applies u on average, to first order in tau / dt
        # (the exact inverse has a pole at -a / (1 - a), a = tau / dt, and rings). docs/model.md.
        led = u + coef[C_LEAD] * (u - state[S_U_PREV])
        state[S_U_PREV] = u
        u = max(-u_max, min(u_max, led))
    return u


class DriveModel(NamedTuple):
    """What a controller needs to know of the drive it commands (Controller, coefficients):
    loading_model K1..K6 and u_max (the command limit) in the drive's command quantity, and
    drive_lag_s, the time constant of its response to the command."""
    loading_model: tuple[float, ...]
    u_max: float
    drive_lag_s: float


def drive_model(params, command: str = ARMATURE_VOLTAGE) -> DriveModel:
    """The DriveModel of the PlantParams `params` for a drive taking `command`, e.g.
    Controller(name, gains, *drive_model(params, MOTOR_TORQUE)[:2], dt,
    drive_lag_s=drive_model(params, MOTOR_TORQUE).drive_lag_s)."""
    return DriveModel(params.loading_model(command), params.command_limit(command),
                      params.command_lag_s(command))


def controller_spec(controller: str) -> ControllerSpec:
    """The registered law `controller`; ValueError naming the registered ones."""
    try:
        return CONTROLLERS[controller]
    except (KeyError, TypeError):
        raise ValueError(f"controller must be one of {', '.join(CONTROLLERS)}, got {controller!r}") from None


def coefficients(controller: str, gains, loading_model, u_max: float, dt: float,
                 diff_bandwidth_hz: float = DEFAULT_DIFF_BANDWIDTH_HZ,
                 options: ControlOptions = ControlOptions(), actuator=None,
                 drive_lag_s: float = 0.0) -> np.ndarray:
    """Pack gains (mapping, or sequence in the spec's gain order) and the options into the
    kernels' coefficient vector. actuator: `motion.actuator_model(params)`, needed by the motion
    model. drive_lag_s: the time constant of the drive's response to its command
    (PlantParams.command_lag_s: a torque drive's current loop; 0 for the voltage drive), which
    the command is led by (controller_step)."""
    spec = controller_spec(controller)
    law_options = {}
    for name, value in options.law_options:
        if spec.law_option(name) is None:
            raise ValueError(f"{name} is not an option of the {controller} law "
                             f"(its options: {', '.join(o.name for o in spec.law_options) or 'none'})")
        law_options[name] = float(value)
    law = spec.pack(spec.gain_values(gains), loading_model, u_max, dt, diff_bandwidth_hz, **law_options)
    if options.observer not in OBSERVERS:
        raise ValueError(f"observer must be one of {', '.join(OBSERVERS)}, got {options.observer!r}")
    if options.filter not in FILTERS:
        raise ValueError(f"filter must be one of {', '.join(FILTERS)}, got {options.filter!r}")
    motion = options.motion
    if actuator is None:
        if motion == MOTION_MODEL:
            raise ValueError("the motion model needs the actuator's parameters (actuator=)")
        actuator = np.ones(N_ACTUATOR_COEF)
    K1, _, _, K4, K5 = loading_model[:5]
    coef = np.zeros(N_COEF)
    coef[:law.size] = law
    coef[C_MOTION] = motion
    coef[C_OBSERVER] = 1.0 if options.observer == "eso" else 0.0
    coef[C_FF_ACC], coef[C_FF_VEL] = K4 / K1, K5 / K1
    coef[C_K1], coef[C_DT], coef[C_UMAX] = K1, dt, u_max
    coef[C_ACT:C_WSVF] = actuator
    coef[C_WSVF:C_ESO] = svf_coefficients(diff_bandwidth_hz, dt)
    coef[C_ESO:C_ADAPT] = eso_coefficients(loading_model, options.observer_bandwidth_hz, dt)
    adapt = options.observer == "eso" and motion != MOTION_NONE
    coef[C_ADAPT] = dt / FF_ADAPTATION_TIME_S if adapt else 0.0
    coef[C_PBETA] = min(1.0, dt / FF_POWER_TIME_S)
    coef[C_PFLOOR] = FF_EXCITATION_RMS ** 2
    coef[C_HPOLE] = math.exp(-2.0 * math.pi * options.observer_bandwidth_hz * dt)
    coef[C_LEAD] = drive_lag_s / dt
    coef[C_FILTER] = FILTERS.index(options.filter)
    if options.filter == "kalman":
        # a Riccati solve (scipy.linalg): only for the files that run the filter
        coef[C_KAL:C_KAL + N_KALMAN_COEF] = _kalman_coefficients(tuple(float(k) for k in loading_model[:3]),
                                                                  float(dt), options.kalman)
    return coef


@functools.lru_cache(maxsize=64)
def _kalman_coefficients(loading_model: tuple, dt: float, noise: KalmanNoise) -> np.ndarray:
    """The Kalman gain is a Riccati solve: once per (model, period, noise), not per tuner agent.
    Read only (coefficients copies it into the vector)."""
    coef = kalman_coefficients(loading_model, dt, noise)
    coef.flags.writeable = False
    return coef


class Controller:
    """step(torque, reference, motion) -> the drive's command, with state held in a preallocated
    vector: U_d [V] or T_m [N*m], as the loading model, u_max and drive lag it is built with
    (drive_model(params, command) gives all three for a drive taking `command`)."""

    def __init__(self, controller: str, gains, loading_model, u_max: float, dt: float,
                 diff_bandwidth_hz: float = DEFAULT_DIFF_BANDWIDTH_HZ,
                 options: ControlOptions = ControlOptions(), actuator=None, drive_lag_s: float = 0.0):
        self.spec = controller_spec(controller)
        self.name = controller
        self.kind = self.spec.kind
        self.coef = coefficients(controller, gains, loading_model, u_max, dt, diff_bandwidth_hz,
                                 options, actuator, drive_lag_s)
        self.state = np.zeros(N_STATE)

    def step(self, torque: float, t_ref: float, dt_ref: float, ddt_ref: float,
             theta_a: float = 0.0, omega_a: float = 0.0, theta_ref0: float = 0.0,
             omega_ref0: float = 0.0, theta_ref1: float = 0.0, omega_ref1: float = 0.0,
             theta_ref2: float = 0.0, omega_ref2: float = 0.0) -> float:
        """The motion arguments (controller_step) matter only with compensation on."""
        return controller_step(self.kind, self.state, self.coef, torque, t_ref, dt_ref, ddt_ref,
                               theta_a, omega_a, theta_ref0, omega_ref0, theta_ref1, omega_ref1,
                               theta_ref2, omega_ref2)

    def reset(self) -> None:
        self.state[:] = 0.0

    def align_actuator_at_rest(self, torque: float, theta_ref: float, omega_ref: float,
                               theta_a: float, omega_a: float) -> None:
        """Set the motion model's estimate of the actuator's position-loop integrator to what
        holds the actuator where it is against the shaft torque (its acceleration taken as 0:
        K_a U_a = B_a w_a - T, U_a = Kp e + Ki I + Kd (w_ref - w_a)).

        The model integrates the encoder's error from the controller's reset on, which is the
        actuator's integrator only for an actuator that started at rest unloaded (a first run);
        after a run it holds what it took against the shaft's twist, and the model's prediction
        would be off by that for the whole run (docs/model.md, "The approach"). Called at the
        end of the approach, the actuator at rest there; exactly 0 for a plant at rest."""
        a, j = self.coef, C_ACT
        ki = a[j + A_KI]
        if ki == 0.0 or not math.isfinite(torque + theta_ref + omega_ref + theta_a + omega_a):
            return
        u = (a[j + A_BA] * omega_a - torque) / a[j + A_KA]
        self.state[S_ACT_I] = (u - a[j + A_KP] * (theta_ref - theta_a)
                               - a[j + A_KD] * (omega_ref - omega_a)) / ki

    def retune(self, new_coef: np.ndarray, error: float, dt_ref: float) -> None:
        """Switch to new_coef between two steps, in place, bumplessly as the law's spec says.

        error, dt_ref: e = T_ref - T and T_ref' of the last sample stepped on."""
        if new_coef[C_FILTER] == FILTER_KALMAN and self.coef[C_FILTER] != FILTER_KALMAN:
            # the filter has not run: start it where the estimates it replaces are (the last
            # torque, the law's SVF rate, the observer's d), as a start of the loop would
            self.state[S_KAL:S_KAL + N_KALMAN_STATE] = (self.state[S_T_PREV], self.state[S_LAW_DT],
                                                        self.state[S_ESO + 2], 0.0)
        if self.spec.retune is not None:
            # the law saw the filter's T and T' (controller_step): its error was
            # e - (t_est - T), its error rate T_ref' - rate_est = (T_ref' - offset) - T'_svf
            # (both offsets 0 with filter svf)
            self.spec.retune(self.state, self.coef, new_coef, error - self.state[S_OFF_T],
                             dt_ref - self.state[S_OFF_R])
        self.coef[:] = new_coef


__all__ = ["COMPENSATIONS", "CONTROLLERS", "ControlOptions", "FILTERS", "KalmanNoise", "Controller", "ControllerSpec",
           "DEFAULT_OBSERVER_BANDWIDTH_HZ", "DriveModel", "GainSpec", "OBSERVERS", "actuator_model",
           "coefficients", "controller_spec", "controller_step", "drive_model"]
