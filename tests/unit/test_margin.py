"""The gain-margin scan on K1 against a loop whose margin is known."""
import math

import numpy as np
import pytest

from elsd.sim.engine import SimSetup
from elsd.sim.margin import OSC_HZ, gain_margin, high_passed_rms, instability
from elsd.scenario import get_scenario
from elsd.tune.zn import ultimate_cycle
from plant_emulator.params import load_params

P = load_params()
PID = {"Kp": 0.5155823981031494, "Ki": 0.006044909092780619, "Kd": 0.0018430658389849085}


def test_p_loop_margin_is_the_ziegler_nichols_ultimate_gain_over_kp():
    """On the P-only loop, K_d x g is Kp x g: the margin of Kp = K_u / 2 is 2, with K_u the
    ultimate gain the ZN bisection finds by envelope growth (an independent criterion)."""
    setup = SimSetup(get_scenario("thesis-step").with_(duration_s=2.0), P)
    k_u = ultimate_cycle(setup).K_u
    assert gain_margin(setup, "pid", (0.5 * k_u, 0.0, 0.0)) == pytest.approx(2.0, rel=0.02)
    assert gain_margin(setup, "pid", (0.25 * k_u, 0.0, 0.0)) == pytest.approx(4.0, rel=0.02)
    # beyond the ultimate gain already at g = 1: the margin is below 1
    assert gain_margin(setup, "pid", (1.25 * k_u, 0.0, 0.0)) == pytest.approx(0.8, rel=0.02)


def test_a_saturating_limit_cycle_is_unstable_and_the_nominal_loop_is_not():
    setup = SimSetup(get_scenario("rated-sine-1hz").with_(duration_s=4.0), P)
    assert instability(setup, "pid", PID, 1.0) is None
    assert instability(setup, "pid", PID, 1.5).startswith("oscillation")
    margin = gain_margin(setup, "pid", PID)
    assert 1.0 < margin < 1.5
    assert instability(setup, "pid", PID, 0.99 * margin) is None
    assert instability(setup, "pid", PID, 1.01 * margin) is not None


def test_high_passed_rms_keeps_only_what_is_above_the_cut():
    dt = 1e-3
    t = np.arange(4000) * dt
    x = 100.0 * np.sin(2 * math.pi * 1.0 * t) + 3.0 * np.sin(2 * math.pi * 70.0 * t) + 5.0
    assert high_passed_rms(x, dt, OSC_HZ) == pytest.approx(3.0 / math.sqrt(2.0), rel=1e-6)


def _shipped_setup(name):
    from elsd.gains import default_gain_path, load_gain_file
    gf = load_gain_file(default_gain_path(name))
    return gf, SimSetup(get_scenario("rated-sine-1hz"), P, gf.period_s, options=gf.options,
                        command=gf.command_quantity)


def test_the_rated_setups_are_every_rated_scenario_run_for_at_least_10_s():
    from elsd.sim.margin import RATED_SCENARIOS, rated_setups
    _, base = _shipped_setup("pid_gwo")
    setups = rated_setups(base)
    assert set(setups) == {"rated-sine-1hz", "rated-sine-5hz", "rated-sine-10hz", "rated-step", "rated-random",
                           "rated-chirp"} == set(RATED_SCENARIOS)
    assert all(s.scenario.duration_s >= 10.0 and s.options == base.options for s in setups.values())
    assert get_scenario("rated-step").duration_s < 10.0 == setups["rated-step"].scenario.duration_s


def test_the_minimum_margin_is_the_least_of_every_scenarios_margin_and_names_it():
    """issue 19: the shipped GWO-PID keeps K1 x 2 on the 4 s 1 Hz run but not on the rated 5 and
    10 Hz sines; the minimum over the rated scenarios finds it, with fewer tests than a bisection
    of each."""
    from elsd.sim.margin import min_margin, rated_setups
    # issue 11's PID: its 4 s 1 Hz run said 2.02; the 10 s rated sines say 1.95 (the shipped
    # margin tune holds 3: test_pid_margin_file.py)
    from tests.support.issue11_gains import issue11_pid
    gf = issue11_pid()
    base = SimSetup(get_scenario("rated-sine-1hz"), P, gf.period_s, options=gf.options, command=gf.command_quantity)
    setups = rated_setups(base)
    each = {name: gain_margin(s, gf.controller, gf.gains, rel_tol=0.02) for name, s in setups.items()}
    m = min_margin(setups, gf.controller, gf.gains, rel_tol=0.02)
    assert m.minimum == pytest.approx(min(each.values()), rel=0.03)
    assert each[m.scenario] == pytest.approx(min(each.values()), rel=0.03)
    assert m.minimum < 2.0 <= gain_margin(replace_duration(base, 4.0), gf.controller, gf.gains)
    assert m.tests < 6 * 8
    lo, hi = m.per_scenario[m.scenario]
    assert lo < m.minimum < hi and instability(setups[m.scenario], gf.controller, gf.gains, hi) is not None
    # a scenario not bisected is stable at the minimum's stable end: its margin is at least that
    for name, (low, high) in m.per_scenario.items():
        if high is None:
            assert low == lo and each[name] >= lo / 1.03
    assert m.text().startswith(f"{m.minimum:.3g} ({m.scenario}; ")


def replace_duration(setup, duration_s):
    from dataclasses import replace
    return replace(setup, scenario=setup.scenario.with_(duration_s=duration_s))


def test_stability_names_a_trip_and_a_limit_cycle_and_passes_the_nominal_plant():
    from dataclasses import replace

    from elsd.sim.corners import joint_corners
    from elsd.sim.margin import rated_setups, stability
    from tests.support.issue11_gains import issue11_stsmc
    # issue 11's robust STSMC: the shipped margin tune is stable there (test_margin_file.py)
    gf = issue11_stsmc()
    base = SimSetup(get_scenario("rated-sine-1hz"), P, gf.period_s, options=gf.options, command=gf.command_quantity)
    assert stability(rated_setups(base)["rated-sine-10hz"], gf.controller, gf.gains) is None
    strong = joint_corners(P, 0.3)["J_d x0.7 K_s x1.3 K_d x1.3 J_a x0.7"]        # K1 x 2.41
    setups = rated_setups(base.on(strong))
    # measured on the merged issue-19 tree: the 84 Hz cycle on the 1 Hz sine (8 N.m rms above
    # 30 Hz); on the 10 Hz sine the cycle's current heats the motor past its I2t at 7.98 s
    why = stability(setups["rated-sine-1hz"], gf.controller, gf.gains)
    assert why is not None and why.startswith("limit cycle")
    assert stability(setups["rated-sine-10hz"], gf.controller, gf.gains).startswith("tripped: motor_overload")
    # a weak corner: its 10 Hz sine's forced third harmonic (30 Hz) is under 1 N.m at the
    # envelope's 0.219 rad (at 0.5 rad, before the envelope, it was over 1 N.m: "harmonics")
    weak = joint_corners(P, 0.3)["J_d x0.7 K_s x0.7 K_d x0.7 J_a x1.3"]
    assert stability(rated_setups(base.on(weak))["rated-sine-10hz"], gf.controller, gf.gains) is None
    kicked = replace(base.on(replace(P, K_d=4.0 * P.K_d)), scenario=base.scenario.with_(duration_s=10.0))
    # K_d x 4 tripped overtorque until issue 19; the motor's current limit (350 N.m) now holds
    # the loop in a limit cycle instead (8.8 N.m rms above 30 Hz, measured)
    assert stability(kicked, gf.controller, gf.gains).startswith("limit cycle")


def test_the_periodic_part_removed_leaves_what_does_not_repeat_with_the_forcing():
    from elsd.sim.margin import periodic_part_removed
    dt = 1e-3
    t = np.arange(5000) * dt
    forced = 3.0 * np.sin(2 * math.pi * 30.0 * t) + np.clip(3.0 * np.sin(2 * math.pi * 10.0 * t), -1.0, 1.0)
    cycle = 2.0 * np.sin(2 * math.pi * 84.4 * t)
    rest = periodic_part_removed(forced + cycle, dt, 10.0)
    assert high_passed_rms(periodic_part_removed(forced, dt, 10.0), dt, OSC_HZ) < 1e-9
    assert high_passed_rms(rest, dt, OSC_HZ) == pytest.approx(2.0 / math.sqrt(2.0), rel=0.05)
    assert periodic_part_removed(forced, dt, None) is forced


@pytest.mark.parametrize("name", ["stsmc_gwo", "pid_gwo"])
def test_a_weak_joint_corner_is_stable_at_its_own_envelope(name):
    # J_d x1.3 and K_d x0.7 together: 1.3 / 0.7 of the nominal motor's current on the rated 10 Hz
    # sine at the nominal bench's 0.219 rad, so the I2t trips (measured 7.27 s STSMC, 6.67 s PID);
    # at that bench's own envelope (on_bench: 0.110 rad) the run is stable, as --stable runs it
    from dataclasses import replace

    from elsd.scenario import on_bench
    from elsd.sim.corners import joint_corners
    from elsd.sim.margin import rated_setups, stability
    gf, base = _shipped_setup(name)
    weak = joint_corners(P, 0.3)["J_d x1.3 K_s x0.7 K_d x0.7 J_a x1.3"]
    setup = rated_setups(base.on(weak))["rated-sine-10hz"]
    assert stability(setup, gf.controller, gf.gains).startswith("tripped: motor_overload")
    own = replace(setup, scenario=on_bench(setup.scenario, weak, P))
    assert own.scenario.actuator.amplitude == pytest.approx(0.110, abs=1e-3)
    assert stability(own, gf.controller, gf.gains) is None
