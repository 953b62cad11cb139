"""Controllers and the torque differentiator as specifications of behaviour."""
import numpy as np
import pytest

from elsd.control import Controller, KIND_PID, KIND_STSMC, controller_step
from elsd.control.differentiator import svf_coefficients, svf_update
from plant_emulator.params import load_params

P = load_params()
MODEL = P.loading_model()
DT = 1e-3


def stsmc(q=5.0, Y1=0.1, Y2=0.01, u_max=150.0):
    return Controller("stsmc", {"q": q, "Y1": Y1, "Y2": Y2}, MODEL, u_max, DT)


def pid(Kp=0.5, Ki=0.1, Kd=0.0, u_max=150.0):
    return Controller("pid", {"Kp": Kp, "Ki": Ki, "Kd": Kd}, MODEL, u_max, DT)


def test_differentiator_has_unity_dc_gain_and_tracks_a_ramp_slope():
    coef = svf_coefficients(150.0, DT)
    state = np.zeros(3)
    for k in range(2000):
        d = svf_update(state, 0, coef, 0, 3.0 * k * DT)
    assert d == pytest.approx(3.0, rel=1e-6)


def test_differentiator_estimates_a_sine_derivative_with_small_lag():
    coef = svf_coefficients(150.0, DT)
    state = np.zeros(3)
    w = 2 * np.pi * 5
    t = np.arange(3000) * DT
    est = np.array([svf_update(state, 0, coef, 0, 100 * np.sin(w * tk)) for tk in t])
    true = 100 * w * np.cos(w * t)
    err = np.abs(est - true)[1000:]
    assert err.max() < 0.08 * 100 * w      # lag 2/wf = 2.1 ms: 6.7 % at 5 Hz


def test_stsmc_pushes_torque_up_when_below_reference():
    # s = e' + q e > 0 when T < T_ref: the switching part must then add positive voltage
    # (the thesis' minus sign would make it negative and the loop diverge).
    c = stsmc()
    u = c.step(0.0, 10.0, 0.0, 0.0)
    assert u > 0.0
    c = stsmc()
    assert c.step(0.0, -10.0, 0.0, 0.0) < 0.0


def test_stsmc_integral_accumulates_sign_of_s():
    c = stsmc(q=1.0, Y1=0.0, Y2=2.0)
    outputs = [c.step(0.0, 1.0, 0.0, 0.0) for _ in range(10)]
    # U_equ is constant here, so the output grows by Y2*dt per period
    assert np.allclose(np.diff(outputs), 2.0 * DT)


def test_stsmc_output_and_integral_respect_the_limit():
    c = stsmc(Y1=10.0, Y2=1e5, u_max=5.0)
    for _ in range(100):
        u = c.step(0.0, 1e3, 0.0, 0.0)
        assert abs(u) <= 5.0
    assert abs(c.state[3]) <= 5.0


def test_stsmc_drives_sliding_variable_to_zero_on_its_own_model():
    # Nominal model with a bounded, Lipschitz disturbance: T'' = K1 U - K2 T' - K3 T + d(t).
    K1, K2, K3 = MODEL[:3]
    c = stsmc(q=5.0, Y1=0.005, Y2=0.02)
    T = dT = 0.0
    s_hist = []
    for k in range(4000):
        t = k * DT
        ref, dref, ddref = 50 * np.sin(2 * np.pi * t), 50 * 2 * np.pi * np.cos(2 * np.pi * t), 0.0
        ddref = -50 * (2 * np.pi) ** 2 * np.sin(2 * np.pi * t)
        u = c.step(T, ref, dref, ddref)
        for _ in range(10):
            d = 500.0 * np.sin(3 * t)
            ddT = K1 * u - K2 * dT - K3 * T + d
            dT += ddT * DT / 10
            T += dT * DT / 10
        s_hist.append(abs((dref - dT) + 5.0 * (ref - T)))
    # what remains of s is the differentiator's 2 ms lag, not the switching law
    assert np.mean(s_hist[-1000:]) < 0.4 * np.mean(s_hist[:100])
    assert abs(ref - T) < 0.08 * 50


def test_pid_proportional_only():
    c = pid(Kp=0.7, Ki=0.0, Kd=0.0)
    assert c.step(2.0, 5.0, 0.0, 0.0) == pytest.approx(0.7 * 3.0)


def test_pid_integrates_error():
    c = pid(Kp=0.0, Ki=2.0, Kd=0.0)
    outs = [c.step(0.0, 1.0, 0.0, 0.0) for _ in range(5)]
    assert outs == pytest.approx([0.0, 2e-3, 4e-3, 6e-3, 8e-3])


def test_pid_anti_windup_holds_integrator_while_saturated():
    c = pid(Kp=1.0, Ki=100.0, Kd=0.0, u_max=1.0)
    for _ in range(1000):
        assert c.step(0.0, 100.0, 0.0, 0.0) == 1.0
    integral = c.state[3]
    assert integral < 1.0 + 100.0 * 100.0 * DT     # at most one period past the limit
    # the moment the error reverses, the output leaves saturation immediately
    assert c.step(0.0, -1.0, 0.0, 0.0) < 1.0


def test_pid_derivative_is_filtered_not_a_spike():
    c = pid(Kp=0.0, Ki=0.0, Kd=1.0)
    c.step(0.0, 0.0, 0.0, 0.0)
    u = c.step(10.0, 0.0, 0.0, 0.0)       # 10 N.m jump in one period: raw derivative 1e4 N.m/s
    assert -1e4 < u < 0.0


def test_controller_object_and_kernel_dispatch_agree():
    for name, kind in (("stsmc", KIND_STSMC), ("pid", KIND_PID)):
        obj = stsmc() if name == "stsmc" else pid(Kd=0.01)
        state = np.zeros_like(obj.state)
        for k in range(50):
            args = (np.sin(k * 0.1), 2.0, 0.5, 0.1) + (0.0,) * 8
            assert obj.step(*args) == controller_step(kind, state, obj.coef, *args)


def test_unknown_controller_is_rejected():
    with pytest.raises(ValueError, match="controller must be one of"):
        Controller("lqr", {}, MODEL, 1.0, DT)
