"""Robust tuning: the risk measures, the cost over a scenario set x corners, the K1-margin
constraint, and `elsd tune --set/--risk` with the provenance it writes."""
from dataclasses import replace

import numpy as np
import pytest

from elsd.cli import main
from elsd.gains import RISK_MEASURES, default_gain_path, load_gain_file
from elsd.sim.engine import SimSetup, simulate_fast
from elsd.scenario import get_scenario
from elsd.tune import robust
from elsd.sim.corners import corners
from elsd.sim.margin import RATED_SCENARIOS, instability
from elsd.tune.robust import RISKS, RobustCost, ScenarioSet, risk
from elsd.tune.tuner import gain_file_cost, tune_robust
from plant_emulator.params import load_params
from tests.support.issue11_gains import issue11_pid, issue11_stsmc

P = load_params()
STSMC = load_gain_file(default_gain_path("stsmc_gwo", nominal=True)).gains
TINY = ScenarioSet("tiny", "two short sines on two corners", ("rated-sine-1hz", "rated-sine-5hz"),
                   ("nominal", "J_d x0.7"), margin_scenario="rated-sine-1hz", duration_s=1.0)


def test_the_risk_measures_are_the_ones_a_gain_file_may_name():
    assert tuple(RISKS) == RISK_MEASURES


def test_worst_is_the_largest_run_cost_and_mean_plus_2std_uses_the_population_std():
    costs = np.array([[1.0, 4.0], [3.0, 4.0], [8.0, 4.0]])     # 3 runs x 2 gain vectors
    np.testing.assert_array_equal(risk(costs, "worst"), [8.0, 4.0])
    sigma = np.sqrt(((1 - 4) ** 2 + (3 - 4) ** 2 + (8 - 4) ** 2) / 3)
    np.testing.assert_allclose(risk(costs, "mean+2std"), [4.0 + 2 * sigma, 4.0], rtol=1e-15)


def test_the_robust_cost_is_the_risk_over_every_scenario_on_every_corner():
    pack = np.array([[STSMC[n] for n in ("q", "Y1", "Y2")], [100.0, 0.01, 10.0]])
    # margin 1: the loop must be stable on the nominal plant (today's STSMC has a K1 margin < 2)
    cost = RobustCost(P, "stsmc", replace(TINY, k1_margin=1.0), "worst")
    plants = corners(P)
    assert [(c.scenario, c.corner) for c in cost.cases] == [(s, c) for s in TINY.scenarios for c in TINY.corners]
    # each run: the corner plant under a controller designed for the nominal one
    expected = np.array([[simulate_fast(SimSetup(get_scenario(c.scenario).with_(duration_s=1.0), P).on(plants[c.corner]),
                                        "stsmc", gains).cost for gains in pack] for c in cost.cases])
    assert np.all(expected[1] != expected[0])                 # the corner is another plant
    np.testing.assert_allclose(cost.runs(pack), expected, rtol=1e-12)
    # the second gain vector trips on one run (5 Hz, nominal): infeasible, whatever the others cost
    assert np.all(np.isfinite(expected[:, 0])) and np.isinf(expected[:, 1]).sum() == 1
    assert np.isfinite(expected[:, 1]).sum() == 3
    assert cost(pack)[0] == pytest.approx(expected[:, 0].max(), rel=1e-12) and cost.feasible(cost(pack)[0])
    assert not cost.feasible(cost(pack)[1])


@pytest.mark.parametrize("measure", RISK_MEASURES)
def test_an_infeasible_vector_ranks_after_every_feasible_one_by_the_share_of_runs_it_lost(measure):
    cost = RobustCost(P, "stsmc", TINY, measure)
    # an untripped run's |e| stays below the torque limit + max |T_ref|: IAE <= 250 N.m x 1 s
    bound = max(P.torque_limit_nm() + np.max(np.abs(c.sig[2])) for c in cost.cases) * 1.0
    assert cost.infeasible_floor == pytest.approx(2 * bound)
    pack = np.array([[100.0, 0.01, 10.0], [1000.0, 15.0, 30.0]])      # trips once; trips everywhere
    lost = []
    for gains in pack:
        # the runs in order up to the first trip: its share cut off; the runs after it and the
        # margin test are not made, and count as lost
        shares = []
        for c in cost.cases:
            run = simulate_fast(c.setup, "stsmc", gains, sig=c.sig)
            shares.append(1 - run.trip_sample / c.sig.shape[1] if run.tripped else 0.0)
            if run.tripped:
                break
        lost.append((sum(shares) + len(cost.cases) - len(shares) + 1) / (len(cost.cases) + 1))
    assert 0 < lost[0] < lost[1] <= 1
    np.testing.assert_allclose(cost(pack), cost.infeasible_floor * (1 + np.array(lost)), rtol=1e-12)


def test_a_gain_vector_that_loses_the_k1_margin_is_infeasible():
    # today's GWO-PID has a gain margin of about 1.14 on K1: every run of the set passes, the
    # margin scan's test at K1 x 2 fails; the ZN-PID keeps the margin
    nominal = replace(TINY, corners=("nominal",))
    pid = [load_gain_file(default_gain_path("pid_gwo", nominal=True)).gains[n] for n in ("Kp", "Ki", "Kd")]
    cost = RobustCost(P, "pid", nominal, "worst")
    assert np.all(np.isfinite(cost.runs([pid]))) and not cost.margin_kept([pid])[0]
    assert instability(cost.margin_setup, "pid", pid, 2.0) is not None
    assert cost([pid])[0] == pytest.approx(cost.infeasible_floor * (1 + 1 / (len(cost.cases) + 1)))
    assert np.isfinite(RobustCost(P, "pid", replace(nominal, k1_margin=1.0), "worst")([pid])[0])
    zn = [load_gain_file(default_gain_path("pid_zn")).gains[n] for n in ("Kp", "Ki", "Kd")]
    assert cost.margin_kept([zn])[0] and cost.feasible(cost([zn])[0])


def test_the_robust_tune_writes_its_provenance_and_its_cost_is_reproducible():
    result = tune_robust(P, "stsmc", TINY, "mean+2std", agents=6, iterations=3, seed=2,
                         bounds={"q": (1e-4, 1000.0)})
    gf = result.gain_file
    assert gf.scenario == "tiny" and gf.robust.set == "tiny" and gf.robust.risk == "mean+2std"
    assert gf.robust.scenarios == TINY.scenarios and gf.robust.corners == TINY.corners
    assert gf.robust.k1_margin == 2.0
    pack = [[gf.gains[n] for n in ("q", "Y1", "Y2")]]
    assert RobustCost(P, "stsmc", TINY, "mean+2std")(pack)[0] == pytest.approx(gf.cost_value, rel=1e-12)


def test_tune_set_writes_a_robust_gain_file_whose_cost_recomputes(tmp_path):
    out = tmp_path / "r.yaml"
    assert main(["tune", "--controller", "stsmc", "--set", "robust", "--risk", "mean+2std", "--agents", "4",
                 "--iterations", "1", "--seed", "4", "--bounds", "q=100:400,Y1=0.003:0.01,Y2=1:3", "--compensation", "motion", "--observer", "eso",
                 "--quiet", "--out", str(out)]) == 0
    gf = load_gain_file(out, expect_controller="stsmc")
    assert gf.scenario == "robust" and gf.robust.risk == "mean+2std"
    assert gf.robust.scenarios == robust.SCENARIO_SETS["robust"].scenarios
    assert (gf.compensation, gf.observer) == ("motion", "eso") and gf.observer_bandwidth_hz > 0
    # recomputed with the file's switches: without them the cost would differ
    assert gain_file_cost(gf, P) == pytest.approx(gf.cost_value, rel=1e-12)
    assert gain_file_cost(replace(gf, compensation="none"), P) != pytest.approx(gf.cost_value, rel=1e-3)


def test_a_robust_tune_compares_with_the_shipped_file_through_its_own_set(tmp_path, capsys):
    shipped = load_gain_file(default_gain_path("stsmc_gwo"))
    assert shipped.robust is not None and shipped.robust.risk == "worst"
    out = tmp_path / "r.yaml"
    assert main(["tune", "--controller", "stsmc", "--set", "robust-margin", "--agents", "3", "--iterations", "1",
                 "--seed", "4", "--compensation", "motion", "--observer", "eso", "--filter", "none",
                 "--bounds", "q=15:20,Y1=0.04:0.06,Y2=0.05:0.07", "--quiet", "--out", str(out)]) == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    # the shipped gains evaluated now, with their switches, through the same set and risk
    assert f"(stsmc_gwo.yaml: IAE {shipped.cost_value:.4g} evaluated now" in last, last
    assert main(["tune", "--controller", "stsmc", "--set", "robust-margin", "--risk", "mean+2std", "--agents", "3",
                 "--iterations", "1", "--seed", "4", "--compensation", "motion", "--observer", "eso", "--filter", "none",
                 "--bounds", "q=15:20,Y1=0.04:0.06,Y2=0.05:0.07", "--quiet", "--out", str(out)]) == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert last == "no shipped gain file for stsmc (gwo) on robust-margin with risk mean+2std to compare with"


@pytest.mark.parametrize("argv,message", [
    (["--set", "robustest"], "--set robustest: unknown scenario set (sets: robust, robust-1hz, robust-joint, robust-margin, robust-margin-stable)"),
    (["--set", "robust", "--risk", "cvar"], "--risk cvar: unknown risk measure (one of worst, mean+2std)"),
    (["--risk", "worst"], "--risk applies to a robust tune only"),
    (["--set", "robust", "--scenario", "rated-sine-5hz"], "drop --scenario"),
    (["--set", "robust", "--method", "zn"], "drop --method zn"),
    (["--method", "zn", "--compensation", "motion"], "drop --compensation, --observer and --filter"),
    (["--set", "robust", "--agents", "3", "--iterations", "1", "--bounds", "Kp=10:25", "--quiet"],
     "no gain vector tried keeps every run untripped and the K1 margin 2; widen --bounds"),
])
def test_tune_set_and_risk_reject_bad_values_with_one_line_and_exit_2(tmp_path, capsys, argv, message):
    out = tmp_path / "x.yaml"
    assert main(["tune", "--controller", "pid", *argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
    assert not out.exists()


def test_a_trip_in_a_guard_makes_the_gain_vector_infeasible():
    # the Ziegler-Nichols PID overshoots the 100 N.m step past the 150 N.m torque limit
    # (tests/unit/test_protections.py) and runs the set's short sines; the step is a guard of the
    # set, not one of its runs. (The nominal GWO-PID did until issue 19: the motor's current
    # limit now holds its step's overshoot below the torque limit.)
    guarded = replace(TINY, corners=("nominal",), guards=("rated-step",), k1_margin=1.0)
    pid = [load_gain_file(default_gain_path("pid_zn")).gains[n] for n in ("Kp", "Ki", "Kd")]
    cost = RobustCost(P, "pid", guarded)
    assert np.all(np.isfinite(cost.runs([pid])))
    assert not cost.feasible(cost([pid])[0])
    assert cost.feasible(RobustCost(P, "pid", replace(guarded, guards=()))([pid])[0])


def test_the_report_prints_every_run_of_the_set_and_the_margin(capsys):
    assert robust.main([str(default_gain_path("pid_zn"))]) == 0
    out = capsys.readouterr().out
    for scenario in (*robust.SCENARIO_SETS["robust"].scenarios, "rated-step (guard)"):
        assert f"| {scenario} |" in out
    assert "| scenario | nominal | J_d x0.7 |" in out and "gain margin on K1 (the minimum over the rated scenarios" in out
    assert "tripped: overspeed" in out or "tripped: overtorque" in out     # today's ZN-PID at 10 Hz


def test_the_report_refuses_a_bad_gain_file_with_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("schema: els-gains/1\n")
    assert robust.main([str(bad)]) == 2
    err = capsys.readouterr().err
    assert str(bad) in err and err.count("\n") == 1


def _shipped(name):
    gf = load_gain_file(default_gain_path(name))
    return gf, [gf.gains[n] for n in ("Kp", "Ki", "Kd")] if gf.controller == "pid" else \
        [gf.gains[n] for n in ("q", "Y1", "Y2")]


def test_the_reported_margin_is_the_minimum_over_every_rated_scenario():
    """issue 19: the shipped GWO-PID's reported margin was 2.02, its 4 s 1 Hz run's; it goes
    unstable at K1 x 1.95 on the rated 10 Hz sine (10 s): the report now says so and names it
    (issue 11's file; the shipped margin tune holds 3)."""
    gf = issue11_pid()
    r = robust.evaluate(P, gf)
    assert r["gain_margin_k1"] < 2.0
    assert r["gain_margin_scenario"] in ("rated-sine-5hz", "rated-sine-10hz", "rated-chirp")
    assert r["gain_margin_text"].startswith(f"{r['gain_margin_k1']:.3g} ({r['gain_margin_scenario']}")


def test_a_set_with_margin_scenarios_holds_the_margin_on_every_one_of_them():
    # issue 11's GWO-PID keeps K1 x 2 on the 4 s 1 Hz run (the robust set's margin test) but
    # not on the rated 10 Hz sine run for 10 s
    gf = issue11_pid()
    pid = [gf.gains[n] for n in ("Kp", "Ki", "Kd")]
    one = replace(TINY, corners=("nominal",))
    every = replace(one, margin_scenarios=("rated-sine-1hz", "rated-sine-10hz"), margin_duration_s=10.0)
    old = RobustCost(P, "pid", one, options=gf.options)
    new = RobustCost(P, "pid", every, options=gf.options)
    assert len(old.margin_setups) == 1 and old.margin_setups[0].scenario.duration_s == 4.0
    assert [s.scenario.name for s in new.margin_setups] == ["rated-sine-1hz", "rated-sine-10hz"]
    assert all(s.scenario.duration_s == 10.0 for s in new.margin_setups)
    assert old.margin_kept([pid])[0] and old.feasible(old([pid])[0])
    assert not new.margin_kept([pid])[0] and not new.feasible(new([pid])[0])
    assert new.margin_kept([pid], )[0] == all(instability(s, "pid", pid, 2.0) is None for s in new.margin_setups)


def test_the_joint_set_runs_single_joint_and_monte_carlo_plants_and_the_margin_on_every_rated_scenario():
    from elsd.sim.corners import joint_corners, monte_carlo
    from elsd.sim.margin import RATED_SCENARIOS
    cost = RobustCost(P, "stsmc", "robust-joint")
    plants = list(dict.fromkeys(c.corner for c in cost.cases))
    assert plants == [*corners(P), *joint_corners(P, 0.3), *monte_carlo(P, 8, 1, 0.3)]
    assert len(cost.cases) == 4 * 32 and cost.provenance().corners == tuple(plants)
    assert tuple(s.scenario.name for s in cost.margin_setups) == RATED_SCENARIOS
    assert all(s.scenario.duration_s >= 10.0 and s.params == P for s in cost.margin_setups)
    assert "16 joint corners" in cost.corner_text() and "8 Monte Carlo plants" in cost.corner_text()
    # what `elsd tune --set robust-joint` prints on its corners line before the tune starts
    from elsd.tune.robust import SCENARIO_SETS, corners_at
    assert corners_at(P, {}, "file", scenario_set=SCENARIO_SETS["robust-joint"]) == cost.corner_text()
    assert corners_at(P, {}, "file", scenario_set=SCENARIO_SETS["robust"]) == corners_at(P, {}, "file")


def test_screening_runs_the_strongest_plants_first_and_keeps_a_feasible_vectors_cost():
    from elsd.sim.corners import k1_factor
    gf, stsmc = _shipped("stsmc_gwo")
    small = replace(TINY, corners=("nominal", "K_d x1.3", "J_d x0.7", "K_s x0.7"), k1_margin=1.0)
    plain = RobustCost(P, "stsmc", small, options=gf.options)
    screened = RobustCost(P, "stsmc", replace(small, screen=True), options=gf.options)
    k1 = [k1_factor(P, screened.cases[i].setup.params) for i in screened.run_order]
    assert k1 == sorted(k1, reverse=True) and k1[0] == pytest.approx(1 / 0.7)
    assert plain.run_order == list(range(len(plain.cases)))
    pack = np.array([stsmc, [1000.0, 15.0, 30.0]])
    a, b = plain(pack), screened(pack)
    assert plain.feasible(a[0]) and a[0] == pytest.approx(b[0], rel=1e-12)
    assert not plain.feasible(a[1]) and not screened.feasible(b[1])


def test_the_leader_screen_gives_exact_costs_below_its_bound_and_a_bound_above_it(monkeypatch):
    from elsd.sim.margin import run_jobs
    gf, stsmc = _shipped("stsmc_gwo")
    small = replace(TINY, k1_margin=1.0)
    cost = RobustCost(P, "stsmc", small, options=gf.options)
    cost.wave_runs = 1          # one case at a time: no run the order would skip
    pack = np.array([stsmc, [300.0, 0.004, 0.017], [30.0, 0.001, 0.3], [1000.0, 15.0, 30.0]])
    exact = cost(pack)
    above = float(np.sort(exact)[1])            # between the best and the rest
    made = []

    def counted(runs, *args, **kwargs):
        runs = list(runs)
        made.extend(tuple(g) for _, g, _ in runs)
        return run_jobs(runs, *args, **kwargs)

    monkeypatch.setattr(robust, "run_jobs", counted)
    screened = cost(pack, above=above)
    for e, s in zip(exact, screened):
        if e < above:
            assert s == e                       # a vector that may lead: its exact cost
        elif cost.feasible(e):
            assert above <= s <= e              # one that cannot: a bound, still not below `above`
        else:
            # an infeasible one: not below `above` (with three feasible leaders its share lost
            # does not rank it: its checks come cheapest-to-fail first, the margin after the guards)
            assert s >= above
    # its first run (the case the feasible vectors seen cost most on) already cost more: not run further
    assert made.count(tuple(pack[2])) == 1 < len(cost.cases)
    assert np.array_equal(cost(pack, above=np.inf), exact)


@pytest.mark.parametrize("measure", RISK_MEASURES)
def test_a_screened_tune_is_the_same_tune(measure, monkeypatch):
    import elsd.tune.tuner as tuner
    kwargs = dict(agents=6, iterations=4, seed=5, bounds={"q": (1e-4, 1000.0)})
    small = replace(TINY, k1_margin=1.0)
    screened = tune_robust(P, "stsmc", small, measure, **kwargs)
    monkeypatch.setattr(tuner, "LeaderScreen", lambda cost: cost)
    plain = tune_robust(P, "stsmc", small, measure, **kwargs)
    assert np.array_equal(screened.history, plain.history) and screened.gain_file.gains == plain.gain_file.gains
    assert np.isfinite(screened.history[-1]) and screened.feasible[-1]


def test_a_tune_on_joint_corners_and_a_monte_carlo_sample_writes_a_file_whose_cost_recomputes(tmp_path, monkeypatch):
    from elsd.gains import write_gain_file
    from elsd.tune.robust import MonteCarlo
    joint = ScenarioSet("joint-tiny", "the 1 Hz sine, 1 s, on the nominal plant, the joint +-20 % corners "
                        "and 3 Monte Carlo plants", ("rated-sine-1hz",), ("nominal",), margin_scenario="rated-sine-1hz",
                        duration_s=1.0, k1_margin=1.0, joint=(0.2,), monte_carlo=MonteCarlo(3, 4, 0.2), screen=True)
    monkeypatch.setitem(robust.SCENARIO_SETS, joint.name, joint)        # for gain_file_cost
    result = tune_robust(P, "stsmc", joint, agents=4, iterations=2, seed=3, bounds={"q": (1e-4, 1000.0)})
    gf = result.gain_file
    assert len(gf.robust.corners) == 1 + 16 + 3 and gf.robust.corners[-1] == "mc4-2"
    assert "J_d x0.8 K_s x1.2 K_d x1.2 J_a x0.8" in gf.robust.corners
    write_gain_file(tmp_path / "g.yaml", gf)
    back = load_gain_file(tmp_path / "g.yaml")
    assert back.robust.corners == gf.robust.corners
    assert gain_file_cost(back, P) == pytest.approx(gf.cost_value, rel=1e-12)


def test_a_tune_with_a_law_option_writes_it_into_its_gain_file(tmp_path):
    # the tuner's file carried no law options (the MARGIN branch's finding): a file tuned with a
    # boundary layer must run with it, or its cost is another law's
    from elsd.control import ControlOptions
    from elsd.gains import write_gain_file
    from elsd.tune.tuner import tune_robust
    options = ControlOptions("motion", "eso", law_options=(("boundary_layer_nm_s", 1000.0),))
    gf = tune_robust(P, "stsmc", TINY, agents=3, iterations=1, seed=2, options=options).gain_file
    assert gf.law_options == {"boundary_layer_nm_s": 1000.0}
    write_gain_file(tmp_path / "b.yaml", gf)
    back = load_gain_file(tmp_path / "b.yaml")
    assert back.options.law_options == options.law_options


# issue 19 (speed): the runs of a pack in waves over cases x vectors (elsd.sim.margin run_jobs),
# the margin tests batched (stable_pack), the cheapest-to-fail checks first once three feasible
# vectors lead. A small set whose margin is held on two 10 s scenarios; the pack holds a vector
# stable on the first margin scenario and unstable on the second, one unstable on both, one
# that trips a run, and feasible ones.
MARGIN_PAIR = ScenarioSet("pair", "two 1 s sines on three plants, the margin x 3 on two 10 s scenarios",
                          ("rated-sine-1hz", "rated-sine-10hz"), ("nominal", "K_d x1.3", "J_d x0.7"),
                          margin_scenario="rated-chirp", guards=("rated-step",), duration_s=1.0, k1_margin=3.0,
                          margin_duration_s=10.0, margin_scenarios=("rated-chirp", "rated-sine-10hz"), screen=True)


def _margin_pack():
    gf = load_gain_file(default_gain_path("stsmc_gwo"))        # the margin tune (robust-margin)
    g0 = np.array([gf.gains[n] for n in ("q", "Y1", "Y2")])
    return gf, np.array([g0, g0 * [1, 2, 1], g0 * [3, 1, 1], g0 * [1, 0.5, 0.5], [1000.0, 15.0, 30.0],
                         g0 * [0.5, 1, 1], g0 * [1, 1.5, 1]])


def _one_at_a_time(cost, pack):
    """The cost as it was made before the waves: each case in the set's order for the vectors
    not tripped yet, one vector at a time (simulate_fast), then the margin scan's instability on
    every margin scenario for the vectors that passed every run."""
    cases = (*cost.guard_cases, *cost.cases)
    order = [*range(len(cost.guard_cases)), *(len(cost.guard_cases) + i for i in cost.run_order)]
    out = []
    for gains in pack:
        lost, runs = np.ones(len(cases) + 1), np.zeros(len(cost.cases))
        for i in order:
            run = simulate_fast(cases[i].setup, cost.controller, gains, cost.metric, cases[i].sig)
            lost[i] = 1 - run.trip_sample / cases[i].sig.shape[1] if run.tripped else 0.0
            if run.tripped:
                break
            if i >= len(cost.guard_cases):
                runs[i - len(cost.guard_cases)] = run.cost
        else:
            if all(instability(s, cost.controller, gains, cost.set.k1_margin) is None for s in cost.margin_setups):
                out.append(runs.max())
                continue
        out.append(cost.infeasible_floor * (1 + lost.mean()))
    return np.array(out)


def test_run_jobs_gives_the_engines_costs_and_traces_for_runs_of_several_setups_at_once():
    from elsd.sim.margin import run_jobs
    gf, pack = _margin_pack()
    cost = RobustCost(P, "stsmc", MARGIN_PAIR, options=gf.options)
    cases = (*cost.guard_cases, *cost.cases)     # a 3 s guard and 1 s cases: runs of two lengths
    batch, traces = run_jobs([(c.setup, g, c.sig) for c in cases for g in pack], "stsmc", record=True)
    j = 0
    for c in cases:
        for g in pack:
            run = simulate_fast(c.setup, "stsmc", g, sig=c.sig)
            assert batch.costs[j] == run.cost and batch.trips[j] == run.trip
            assert np.array_equal(traces[j][:, :run.trace.shape[1]], run.trace)
            j += 1
    assert np.isinf(batch.costs).any() and np.isfinite(batch.costs).any()


def test_the_batched_margin_test_judges_every_vector_as_the_scan_does():
    from elsd.sim.margin import stable_pack
    gf, pack = _margin_pack()
    cost = RobustCost(P, "stsmc", MARGIN_PAIR, options=gf.options)
    verdicts = [[instability(s, "stsmc", g, 3.0) for s in cost.margin_setups] for g in pack]
    expected = np.array([all(v is None for v in per) for per in verdicts])
    assert any(per[0] is None and per[1] is not None for per in verdicts)    # passes one, not the other
    assert expected.any() and not expected.all()
    for wave in (1, 4, 64):     # one run at a time, a few, every run at once
        assert np.array_equal(stable_pack(cost.margin_setups, "stsmc", pack, 3.0, wave), expected)


def test_the_batched_screened_cost_is_the_one_case_at_a_time_cost():
    gf, pack = _margin_pack()
    cost = RobustCost(P, "stsmc", MARGIN_PAIR, options=gf.options)
    ref = _one_at_a_time(cost, pack)
    assert cost.feasible(ref[0]) and not cost.feasible(ref[2]) and not cost.feasible(ref[4])
    for wave in (1, 8, 64):
        cost.wave_runs = wave
        assert np.array_equal(cost(pack), ref)          # above = inf: every cost exact, every lost share
    # three feasible leaders below the floor: the margin's first scenario comes after the guard and
    # the cases in the order of their costs; a vector that may lead keeps its exact cost, one that
    # cannot gets a cost at or above `above`
    above = float(np.sort(ref)[1]) + 0.1
    assert above < cost.infeasible_floor
    for wave in (1, 8, 64):
        cost.wave_runs = wave
        screened = cost(pack, above=above)
        below = ref < above
        assert below.sum() == 2 and np.array_equal(screened[below], ref[below])
        assert np.all(screened[~below] >= above)


def test_the_batched_stability_check_judges_every_vector_as_the_stable_scan_does():
    from elsd.sim.corners import joint_corners, k1_factor
    from elsd.sim.margin import bench_setups, stability, stable_runs
    gf, pack = _margin_pack()
    strongest = max(joint_corners(P, 0.3).values(), key=lambda p: k1_factor(P, p))     # K1 x 2.41
    base = SimSetup(get_scenario("rated-sine-10hz"), P, gf.period_s, options=gf.options)
    setups = bench_setups(base, [strongest])
    assert len(setups) == 6 and all(s.protect and s.params == strongest for s in setups)
    pack = pack[[0, 2, 4]]
    expected = np.array([all(stability(s, "stsmc", g) is None for s in setups) for g in pack])
    assert expected.any() and not expected.all()
    for wave in (1, 64):
        assert np.array_equal(stable_runs(setups, "stsmc", pack, wave), expected)


def test_the_stable_set_checks_every_rated_scenario_on_the_joint_corners_and_the_sample_at_their_envelope():
    from elsd.scenario import on_bench
    from elsd.sim.corners import joint_corners, k1_factor, monte_carlo
    cost = RobustCost(P, "stsmc", "robust-margin-stable")
    plain = RobustCost(P, "stsmc", "robust-margin")
    assert [(c.scenario, c.corner) for c in cost.cases] == [(c.scenario, c.corner) for c in plain.cases]
    # robust-margin checks the same runs on its result only (stable_at_end)
    assert plain.stable_setups == cost.stable_setups and plain.set.stable_at_end and not cost.set.stable_at_end
    plants = [*joint_corners(P, 0.2).values(), *monte_carlo(P, 8, 1, 0.2).values()]
    assert len(cost.stable_setups) == 6 * 24
    k1 = [k1_factor(P, s.params) for s in cost.stable_setups]
    assert k1 == sorted(k1, reverse=True) and sorted(set(k1)) == sorted({k1_factor(P, p) for p in plants})
    for s in cost.stable_setups:
        assert s.protect and s.scenario.duration_s >= 10.0
        assert s.scenario == on_bench(get_scenario(s.scenario.name).with_(duration_s=s.scenario.duration_s), s.params, P)


def test_the_margin_sets_result_is_checked_on_the_joint_corners_and_the_sample_and_a_failure_named():
    """robust-margin checks the tune's result on the 144 runs of robust-margin-stable: the shipped
    file passes them; issue 11's STSMC holds its limit cycle on the K1 x 1.8 joint corner."""
    cost = RobustCost(P, "stsmc", "robust-margin", options=load_gain_file(default_gain_path("stsmc_gwo")).options)
    assert len(cost.stable_labels) == len(cost.stable_setups) == 6 * 24
    assert cost.stable_labels[0].startswith("J_d x0.8 K_s x1.2 K_d x1.2 J_a x0.8 / ")      # K1 x 1.8 first
    assert {label.split(" / ")[1] for label in cost.stable_labels} == set(RATED_SCENARIOS)
    shipped = load_gain_file(default_gain_path("stsmc_gwo"))
    assert cost.unstable_on(np.array([shipped.gains[n] for n in ("q", "Y1", "Y2")])) is None
    old = issue11_stsmc()
    why = RobustCost(P, "stsmc", "robust-margin", options=old.options).unstable_on(
        np.array([old.gains[n] for n in ("q", "Y1", "Y2")]))
    assert why is not None and why.startswith("J_d x0.8 K_s x1.2 K_d x1.2 J_a x0.8 / ") and "limit cycle" in why


def test_a_tune_whose_result_fails_the_end_check_is_refused_and_names_where(monkeypatch):
    """A set with stable_at_end: the tune's best vector unstable on a checked plant is refused in
    one line that names the plant, the scenario and the set that checks every leader."""
    old = issue11_stsmc()
    checked = replace(TINY, name="robust-margin", corners=("nominal",), stable_joint=(0.2,), stable_at_end=True)
    bounds = {n: (v * 0.999, v * 1.001) for n, v in old.gains.items()}
    with pytest.raises(ValueError) as info:
        tune_robust(P, "stsmc", checked, agents=3, iterations=1, seed=1, bounds=bounds, options=old.options)
    message = str(info.value)
    assert "\n" not in message and "the best gain vector is not stable on J_d x0.8 K_s x1.2 K_d x1.2 J_a x0.8 / " in message
    assert "--set robust-margin-stable" in message
