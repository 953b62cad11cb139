"""elsd/data/gains/pid_gwo.yaml, the margin tune (issue 19): the robust PID tuned on the set robust-margin
(the K1 margin x 3 held on every rated scenario, 10 s each) with the torque rate by the backward
difference and the reference feed-forward (reference_feedforward: 1, the nominal model's inverse
on the reference). What it claims, checked on the engine: the tune and its law option, its cost
recomputes, the margin on the nominal plant's rated scenarios, the strongest joint +-20 % corner's,
the +-30 % box's stability, and dual-ten at and around 10 Hz on the nominal plant in every window
(docs/measurements/issue19-pid.md)."""
from dataclasses import replace

import pytest

from elsd.control import pid
from elsd.experiments.dense import amplitude_at, dense_point
from elsd.gains import default_gain_path, load_gain_file
from elsd.scenario import get_scenario, on_bench, rated_sine
from elsd.sim.corners import joint_corners, k1_factor
from elsd.sim.engine import SimSetup
from elsd.sim.margin import RATED_SCENARIOS, instability, rated_setups, stability
from elsd.tune.robust import SCENARIO_SETS
from elsd.tune.tuner import gain_file_cost
from plant_emulator.params import load_params

P = load_params()
GF = load_gain_file(default_gain_path("pid_gwo"), expect_controller="pid")


def base(plant=P, options=None):
    return SimSetup(get_scenario(RATED_SCENARIOS[0]), P, GF.period_s, options=options or GF.options,
                    command=GF.command_quantity).on(plant)


def test_the_file_is_the_robust_margin_tune_with_the_feedforward_and_its_cost_recomputes():
    assert GF.scenario == "robust-margin" and GF.robust.set == "robust-margin" and GF.robust.risk == "worst"
    assert (GF.compensation, GF.observer, GF.filter) == ("motion", "eso", "none")
    assert GF.robust.k1_margin == SCENARIO_SETS["robust-margin"].k1_margin == 3.0
    # the law option loads into the options the engine and the daemon run
    assert GF.law_options == {pid.REFERENCE_FEEDFORWARD: 1.0}
    assert GF.options.law_options == ((pid.REFERENCE_FEEDFORWARD, 1.0),)
    assert gain_file_cost(GF, P) == pytest.approx(GF.cost_value, rel=1e-12)


def test_its_margin_on_every_rated_scenario_of_the_nominal_plant_is_at_least_2_and_holds_x3():
    setups = rated_setups(base())
    assert tuple(setups) == RATED_SCENARIOS and all(s.scenario.duration_s >= 10.0 for s in setups.values())
    assert all(instability(s, GF.controller, GF.gains, 2.0) is None for s in setups.values())
    assert all(instability(s, GF.controller, GF.gains, 3.0) is None for s in setups.values())


def test_it_keeps_k1_x1_5_on_the_strongest_joint_corner_of_the_20_percent_box():
    corners = joint_corners(P, 0.2)
    strongest = max(corners.values(), key=lambda p: k1_factor(P, p))
    assert k1_factor(P, strongest) == pytest.approx(1.8)
    assert all(instability(s, GF.controller, GF.gains, 1.5) is None for s in rated_setups(base(strongest)).values())


def test_every_joint_corner_of_the_30_percent_box_is_stable_on_every_rated_scenario():
    # as `python -m elsd.sim.margin FILE --stable 0.3` runs them: protections on, each corner's
    # sines at its own envelope (the shipped pid_gwo.yaml: 84 of 96)
    bad = []
    for name, plant in joint_corners(P, 0.3).items():
        for sc, setup in rated_setups(base(plant)).items():
            why = stability(replace(setup, scenario=on_bench(setup.scenario, plant, P)), GF.controller, GF.gains)
            if why is not None:
                bad.append(f"{name} / {sc}: {why}")
    assert bad == []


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
