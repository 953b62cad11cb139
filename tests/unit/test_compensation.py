"""Motion compensation and the disturbance observer as specifications (docs/model.md §12-§14)."""
import math
from dataclasses import replace

import numpy as np
import pytest

from elsd.control import (
    C_FF_ACC, C_FF_VEL, S_ESO, S_KAPPA, ControlOptions, Controller, KIND_PID, KIND_STSMC, actuator_model,
    controller_step,
)
from elsd.control.observer import eso_coefficients, eso_matrices, eso_reset, eso_update
from elsd.control.pid import pid_step
from elsd.control.stsmc import stsmc_step
from elsd.reference import Hold
from elsd.sim.engine import SimSetup, simulate_fast
from elsd.scenario import get_scenario
from plant_emulator.model import X_OMEGA_A, X_THETA_A, Plant, _derivatives
from plant_emulator.params import load_params

P = load_params()
MODEL = P.loading_model()
K1, K2, K3 = MODEL[:3]
DT = 1e-3


def test_the_feed_forward_cancels_the_actuator_motion_in_the_plant_to_rounding():
    # At any actuator state, with the motor turning N times the actuator (no twist: T = T' = 0),
    # no friction and U_d = C_FF_ACC theta_a'' + C_FF_VEL theta_a' (theta_a'' from the plant
    # itself), the plant's T'' = K_s (w_m'/N - w_a') is zero: U_Gamma = Gamma / K1 exactly.
    coef = Controller("pid", {"Kp": 0.0, "Ki": 0.0, "Kd": 0.0}, MODEL, np.inf, DT,
                      options=ControlOptions("motion"), actuator=actuator_model(P)).coef
    p = P.vector()
    rng = np.random.default_rng(3)
    for _ in range(200):
        th_a, w_a, i_a = rng.uniform(-1, 1), rng.uniform(-40, 40), rng.uniform(-0.01, 0.01)
        theta_ref, omega_ref = th_a + rng.uniform(-0.05, 0.05), w_a + rng.uniform(-5, 5)
        th_m, w_m = P.N * th_a, P.N * w_a
        alpha_a = _derivatives(th_m, w_m, th_a, w_a, i_a, 0.0, theta_ref, omega_ref, 0.0, 0.0, p, 0)[3]
        u = coef[C_FF_ACC] * alpha_a + coef[C_FF_VEL] * w_a
        d = _derivatives(th_m, w_m, th_a, w_a, i_a, u, theta_ref, omega_ref, 0.0, 0.0, p, 0)
        ddt = P.K_s * (d[1] / P.N - d[3])
        gamma = P.K_s * abs(alpha_a) + MODEL[4] * abs(w_a)
        assert abs(ddt) <= 1e-12 * gamma
    assert coef[C_FF_ACC] == pytest.approx(P.N * P.J_d / P.K_d, rel=1e-15)
    assert coef[C_FF_VEL] == pytest.approx(P.N * P.B_d / P.K_d, rel=1e-15)


@pytest.mark.parametrize("f_hz, reduction", [(1, 300.0), (5, 50.0), (10, 40.0)])
def test_the_predicted_feed_forward_alone_holds_the_torque_near_zero_while_the_actuator_moves(f_hz, reduction):
    # Closed loop with zero feedback gains, T_ref = 0, no friction: the shaft is twisted only by
    # what the feed-forward mispredicts over the delay. Measured: 0.24, 3.8, 8.7 N.m peaks against
    # 142, 354, 473 N.m without it (docs/model.md §12).
    scenario = get_scenario(f"rated-sine-{f_hz}hz").with_(duration_s=3.0, torque=Hold(), friction=False)
    zero = {"Kp": 0.0, "Ki": 0.0, "Kd": 0.0}
    peaks = []
    for compensation in ("none", "motion"):
        # protections off: without the feed-forward the twist passes the 150 N.m torque limit
        run = simulate_fast(SimSetup(scenario, P, options=ControlOptions(compensation), protect=False),
                            "pid", zero)
        peaks.append(np.max(np.abs(run.torque[run.t >= 1.0])))
    assert peaks[0] > 100.0 and peaks[1] * reduction < peaks[0], peaks


@pytest.mark.parametrize("kind, gains", [(KIND_STSMC, {"q": 300.0, "Y1": 0.007, "Y2": 18.0}),
                                         (KIND_PID, {"Kp": 0.1, "Ki": 2.0, "Kd": 0.003})])
def test_with_both_switches_off_the_command_is_the_laws_bit_for_bit(kind, gains):
    name = "stsmc" if kind == KIND_STSMC else "pid"
    ctrl = Controller(name, gains, MODEL, 150.0, DT)
    law_state = np.zeros(5)
    law = stsmc_step if kind == KIND_STSMC else pid_step
    rng = np.random.default_rng(5)
    for _ in range(500):
        torque, t_ref, dt_ref, ddt_ref = rng.normal(0, 50, 4)
        motion = rng.normal(0, 1, 8)
        assert ctrl.step(torque, t_ref, dt_ref, ddt_ref, *motion) == law(
            law_state, ctrl.coef, torque, t_ref, dt_ref, ddt_ref)


def test_the_observers_error_dynamics_have_the_designed_triple_pole():
    for bandwidth in (10.0, 50.0, 150.0):
        phi, _, m = eso_matrices(MODEL, bandwidth, DT)
        error_map = (np.eye(3) - np.outer(m, [1.0, 0.0, 0.0])) @ phi
        z = math.exp(-2 * math.pi * bandwidth * DT)
        assert np.allclose(np.poly(error_map), np.poly([z, z, z]), rtol=0, atol=1e-9)


def _rk4_loading_model(T, dT, v, disturbance, t0, substeps=20):
    """One control period of T'' = K1 v - K2 T' - K3 T + d(t) with v held (RK4)."""
    h = DT / substeps

    def f(T, dT, t):
        return dT, K1 * v - K2 * dT - K3 * T + disturbance(t)

    for s in range(substeps):
        t = t0 + s * h
        a1 = f(T, dT, t)
        a2 = f(T + h / 2 * a1[0], dT + h / 2 * a1[1], t + h / 2)
        a3 = f(T + h / 2 * a2[0], dT + h / 2 * a2[1], t + h / 2)
        a4 = f(T + h * a3[0], dT + h * a3[1], t + h)
        T += h / 6 * (a1[0] + 2 * a2[0] + 2 * a3[0] + a4[0])
        dT += h / 6 * (a1[1] + 2 * a2[1] + 2 * a3[1] + a4[1])
    return T, dT


def _observe(disturbance, bandwidth_hz, periods):
    """The observer alone on the loading model, a random command held per period: the estimate
    of d at t_1 .. t_(periods-1)."""
    coef = eso_coefficients(MODEL, bandwidth_hz, DT)
    state = np.zeros(3)
    rng = np.random.default_rng(1)
    T = dT = 0.0
    applied = 0.0
    eso_reset(state, 0, T)
    estimates = []
    for k in range(periods):
        if k > 0:
            estimates.append(eso_update(state, 0, coef, 0, T, applied))   # applied over [t_(k-1), t_k)
        applied = rng.uniform(-1e-3, 1e-3)
        T, dT = _rk4_loading_model(T, dT, applied, disturbance, k * DT)
    return np.array(estimates)


def test_the_observer_estimates_a_constant_disturbance_with_the_designed_time_constant():
    bandwidth = 50.0
    w = 2 * math.pi * bandwidth
    d = 5000.0                                # N.m/s^2: about the friction's K6 F_c / N
    estimates = _observe(lambda t: d, bandwidth, 200)
    for x in (2.0, 3.0, 5.0, 10.0, 15.0):     # time in units of 1/w_o
        k = int(round(x / (w * DT)))
        designed = math.exp(-x) * (1 + x + x * x / 2)      # step response error of w^3/(s+w)^3
        error = abs(estimates[k - 1] - d) / d
        assert 0.75 * designed <= error <= 1.05 * designed, (x, error, designed)


@pytest.mark.parametrize("f_hz", [1.0, 2.0, 5.0])
def test_the_observer_tracks_a_sinusoidal_disturbance_within_its_bandwidths_lag(f_hz):
    bandwidth = 50.0
    d = 5000.0
    estimates = _observe(lambda t: d * math.sin(2 * math.pi * f_hz * t), bandwidth, 3000)
    t = np.arange(1, 3000) * DT
    error = np.max(np.abs(estimates - d * np.sin(2 * math.pi * f_hz * t))[1000:]) / d
    designed = 3 * f_hz / bandwidth           # |1 - w^3/(jW + w)^3| ~ 3 W / w for W << w
    assert 0.85 * designed <= error <= 1.0 * designed, (error, designed)


def test_in_the_loop_the_observer_is_fed_the_command_the_delay_applies():
    # A PID with the observer on the loading model, the drive applying each command one period
    # late (as the bench does), tracking a 100 N.m 10 Hz sine against a constant d: the model is
    # exact, so the estimate converges to d; fed the command of the wrong period it would be off
    # by K1 times a period's change of the command (~2e4 N.m/s^2 here).
    d = 5000.0
    ctrl = Controller("pid", {"Kp": 0.05, "Ki": 1.0, "Kd": 0.001}, MODEL, 150.0, DT,
                      options=ControlOptions(observer="eso", observer_bandwidth_hz=50.0))
    w = 2 * math.pi * 10.0
    T = dT = 0.0
    applied = 0.0
    wrong = np.zeros(3)                       # an observer fed the command computed one period ago
    coef = eso_coefficients(MODEL, 50.0, DT)
    eso_reset(wrong, 0, 0.0)
    for k in range(600):
        t = k * DT
        if k > 0:
            eso_update(wrong, 0, coef, 0, T, applied)
        u = ctrl.step(T, 100 * math.sin(w * t), 100 * w * math.cos(w * t), -100 * w * w * math.sin(w * t))
        T, dT = _rk4_loading_model(T, dT, applied, lambda t: d, t)
        applied = u
    assert abs(ctrl.state[S_ESO + 2] - d) < 1e-3 * d
    assert abs(wrong[2] - d) > 100 * abs(ctrl.state[S_ESO + 2] - d)


def test_a_motion_model_without_the_actuators_parameters_is_refused():
    with pytest.raises(ValueError, match="actuator"):
        Controller("stsmc", {"q": 1.0, "Y1": 1.0, "Y2": 1.0}, MODEL, 150.0, DT,
                   options=ControlOptions("motion"))
    with pytest.raises(ValueError, match="compensation must be one of"):
        Controller("stsmc", {"q": 1.0, "Y1": 1.0, "Y2": 1.0}, MODEL, 150.0, DT,
                   options=ControlOptions("velocity"), actuator=actuator_model(P))
    with pytest.raises(ValueError, match="observer must be one of"):
        Controller("pid", {"Kp": 1.0, "Ki": 1.0, "Kd": 1.0}, MODEL, 150.0, DT,
                   options=ControlOptions(observer="dob"))


def test_the_kernel_and_the_object_agree_with_every_switch_on():
    ctrl = Controller("stsmc", {"q": 300.0, "Y1": 0.007, "Y2": 18.0}, MODEL, 150.0, DT,
                      options=ControlOptions("motion", "eso", 40.0), actuator=actuator_model(P))
    state = np.zeros_like(ctrl.state)
    rng = np.random.default_rng(2)
    for _ in range(200):
        args = tuple(rng.normal(0, 1, 12))
        assert ctrl.step(*args) == controller_step(KIND_STSMC, state, ctrl.coef, *args)


def _kappa_after(plant_params, seconds=2.0, f_hz=10):
    """The feed-forward's gain correction after `seconds` of the rated sine on a friction-free
    plant, the controller's model nominal, motion compensation and observer on."""
    scenario = get_scenario(f"rated-sine-{f_hz}hz").with_(duration_s=seconds, friction=False)
    sig = scenario.signals(DT, P)
    n = sig.shape[1]
    ctrl = Controller("stsmc", {"q": 337.8, "Y1": 0.00701, "Y2": 18.11}, MODEL, P.U_d_max, DT,
                      options=ControlOptions("motion", "eso"), actuator=actuator_model(P))
    plant = Plant(plant_params, 1e-4, scenario.flags)
    applied = 0.0
    for k in range(n):
        k1, k2 = min(k + 1, n - 1), min(k + 2, n - 1)
        u = ctrl.step(plant.torque, sig[2, k], sig[3, k], sig[4, k], plant.x[X_THETA_A],
                      plant.x[X_OMEGA_A], sig[0, k], sig[1, k], sig[0, k1], sig[1, k1], sig[0, k2], sig[1, k2])
        plant.advance(applied, sig[0, k], sig[1, k], 0.0, DT)
        applied = u
    return ctrl.state[S_KAPPA]


@pytest.mark.parametrize("field, factor", [("K_d", 0.7), ("K_d", 1.3), ("J_d", 0.7)])
def test_with_the_observer_the_feed_forward_gain_adapts_to_a_mismatched_plant(field, factor):
    # U_Gamma is scaled by the plant's K1/K4 against the model's: K_d x f needs the gain 1/f,
    # J_d x f needs about f (on theta_a''; the velocity term scales otherwise). Measured with the
    # power-normalised step (issue 19) 0.518, -0.266, -0.352 after 2 s (0.510, -0.260, -0.344
    # after 1 s; expected 0.43, -0.23, -0.30: kappa also takes the part of the feedback's K1
    # mismatch that correlates with the regressor). Nominal: 0.008.
    expected = 1.0 / factor - 1.0 if field == "K_d" else factor - 1.0
    kappa = _kappa_after(replace(P, **{field: getattr(P, field) * factor}))
    assert 0.8 * abs(expected) < abs(kappa) < 1.35 * abs(expected) and kappa * expected > 0
    assert abs(_kappa_after(P)) < 0.02


def _kappa_trajectory(f_hz, seconds, amplitude=0.5, plant_params=P):
    """kappa and the tracking error at every period of a rated sine at f_hz (the bandwidth
    experiment's, with friction) under the shipped robust GWO-STSMC (motion, eso)."""
    from elsd.gains import default_gain_path, load_gain_file
    from elsd.scenario import rated_sine
    gf = load_gain_file(default_gain_path("stsmc_gwo"))
    scenario = rated_sine(f_hz, amplitude, seconds)
    sig = scenario.signals(DT, P)
    n = sig.shape[1]
    ctrl = Controller(gf.controller, gf.gains, MODEL, P.U_d_max, DT, options=gf.options,
                      actuator=actuator_model(P))
    plant = Plant(plant_params, 1e-4, scenario.flags)
    applied = 0.0
    kappa, err = np.zeros(n), np.zeros(n)
    for k in range(n):
        k1, k2 = min(k + 1, n - 1), min(k + 2, n - 1)
        err[k] = sig[2, k] - plant.torque
        u = ctrl.step(plant.torque, sig[2, k], sig[3, k], sig[4, k], plant.x[X_THETA_A],
                      plant.x[X_OMEGA_A], sig[0, k], sig[1, k], sig[0, k1], sig[1, k1], sig[0, k2], sig[1, k2])
        kappa[k] = ctrl.state[S_KAPPA]
        plant.advance(applied, sig[0, k], sig[1, k], 0.0, DT)
        applied = u
    return kappa, err


@pytest.mark.parametrize("f_hz", [9.9, 10.05])
def test_kappa_is_steady_between_the_grid_points(f_hz):
    # Issue 19: normalised by the instantaneous x^2 + 1e6, kappa's step near the regressor's zero
    # crossings was d_hat / x, and which samples fall there beats with the sine's phase against
    # the 1 ms grid: at 9.9 and 10.05 Hz kappa swung from -0.5 (its clamp) to +0.4 / +0.59 with a
    # 5-10 s period and the error reached 7.9-8.2 N.m RMS (1.1 at 10.00 Hz). Normalised by the
    # mean power, measured after 2 s: kappa within +0.011 .. +0.016, error 1.09 / 1.12 N.m RMS.
    kappa, err = _kappa_trajectory(f_hz, 12.0)
    settled = slice(2000, None)
    assert np.ptp(kappa[settled]) < 0.02 and np.max(np.abs(kappa[settled])) < 0.05
    windows = [np.sqrt(np.mean(err[i:i + 1000] ** 2)) for i in range(2000, err.size - 999, 1000)]
    assert max(windows) < 1.5


def test_kappa_is_slowed_without_excitation():
    # At 1 Hz the feed-forward is 0.12 V (its regressor 1.9e4 N.m/s^2 RMS, against the
    # excitation floor 1e5): the correlation there is friction's (its equilibrium +0.45) and
    # the rate falls as P / P0, about 30 times. Measured: kappa 0.075 after 2 s, 0.23 after 10 s
    # (the old step: at its clamp +1 after 4 s).
    kappa, _ = _kappa_trajectory(1.0, 4.0)
    assert 0.0 < kappa[-1] < 0.2 and np.all(np.abs(np.diff(kappa)) < 1e-3)


def test_a_step_with_every_switch_on_keeps_nothing_it_allocates():
    # The daemon's hot path: after warm-up, 10,000 steps leave the traced memory where it was
    # (the returned float is the only object a call makes; the state is preallocated).
    # Measured: +32 bytes net, 344 bytes peak.
    import tracemalloc
    ctrl = Controller("stsmc", {"q": 300.0, "Y1": 0.007, "Y2": 18.0}, MODEL, 150.0, DT,
                      options=ControlOptions("motion", "eso"), actuator=actuator_model(P))
    args = (1.0, 2.0, 3.0, 4.0, 0.1, 0.2, 0.1, 0.2, 0.1, 0.2, 0.1, 0.2)
    for _ in range(1000):
        ctrl.step(*args)
    tracemalloc.start()
    try:
        before, _ = tracemalloc.get_traced_memory()
        for _ in range(10_000):
            ctrl.step(*args)
        after, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert after - before < 1024 and peak - before < 4096
