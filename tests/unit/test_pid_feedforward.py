"""The PID's reference feed-forward (gain-file fields reference_feedforward, feedforward_lead_s):
without it the law of today bit for bit; with it the nominal loading model's inverse on the
reference (advanced by the lead), which acts outside the loop; the fields load, round-trip and
are refused where they do not belong; `elsd tune --law-option` takes them.

docs/measurements/issue19-pid.md has the derivation and the figures.
"""
from __future__ import annotations

import copy
from dataclasses import replace

import numpy as np
import pytest
import yaml

from elsd.cli import main
from elsd.control import Controller, ControlOptions, coefficients
from elsd.control import pid
from elsd.gains import default_gain_path, load_gain_file, write_gain_file
from elsd.schema import ConfigError
from elsd.scenario import get_scenario
from elsd.sim.engine import SimSetup, simulate_fast
from plant_emulator.params import load_params
from tests.support.issue11_gains import issue11_pid

P = load_params()
MODEL = P.loading_model()
K1, K2, K3 = MODEL[:3]
DT = 1e-3
GAINS = {"Kp": 0.2, "Ki": 0.5, "Kd": 1e-3}
FF, LEAD = pid.REFERENCE_FEEDFORWARD, pid.FEEDFORWARD_LEAD
# (torque, T_ref, T_ref', T_ref'') samples the law is stepped on
SAMPLES = [(0.0, 0.0, 0.0, 0.0), (1.0, 3.0, 250.0, -4e4), (2.0, 1.5, -100.0, 7e5), (2.5, 4.0, 500.0, 0.0)]


def _controller(law_options=()):
    return Controller("pid", GAINS, MODEL, 17.5, DT, options=ControlOptions(law_options=law_options))


def _steps(law_options=()):
    c = _controller(law_options)
    return [c.step(*s) for s in SAMPLES], c.state.copy()


def test_without_the_feedforward_the_law_is_todays_bit_for_bit():
    # today's law by hand: u = Kp e + I + Kd (T_ref' - T'_svf), I += Ki e dt (unsaturated here),
    # the same operations in the same order
    c = _controller()
    integral = 0.0
    for torque, t_ref, dt_ref, ddt_ref in SAMPLES:
        u = c.step(torque, t_ref, dt_ref, ddt_ref)
        rate = c.state[pid.S_DIFF_RATE]
        e = t_ref - torque
        assert abs(u) < 17.5                  # unsaturated: the branch of every ordinary sample
        assert u == GAINS["Kp"] * e + integral + GAINS["Kd"] * (dt_ref - rate)
        integral += GAINS["Ki"] * e * DT
        assert c.state[pid.S_INT] == integral
    # the default coefficients hold zeros where the feed-forward's go; w = 0 with a lead is the same law
    coef = coefficients("pid", GAINS, MODEL, 17.5, DT)
    assert np.all(coef[pid.C_FF2:pid.C_FF0 + 1] == 0.0)
    assert np.array_equal(coefficients("pid", GAINS, MODEL, 17.5, DT,
                                       options=ControlOptions(law_options=((LEAD, 0.002),))), coef)
    u0, s0 = _steps()
    u1, s1 = _steps(((FF, 0.0), (LEAD, 0.005)))
    assert u0 == u1 and np.array_equal(s0, s1)


@pytest.mark.parametrize("w, tau", [(1.0, 0.0), (0.5, 0.0), (1.0, 0.0015), (2.0, 0.01)])
def test_the_feedforward_adds_the_model_inverse_on_the_advanced_reference(w, tau):
    u0, s0 = _steps()
    u1, s1 = _steps(((FF, w), (LEAD, tau)))
    for (_, t, dt_ref, ddt_ref), a, b in zip(SAMPLES, u0, u1):
        # T_ref(t + tau) to second order, T_ref'(t + tau) to first, T_ref'' held
        t_ahead = t + tau * dt_ref + 0.5 * tau * tau * ddt_ref
        rate_ahead = dt_ref + tau * ddt_ref
        expected = w * (ddt_ref + K2 * rate_ahead + K3 * t_ahead) / K1
        assert b - a == pytest.approx(expected, rel=1e-9, abs=1e-12)
    # the law's own state (its filter, the integrator) is the same (no saturation on these
    # samples): the feed-forward acts outside the feedback
    assert np.array_equal(s0[:pid.N_STATE], s1[:pid.N_STATE])


def test_the_coefficients_refuse_an_out_of_range_feedforward_or_lead():
    for name, value in ((FF, -0.1), (FF, 2.5), (FF, float("nan")), (LEAD, -1e-3), (LEAD, 0.02)):
        with pytest.raises(ValueError, match=f"{name} must be a number in"):
            coefficients("pid", GAINS, MODEL, 17.5, DT, options=ControlOptions(law_options=((name, value),)))
    with pytest.raises(ValueError, match="reference_feedforward is not an option of the stsmc law"):
        coefficients("stsmc", (10.0, 0.05, 0.05), MODEL, 17.5, DT,
                     options=ControlOptions(law_options=((FF, 1.0),)))


def _tracking_rms(options):
    # issue 11's PID (its gains tuned without the feed-forward, its filter svf)
    gf = issue11_pid()
    setup = SimSetup(get_scenario("rated-sine-10hz"), P, gf.period_s, options=replace(gf.options, **options),
                     command=gf.command_quantity)
    run = simulate_fast(setup, gf.controller, gf.gains)
    assert not run.tripped
    half = run.error[run.error.size // 2:]
    return float(np.sqrt(np.mean(half ** 2)))


def test_on_the_nominal_plant_the_feedforward_takes_most_of_the_10_hz_tracking_error():
    without = _tracking_rms({"law_options": ()})
    with_ff = _tracking_rms({"law_options": ((FF, 1.0),)})
    assert with_ff < 0.2 * without, (without, with_ff)


def _document(**changes):
    doc = copy.deepcopy(yaml.safe_load(default_gain_path("pid_gwo").read_text()))
    doc.update(changes)
    return doc


def _load(tmp_path, doc):
    path = tmp_path / "gains.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return load_gain_file(path)


def test_the_fields_load_round_trip_and_default_to_todays_options(tmp_path):
    # the shipped file runs the feed-forward (issue 19); without the fields, today's options
    bare = _document()
    del bare[FF]
    shipped = _load(tmp_path, bare)
    assert shipped.law_options is None and shipped.options.law_options == ()
    gf = _load(tmp_path, _document(**{FF: 1.0, LEAD: 0.0015}))
    assert gf.options.law_options == ((LEAD, 0.0015), (FF, 1.0))
    assert replace(gf.options, law_options=()) == shipped.options
    write_gain_file(tmp_path / "again.yaml", gf)
    assert load_gain_file(tmp_path / "again.yaml") == gf
    assert _load(tmp_path, _document(**{FF: 0})).options == shipped.options


@pytest.mark.parametrize("value, words", [(-1.0, ["'reference_feedforward' = -1", "[0, 2]"]),
                                          (3.0, ["'reference_feedforward' = 3", "[0, 2]"]),
                                          ("1", ["'reference_feedforward'", "number"])])
def test_the_field_out_of_range_or_not_a_number_is_one_clear_error(tmp_path, value, words):
    with pytest.raises(ConfigError) as info:
        _load(tmp_path, _document(**{FF: value}))
    text = str(info.value)
    assert str(tmp_path / "gains.yaml") in text and "\n" not in text
    assert all(w in text for w in words), text


def test_the_field_is_refused_for_the_stsmc(tmp_path):
    doc = yaml.safe_load(default_gain_path("stsmc_gwo").read_text())
    doc[FF] = 1.0
    with pytest.raises(ConfigError, match="field 'reference_feedforward' is allowed only with controller pid, "
                                          "got controller 'stsmc'"):
        _load(tmp_path, doc)


@pytest.mark.parametrize("argv, words", [
    (["--controller", "pid", "--law-option", "foo=1"], "--law-option foo: not an option of the pid law"),
    (["--controller", "pid", "--law-option", f"{FF}=3"], f"--law-option {FF}=3: must be in [0, 2]"),
    (["--controller", "stsmc", "--law-option", f"{FF}=1"], f"--law-option {FF}: not an option of the stsmc law"),
    (["--controller", "pid", "--law-option", "nonsense"], "expected NAME=VALUE"),
    (["--controller", "pid", "--method", "zn", "--law-option", f"{FF}=1"], "drop --law-option"),
])
def test_tune_refuses_a_bad_law_option_in_one_line(tmp_path, capsys, argv, words):
    with pytest.raises(SystemExit) if "NAME=VALUE" in words else _no_raise():
        code = main(["tune", *argv, "--out", str(tmp_path / "g.yaml")])
        assert code == 2
    err = capsys.readouterr().err
    assert words in err and err.count("\n") == 1, err
    assert not (tmp_path / "g.yaml").exists()


class _no_raise:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False
