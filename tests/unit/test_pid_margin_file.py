"""elsd/data/gains/pid_gwo.yaml, the margin tune (issue 19) with the reference feed-forward
(reference_feedforward: 1, the nominal model's inverse on the reference). What only it claims,
checked on the engine: its law option, and dual-ten at and around 10 Hz on the nominal plant in
every window, which the same gains without the feed-forward miss (docs/measurements/issue19-pid.md;
the margins both shipped margin tunes hold: test_margin_file.py)."""
from dataclasses import replace

import pytest

from elsd.control import pid
from elsd.experiments.dense import amplitude_at, dense_point
from elsd.gains import default_gain_path, load_gain_file
from elsd.scenario import rated_sine
from elsd.sim.engine import SimSetup
from plant_emulator.params import load_params

P = load_params()
GF = load_gain_file(default_gain_path("pid_gwo"), expect_controller="pid")


def test_the_file_runs_the_reference_feedforward():
    # the law option loads into the options the engine and the daemon run
    assert GF.law_options == {pid.REFERENCE_FEEDFORWARD: 1.0}
    assert GF.options.law_options == ((pid.REFERENCE_FEEDFORWARD, 1.0),)


def _dense(f_hz, options):
    a = amplitude_at(P, f_hz)
    setup = SimSetup(rated_sine(f_hz, a, 20.0), P, GF.period_s, options=options, command=GF.command_quantity)
    point, _ = dense_point(setup, GF.controller, GF.gains, f_hz, a)
    return point


@pytest.mark.parametrize("f_hz", [9.9, 9.95, 10.0, 10.05])
def test_on_the_nominal_plant_it_passes_dual_ten_in_every_window_around_10_hz(f_hz):
    point = _dense(f_hz, GF.options)
    assert point["passes"] and point["failing_windows"] == 0 and "tripped" not in point, point


def test_without_the_feedforward_the_same_gains_fail_dual_ten_at_10_hz():
    # the feed-forward carries the 10 Hz tracking, not the feedback's gain (the margin is the
    # feedback's): with it off the same gains miss by amplitude or phase
    point = _dense(10.0, replace(GF.options, law_options=()))
    assert not point["passes"], point
