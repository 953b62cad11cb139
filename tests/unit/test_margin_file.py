"""elsd/data/gains/stsmc_gwo.yaml, the margin tune (issue 19): the robust STSMC tuned on the set
robust-margin (the K1 margin x 3 held on every rated scenario, 10 s each) with the torque rate by
the backward difference. What it claims, checked on the engine: its cost recomputes, the margin
it was tuned to hold, the joint +-20 % box's margin and the +-30 % box's stability, and that the
tune is the CLI's own (docs/measurements/issue19-margin.md, docs/results.md section 14)."""
from dataclasses import replace

import pytest

from elsd.gains import default_gain_path, load_gain_file
from elsd.scenario import get_scenario, on_bench
from elsd.sim.corners import joint_corners, k1_factor
from elsd.sim.engine import SimSetup
from elsd.sim.margin import RATED_SCENARIOS, instability, rated_setups, stability
from elsd.tune.robust import SCENARIO_SETS
from elsd.tune.tuner import gain_file_cost
from plant_emulator.params import load_params

P = load_params()
GF = load_gain_file(default_gain_path("stsmc_gwo"), expect_controller="stsmc")


def base(plant=P):
    return SimSetup(get_scenario(RATED_SCENARIOS[0]), P, GF.period_s, options=GF.options,
                    command=GF.command_quantity).on(plant)


def test_the_file_is_the_robust_margin_tune_and_its_cost_recomputes():
    assert GF.scenario == "robust-margin" and GF.robust.set == "robust-margin" and GF.robust.risk == "worst"
    assert (GF.compensation, GF.observer, GF.filter) == ("motion", "eso", "none")
    assert GF.robust.k1_margin == SCENARIO_SETS["robust-margin"].k1_margin == 3.0
    assert gain_file_cost(GF, P) == pytest.approx(GF.cost_value, rel=1e-12)


def test_it_holds_k1_x3_on_every_rated_scenario_of_the_nominal_plant():
    setups = rated_setups(base())
    assert tuple(setups) == RATED_SCENARIOS and all(s.scenario.duration_s >= 10.0 for s in setups.values())
    assert all(instability(s, GF.controller, GF.gains, 3.0) is None for s in setups.values())


def test_it_keeps_k1_x1_5_on_the_strongest_joint_corner_of_the_20_percent_box():
    corners = joint_corners(P, 0.2)
    strongest = max(corners.values(), key=lambda p: k1_factor(P, p))
    assert k1_factor(P, strongest) == pytest.approx(1.8)
    assert all(instability(s, GF.controller, GF.gains, 1.5) is None for s in rated_setups(base(strongest)).values())


def test_every_joint_corner_of_the_30_percent_box_is_stable_on_every_rated_scenario():
    # as `python -m elsd.sim.margin FILE --stable 0.3` runs them: protections on, each corner's
    # sines at its own envelope; the shipped stsmc_gwo.yaml holds an 84 Hz limit cycle on the
    # K1 x 2.41 corners (test_margin.py)
    bad = []
    for name, plant in joint_corners(P, 0.3).items():
        for sc, setup in rated_setups(base(plant)).items():
            why = stability(replace(setup, scenario=on_bench(setup.scenario, plant, P)), GF.controller, GF.gains)
            if why is not None:
                bad.append(f"{name} / {sc}: {why}")
    assert bad == []
