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
