"""Gain reload: refused unless valid and for the same controller; the swap is bumpless."""
from __future__ import annotations

import numpy as np
import pytest
import yaml

from elsd.control import Controller, coefficients
from elsd.control import pid, stsmc
from elsd.daemon.reload import prepare, swap
from elsd.gains import default_gain_path
from elsd.schema import ConfigError
from plant_emulator.params import load_params

PARAMS = load_params()
MODEL = PARAMS.loading_model()
DT = 1e-3


def settled(controller, gains, torque=40.0, t_ref=50.0, steps=2000):
    """A controller after `steps` samples of constant torque and reference (e'= 0)."""
    ctrl = Controller(controller, gains, MODEL, PARAMS.U_d_max, DT)
    for _ in range(steps):
        u = ctrl.step(torque, t_ref, 0.0, 0.0)
    return ctrl, u


def test_pid_swap_keeps_the_command_continuous():
    old = {"Kp": 1.0, "Ki": 0.1, "Kd": 0.05}
    new = {"Kp": 5.0, "Ki": 0.2, "Kd": 0.5}
    ctrl, u_last = settled("pid", old)
    swap(ctrl, coefficients("pid", new, MODEL, PARAMS.U_d_max, DT), error=10.0, dt_ref=0.0)
    u_next = ctrl.step(40.0, 50.0, 0.0, 0.0)
    # the same change as without a swap: the integrator's last increment Ki e dt
    assert u_next - u_last == pytest.approx(old["Ki"] * 10.0 * DT, abs=1e-9)


def test_pid_swap_without_the_integrator_shift_would_jump():
    old = {"Kp": 1.0, "Ki": 0.1, "Kd": 0.05}
    ctrl, u_last = settled("pid", old)
    ctrl.coef[:] = coefficients("pid", {"Kp": 5.0, "Ki": 0.2, "Kd": 0.5}, MODEL, PARAMS.U_d_max, DT)
    assert ctrl.step(40.0, 50.0, 0.0, 0.0) - u_last == pytest.approx(40.0, rel=1e-3)


def test_pid_swap_accounts_for_the_derivative_term():
    ctrl = Controller("pid", {"Kp": 1.0, "Ki": 0.0, "Kd": 0.5}, MODEL, PARAMS.U_d_max, DT)
    for k in range(500):                           # a torque ramp: T' settles at 100 N.m/s
        u_last = ctrl.step(0.1 * k, 60.0, 0.0, 0.0)
    e_last = 60.0 - 0.1 * 499
    swap(ctrl, coefficients("pid", {"Kp": 1.0, "Ki": 0.0, "Kd": 2.0}, MODEL, PARAMS.U_d_max, DT),
         error=e_last, dt_ref=0.0)
    u_next = ctrl.step(0.1 * 500, 60.0, 0.0, 0.0)
    assert abs(u_next - u_last) < 0.2             # Kp step alone moves u by -0.1 per sample


def test_stsmc_swap_keeps_integral_and_differentiator_state():
    gains = {"q": 50.0, "Y1": 1.0, "Y2": 10.0}
    ctrl, _ = settled("stsmc", gains, steps=300)
    before = ctrl.state.copy()
    new_coef = coefficients("stsmc", {"q": 80.0, "Y1": 2.0, "Y2": 20.0}, MODEL, PARAMS.U_d_max, DT)
    swap(ctrl, new_coef, error=10.0, dt_ref=0.0)
    np.testing.assert_array_equal(ctrl.state, before)
    np.testing.assert_array_equal(ctrl.coef, new_coef)
    assert ctrl.state[stsmc.S_INT] != 0.0


def test_swap_writes_into_the_existing_coefficient_vector():
    ctrl, _ = settled("pid", {"Kp": 1.0, "Ki": 0.1, "Kd": 0.05}, steps=10)
    vector = ctrl.coef
    swap(ctrl, coefficients("pid", {"Kp": 2.0, "Ki": 0.1, "Kd": 0.05}, MODEL, PARAMS.U_d_max, DT),
         error=0.0, dt_ref=0.0)
    assert ctrl.coef is vector and vector[pid.C_KP] == 2.0


def test_prepare_accepts_a_valid_file_for_the_running_controller():
    prepared = prepare(default_gain_path("pid_zn"), "pid", MODEL, PARAMS.U_d_max, DT)
    assert prepared.gain_file.method == "zn"
    np.testing.assert_array_equal(
        prepared.coef, coefficients("pid", prepared.gain_file.gains, MODEL, PARAMS.U_d_max, DT))


def test_prepare_refuses_a_file_for_another_controller():
    with pytest.raises(ConfigError, match="cannot change the controller type"):
        prepare(default_gain_path("stsmc_gwo"), "pid", MODEL, PARAMS.U_d_max, DT)


def test_prepare_refuses_an_invalid_file(tmp_path):
    doc = yaml.safe_load(default_gain_path("pid_gwo").read_text())
    doc["gains"]["Kp"]["value"] = -1.0
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(ConfigError, match="gains.Kp.value"):
        prepare(path, "pid", MODEL, PARAMS.U_d_max, DT)


def test_a_reload_that_turns_the_observer_on_finds_its_estimate_converged(tmp_path):
    # The observer runs whatever the switch says; a reload into a file with `observer: eso`
    # keeps its state, so the new law compensates the disturbance from the next sample on.
    # Loop: the PID on the loading model T'' = K1 u - K2 T' - K3 T + d, one period of delay.
    from elsd.control import S_ESO
    K1, K2, K3 = MODEL[:3]
    d = 3000.0
    doc = yaml.safe_load(default_gain_path("pid_gwo", nominal=True).read_text())     # no switches
    doc["observer"] = "eso"
    for name, value in {"Kp": 0.05, "Ki": 1.0, "Kd": 0.001}.items():   # settles on this model
        doc["gains"][name]["value"] = value
    path = tmp_path / "pid_eso.yaml"
    path.write_text(yaml.safe_dump(doc))
    prepared = prepare(path, "pid", MODEL, PARAMS.U_d_max, DT)
    old = Controller("pid", prepared.gain_file.gains, MODEL, PARAMS.U_d_max, DT)
    T = dT = applied = 0.0
    for _ in range(1000):
        u = old.step(T, 50.0, 0.0, 0.0)
        for _ in range(10):
            dT += (K1 * applied - K2 * dT - K3 * T + d) * DT / 10
            T += dT * DT / 10
        applied = u
    new = Controller("pid", prepared.gain_file.gains, MODEL, PARAMS.U_d_max, DT)
    new.state[:] = old.state
    swap(new, prepared.coef, error=50.0 - T, dt_ref=0.0)
    assert np.array_equal(new.state, old.state)          # same gains: nothing shifted, nothing reset
    u_old, u_new = old.step(T, 50.0, 0.0, 0.0), new.step(T, 50.0, 0.0, 0.0)
    estimate = new.state[S_ESO + 2]
    assert abs(estimate - d) < 0.01 * d
    assert u_new - u_old == pytest.approx(-estimate / K1, rel=1e-9)
