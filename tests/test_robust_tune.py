"""Robust tuning: the risk measures, the cost over a scenario set x corners, the K1-margin
constraint, and `elsd tune --set/--risk` with the provenance it writes."""
from dataclasses import replace

import numpy as np
import pytest

from elsd.cli import main
from elsd.gains import RISK_MEASURES, default_gain_path, load_gain_file
from elsd.sim.engine import SimSetup, simulate_fast
from elsd.sim.scenario import get_scenario
from elsd.tune import robust
from elsd.tune.robust import RISKS, RobustCost, ScenarioSet, corner_plants, risk
from elsd.tune.tuner import gain_file_cost, tune_robust
from plant_emulator.params import load_params

P = load_params()
STSMC = load_gain_file(default_gain_path("stsmc_gwo")).gains
TINY = ScenarioSet("tiny", "two short sines", ("rated-sine-1hz", "rated-sine-5hz"), robust.SCENARIO_SETS["robust"].corners,
                   margin_scenario="rated-sine-1hz", duration_s=1.0)


def test_the_risk_measures_are_the_ones_a_gain_file_may_name():
    assert tuple(RISKS) == RISK_MEASURES


def test_worst_is_the_largest_run_cost_and_mean_plus_2std_uses_the_population_std():
    costs = np.array([[1.0, 4.0], [3.0, 4.0], [8.0, 4.0]])     # 3 runs x 2 gain vectors
    np.testing.assert_array_equal(risk(costs, "worst"), [8.0, 4.0])
    sigma = np.sqrt(((1 - 4) ** 2 + (3 - 4) ** 2 + (8 - 4) ** 2) / 3)
    np.testing.assert_allclose(risk(costs, "mean+2std"), [4.0 + 2 * sigma, 4.0], rtol=1e-15)


@pytest.mark.parametrize("measure", RISK_MEASURES)
def test_one_infeasible_run_makes_the_gain_vector_infeasible(measure):
    costs = np.array([[1.0, 2.0, np.inf], [1.0, np.inf, np.inf]])
    np.testing.assert_array_equal(risk(costs, measure)[1:], [np.inf, np.inf])
    assert np.isfinite(risk(costs, measure)[0])


def test_the_robust_cost_is_the_risk_over_every_scenario_on_every_corner():
    pack = np.array([[STSMC[n] for n in ("q", "Y1", "Y2")], [100.0, 0.01, 10.0]])
    cost = RobustCost(P, "stsmc", TINY, "worst")
    plants = corner_plants(P, TINY.corners)
    assert [(c.scenario, c.corner) for c in cost.cases] == [(s, c) for s in TINY.scenarios for c in plants]
    expected = np.array([[simulate_fast(SimSetup(get_scenario(s).with_(duration_s=1.0), plants[c]), "stsmc",
                                        gains).cost for gains in pack] for s, c in
                         ((case.scenario, case.corner) for case in cost.cases)])
    np.testing.assert_allclose(cost.runs(pack), expected, rtol=1e-12)
    np.testing.assert_allclose(cost(pack), expected.max(axis=0), rtol=1e-12)


def test_the_robust_tune_writes_its_provenance_and_its_cost_is_reproducible():
    result = tune_robust(P, "pid", TINY, "mean+2std", agents=4, iterations=2, seed=2)
    gf = result.gain_file
    assert gf.scenario == "tiny" and gf.robust.set == "tiny" and gf.robust.risk == "mean+2std"
    assert gf.robust.scenarios == TINY.scenarios and gf.robust.corners == TINY.corners
    assert gf.robust.k1_margin == 2.0
    pack = [[gf.gains[n] for n in ("Kp", "Ki", "Kd")]]
    assert RobustCost(P, "pid", TINY, "mean+2std")(pack)[0] == pytest.approx(gf.cost_value, rel=1e-12)


def test_tune_set_writes_a_robust_gain_file_whose_cost_recomputes(tmp_path):
    out = tmp_path / "r.yaml"
    assert main(["tune", "--controller", "stsmc", "--set", "robust", "--risk", "mean+2std", "--agents", "3",
                 "--iterations", "1", "--seed", "4", "--compensation", "motion", "--observer", "eso",
                 "--quiet", "--out", str(out)]) == 0
    gf = load_gain_file(out, expect_controller="stsmc")
    assert gf.scenario == "robust" and gf.robust.risk == "mean+2std"
    assert gf.robust.scenarios == robust.SCENARIO_SETS["robust"].scenarios
    assert (gf.compensation, gf.observer) == ("motion", "eso") and gf.observer_bandwidth_hz > 0
    # recomputed with the file's switches: without them the cost would differ
    assert gain_file_cost(gf, P) == pytest.approx(gf.cost_value, rel=1e-12)
    assert gain_file_cost(replace(gf, compensation="none"), P) != pytest.approx(gf.cost_value, rel=1e-3)


@pytest.mark.parametrize("argv,message", [
    (["--set", "robustest"], "--set robustest: unknown scenario set (sets: robust)"),
    (["--set", "robust", "--risk", "cvar"], "--risk cvar: unknown risk measure (one of worst, mean+2std)"),
    (["--risk", "worst"], "--risk applies to a robust tune only"),
    (["--set", "robust", "--scenario", "rated-sine-5hz"], "drop --scenario"),
    (["--set", "robust", "--method", "zn"], "drop --method zn"),
    (["--method", "zn", "--compensation", "motion"], "drop --compensation and --observer"),
])
def test_tune_set_and_risk_reject_bad_values_with_one_line_and_exit_2(tmp_path, capsys, argv, message):
    out = tmp_path / "x.yaml"
    assert main(["tune", "--controller", "pid", *argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
    assert not out.exists()
