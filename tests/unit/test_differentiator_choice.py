"""What the choice of torque differentiator rests on, measured on the signals and sensor models of
tests/support/differentiators.py (tests/bench/bench_differentiator.py prints the full table)."""
import math

import numpy as np
import pytest

from tests.support.differentiators import (
    DT, L_ENVELOPE, LAMBDA0, SVF_BANDWIDTHS_HZ, TRANSIENT_S, estimators, evaluate, measure,
    measure_all, signals, worst_case,
)

SIGNALS = {s.name: s for s in signals()}
ESTIMATORS = {e.name: e for e in estimators()}
SINE_1HZ, SINE_5HZ = SIGNALS["sine 1 Hz"], SIGNALS["sine 5 Hz"]


def estimate(name, signal, sensor="clean"):
    est = ESTIMATORS[name]
    x = measure(sensor, signal)
    out = np.empty_like(x)
    est.run(est.coefficients(signal.lipschitz), x, out)
    return out


def rms(name, signal, sensor="clean"):
    return evaluate(ESTIMATORS[name], signal, sensor).rms


@pytest.mark.parametrize("bandwidth_hz", SVF_BANDWIDTHS_HZ)
def test_svf_error_on_a_clean_signal_is_a_delay_of_2_over_wf(bandwidth_hz):
    delay_ms = evaluate(ESTIMATORS[f"SVF {bandwidth_hz:.0f} Hz"], SINE_1HZ, "clean").delay_ms
    assert delay_ms == pytest.approx(2e3 / (2 * math.pi * bandwidth_hz), rel=0.05)


@pytest.mark.parametrize("signal", SIGNALS.values(), ids=SIGNALS)
def test_implicit_levant_with_a_deployable_L_is_the_backward_difference_on_clean_samples(signal):
    # once locked (from z1 = 0, within 32 samples), the slope changes by less than
    # lambda0 L dt per sample, so the set-valued sign stays interior
    k0 = int(TRANSIENT_S / DT)
    levant = estimate("Levant implicit L env", signal)[k0:]
    backward = estimate("backward difference", signal)[k0:]
    assert np.allclose(levant, backward, rtol=0.0, atol=1e-6)


def test_explicit_euler_levant_with_a_deployable_L_chatters_on_a_slow_signal():
    # z1 jumps by lambda0 L dt = 434 N.m/s every sample when L must cover 10 Hz at rated torque
    assert LAMBDA0 * L_ENVELOPE * DT > 400.0
    assert rms("Levant euler L env", SINE_1HZ) > 20 * rms("SVF 150 Hz", SINE_1HZ)


@pytest.mark.parametrize("discretization", ["euler", "sub20", "implicit"])
def test_levant_with_L_below_the_bound_on_T_second_derivative_loses_the_derivative(discretization):
    true_rms = np.sqrt(np.mean(SINE_5HZ.d_torque ** 2))
    assert rms(f"Levant {discretization} L x0.3", SINE_5HZ) > 0.5 * true_rms


def test_at_5hz_with_0p01_nm_noise_the_svf_lag_costs_more_than_levant_or_backward_noise():
    # the question: here the 150 Hz SVF is lag-limited (2.1 ms), not noise-limited
    svf = rms("SVF 150 Hz", SINE_5HZ, "noise 0.01 N.m")
    assert svf == pytest.approx(rms("SVF 150 Hz", SINE_5HZ, "clean"), rel=0.01)
    assert svf > 2 * rms("backward difference", SINE_5HZ, "noise 0.01 N.m")
    assert svf > 2 * rms("Levant sub20 L x1", SINE_5HZ, "noise 0.01 N.m")


def test_at_1hz_with_0p05_nm_noise_the_svf_beats_backward_difference_and_deployable_levant():
    svf = rms("SVF 150 Hz", SINE_1HZ, "noise 0.05 N.m")
    for other in ("backward difference", "Levant implicit L env", "Levant sub20 L env"):
        assert svf < 0.5 * rms(other, SINE_1HZ, "noise 0.05 N.m")


def test_svf_at_250hz_has_the_lowest_worst_case_error_over_the_sensor_conditions():
    deployable = [e for e in ESTIMATORS.values() if e.deployable]
    sigs = list(SIGNALS.values())
    worst = worst_case(measure_all(deployable, sigs), sigs, [e.name for e in deployable])
    assert min(worst, key=worst.get) == "SVF 250 Hz"
