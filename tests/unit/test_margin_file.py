"""The shipped margin tunes, elsd/data/gains/stsmc_gwo.yaml and pid_gwo.yaml (issue 19): robust
tunes on the set robust-margin (the K1 margin x 3 held on every rated scenario, 10 s each) with
the torque rate by the backward difference (the PID with its reference feed-forward:
test_pid_margin_file.py). What both claim, checked on the engine: the tune, its cost recomputes,
the margin it was tuned to hold, the joint +-20 % box's margin and the +-30 % box's stability
(docs/measurements/issue19-margin.md, issue19-pid.md, docs/results.md section 14)."""
import pytest

from elsd.gains import default_gain_path, load_gain_file
from elsd.scenario import get_scenario
from elsd.sim.corners import joint_corners, k1_factor
from elsd.sim.engine import SimSetup
from elsd.sim.margin import RATED_SCENARIOS, bench_setups, instability, rated_setups, stability
from elsd.tune.robust import SCENARIO_SETS
from elsd.tune.tuner import gain_file_cost
from plant_emulator.params import load_params

P = load_params()
FILES = {name: load_gain_file(default_gain_path(name)) for name in ("stsmc_gwo", "pid_gwo")}
shipped = pytest.mark.parametrize("name", list(FILES))


def base(gf, plant=P):
    return SimSetup(get_scenario(RATED_SCENARIOS[0]), P, gf.period_s, options=gf.options,
                    command=gf.command_quantity).on(plant)


@shipped
def test_the_file_is_the_robust_margin_tune_and_its_cost_recomputes(name):
    gf = FILES[name]
    assert gf.controller == name.removesuffix("_gwo")
    assert gf.scenario == "robust-margin" and gf.robust.set == "robust-margin" and gf.robust.risk == "worst"
    assert (gf.compensation, gf.observer, gf.filter) == ("motion", "eso", "none")
    assert gf.robust.k1_margin == SCENARIO_SETS["robust-margin"].k1_margin == 3.0
    assert gain_file_cost(gf, P) == pytest.approx(gf.cost_value, rel=1e-12)


@shipped
def test_it_holds_k1_x2_and_x3_on_every_rated_scenario_of_the_nominal_plant(name):
    gf = FILES[name]
    setups = rated_setups(base(gf))
    assert tuple(setups) == RATED_SCENARIOS and all(s.scenario.duration_s >= 10.0 for s in setups.values())
    for g in (2.0, 3.0):
        assert all(instability(s, gf.controller, gf.gains, g) is None for s in setups.values())


@shipped
def test_it_keeps_k1_x1_5_on_the_strongest_joint_corner_of_the_20_percent_box(name):
    gf = FILES[name]
    corners = joint_corners(P, 0.2)
    strongest = max(corners.values(), key=lambda p: k1_factor(P, p))
    assert k1_factor(P, strongest) == pytest.approx(1.8)
    assert all(instability(s, gf.controller, gf.gains, 1.5) is None for s in rated_setups(base(gf, strongest)).values())


@shipped
def test_every_joint_corner_of_the_30_percent_box_is_stable_on_every_rated_scenario(name):
    # as `python -m elsd.sim.margin FILE --stable 0.3` runs them (bench_setups: protections on,
    # each corner's sines at its own envelope); issue 11's files held the 84 Hz limit cycle on
    # the K1 x 2.41 corners (test_margin.py: 86 and 84 of 96 stable)
    gf = FILES[name]
    bad = []
    for corner, plant in joint_corners(P, 0.3).items():
        for setup in bench_setups(base(gf), (plant,)):
            why = stability(setup, gf.controller, gf.gains)
            if why is not None:
                bad.append(f"{corner} / {setup.scenario.name}: {why}")
    assert bad == []
