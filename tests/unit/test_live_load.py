"""Live loading from the measured position (issue 21, item 3; docs/model.md section 20): the
LinearLoad protocol, the scenario's rows, both engines' t_ref on the actuator's state, the
daemon's loop on the encoder, and the stability limit of the loop through the measured position."""
from __future__ import annotations

import math

import numpy as np
import pytest

from elsd.daemon.loop import Profile
from elsd.daemon.profile import sampled_profile
from elsd.daemon.state import Fault, State
from elsd.gains import default_gain_path, load_gain_file
from elsd.reference import (
    ConstantLinearLoad, LinearLoad, LoadCalculator, Sine, SineLinearLoad, Step, coefficient_rates,
    linear_load_torque,
)
from elsd.scenario import (
    N_SIG, SCENARIOS, SIG_DDT_REF, SIG_DT_REF, SIG_LOAD_C, SIG_LOAD_K, SIG_OMEGA_REF, SIG_T_REF,
    SIG_THETA_REF, Scenario, get_scenario,
)
from elsd.sim.engine import (
    TR_T_REF, TR_THETA_A, SimSetup, check_signals, live_dt_ref, live_t_ref, simulate_fast, simulate_reference,
)
from elsd.sim.live_limit import (
    GROWTH, delayed_limit, engine_limit, growth, probe_scenario, routh_limits,
)
from plant_emulator.params import load_params
from tests.support.loop_bench import DT, BenchDrive, make_loop, run_cycles, start

P = load_params()
GAIN_FILE = load_gain_file(default_gain_path("stsmc_gwo"))      # the daemon's default
T = np.linspace(0.0, 3.0, 3001)


def setup_of(scenario, **kw):
    return SimSetup(scenario, P, options=GAIN_FILE.options, command=GAIN_FILE.command_quantity, **kw)


# --- the protocol and the rows ---------------------------------------------------------------
def test_the_concrete_loads_are_linear_loads_and_eq_3_24_is_one():
    for load in (ConstantLinearLoad(1.0, 2.0, 3.0), SineLinearLoad(), LoadCalculator(200.0),
                 get_scenario("live-varying-1hz").torque):
        assert isinstance(load, LinearLoad)
    assert not isinstance(Step(1.0), LinearLoad)
    c0, c1, c2 = LoadCalculator(200.0).coefficients(T)
    assert not c0.any() and (c1 == 200.0).all() and not c2.any()


def test_exact_rates_match_central_differences():
    load = get_scenario("live-varying-1hz").torque
    exact = coefficient_rates(load, T)

    class Bare:                     # the same load without coefficient_rates: the fallback
        coefficients = staticmethod(load.coefficients)
    numeric = coefficient_rates(Bare(), T)
    for e, n in zip(exact[0] + exact[1], numeric[0] + numeric[1]):
        assert np.max(np.abs(e - n)) <= 1e-4 * max(1.0, np.max(np.abs(e)))


def test_a_corner_in_a_coefficient_is_a_step_in_the_rate_and_keeps_its_area():
    class Corner:                   # c0 = 10 N*m/s (t - 1) from t = 1 s: a flight file's point
        @staticmethod
        def coefficients(t):
            z = np.zeros_like(t)
            return 10.0 * np.maximum(t - 1.0, 0.0), z, z.copy()
    t = np.arange(2001) * 1e-3
    zero = np.zeros_like(t)
    torque, rate, accel = linear_load_torque(Corner(), t, (zero, zero, zero))
    assert rate[900] == 0.0 and rate[1100] == pytest.approx(10.0) and rate[1000] == pytest.approx(5.0)
    assert np.sum(accel) * 1e-3 == pytest.approx(10.0)          # the delta's area, on one sample
    assert np.count_nonzero(np.abs(accel) > 1e-6) == 1                 # (rounding: 2e-9 elsewhere)


def test_the_command_mode_torque_and_its_derivatives_are_the_product_rule():
    load = get_scenario("live-varying-1hz").torque
    angle = Sine(0.5, 1.0).sample(T)
    h = 1e-5
    torque, rate, accel = linear_load_torque(load, T, angle, jerk=-(2 * math.pi) ** 2 * angle[1])
    lo = linear_load_torque(load, T - h, Sine(0.5, 1.0).sample(T - h))[0]
    hi = linear_load_torque(load, T + h, Sine(0.5, 1.0).sample(T + h))[0]
    assert np.max(np.abs((hi - lo) / (2 * h) - rate)) < 1e-4
    assert np.max(np.abs((hi - 2 * torque + lo) / h**2 - accel)) < 1e-1 * np.max(np.abs(accel)) * 1e-2


def test_live_rows_hold_c0_c1_c2_and_the_command_modes_derivatives():
    live = get_scenario("live-varying-1hz")
    command = live.with_(live_load=False)
    sig_live, sig_cmd = live.signals(DT, P), command.signals(DT, P)
    assert sig_live.shape == sig_cmd.shape == (N_SIG, live.samples(DT))
    t = np.arange(live.samples(DT)) * DT
    c0, c1, c2 = live.torque.coefficients(t)
    assert np.array_equal(sig_live[SIG_T_REF], c0)
    assert np.array_equal(sig_live[SIG_LOAD_K], c1) and np.array_equal(sig_live[SIG_LOAD_C], c2)
    assert not sig_cmd[SIG_LOAD_K].any() and not sig_cmd[SIG_LOAD_C].any()
    np.testing.assert_allclose(sig_cmd[SIG_T_REF], c0 + c1 * sig_cmd[SIG_THETA_REF] + c2 * sig_cmd[SIG_OMEGA_REF],
                               rtol=0, atol=1e-12)
    for row in (SIG_THETA_REF, SIG_OMEGA_REF, SIG_DT_REF, SIG_DDT_REF):
        assert np.array_equal(sig_live[row], sig_cmd[row])


def test_every_scenario_but_the_live_ones_has_zero_load_rows():
    for name, sc in SCENARIOS.items():
        rows = sc.with_(duration_s=min(sc.duration_s, 0.2)).signals(DT, P)
        loaded = rows[SIG_LOAD_K].any() or rows[SIG_LOAD_C].any()
        assert loaded == sc.live_load, name
    assert {n for n, s in SCENARIOS.items() if s.live_load} >= {"live-gradient-1hz", "live-varying-1hz"}


def test_live_gradient_keeps_the_rated_torque():
    from elsd.scenario import ACTUATOR_STIFFNESS
    assert ACTUATOR_STIFFNESS == P.K_a * P.Kp
    run = simulate_fast(setup_of(get_scenario("live-gradient-1hz")), "stsmc", GAIN_FILE.gains)
    assert not run.tripped and 90.0 < np.max(np.abs(run.t_ref)) < 105.0


def test_live_load_needs_a_linear_load():
    with pytest.raises(ValueError, match="live_load needs a LinearLoad"):
        Scenario("x", "", Sine(0.5, 1.0), Step(1.0), limits=True, live_load=True)


def test_the_kernels_refuse_a_signal_matrix_of_the_old_shape():
    sig = get_scenario("rated-sine-1hz").signals(DT, P)
    with pytest.raises(ValueError, match=r"shape \(9, n\)"):
        check_signals(sig[:7])


# --- the engines ---------------------------------------------------------------------------
def test_zero_load_rows_leave_t_ref_and_its_rate_bit_for_bit():
    for t_ref in (0.0, -0.0, 1.5, -123.456):
        for theta, omega in ((0.3, -2.0), (math.inf, math.nan)):
            assert math.copysign(1.0, live_t_ref(t_ref, 0.0, 0.0, theta, omega)) == math.copysign(1.0, t_ref)
            assert live_t_ref(t_ref, 0.0, 0.0, theta, omega) == t_ref
            assert math.copysign(1.0, live_dt_ref(t_ref, 0.0, omega, 1.0)) == math.copysign(1.0, t_ref)
            assert live_dt_ref(t_ref, 0.0, omega, 1.0) == t_ref
    assert live_dt_ref(2.0, 100.0, 1.5, 1.0) == 2.0 + 100.0 * 0.5


def test_both_engines_load_on_the_actuators_angle_and_agree():
    scenario = get_scenario("live-gradient-1hz").with_(duration_s=2.0)
    fast = simulate_fast(setup_of(scenario), "stsmc", GAIN_FILE.gains)
    ref = simulate_reference(setup_of(scenario), "stsmc", GAIN_FILE.gains)
    assert not fast.tripped
    assert np.array_equal(fast.trace, ref.trace) and fast.cost == ref.cost
    # c0 = 0, c2 = 0: t_ref = C theta_a(t_k), the angle the controller stepped on
    assert np.array_equal(fast.t_ref, 200.0 * fast.trace[TR_THETA_A])
    assert np.array_equal(fast.error, fast.t_ref - fast.torque)
    # the actuator feels the aiding stiffness on its own deflection: it deflects further than
    # under the same load on its command (static: A K/(K - C) = 1.5 A against A (1 + C/K) =
    # 1.33 A, K = K_a Kp = 600 N*m/rad), and the load follows it
    command = simulate_fast(setup_of(scenario.with_(live_load=False)), "stsmc", GAIN_FILE.gains)
    assert np.max(np.abs(fast.trace[TR_THETA_A])) > 1.05 * np.max(np.abs(command.trace[TR_THETA_A]))
    assert np.max(np.abs(fast.t_ref - command.t_ref)) > 5.0
    assert np.array_equal(command.t_ref, command.sig[SIG_T_REF])


def test_a_time_varying_live_load_in_both_engines():
    scenario = get_scenario("live-varying-1hz").with_(duration_s=1.5)
    fast = simulate_fast(setup_of(scenario), "stsmc", GAIN_FILE.gains)
    ref = simulate_reference(setup_of(scenario), "stsmc", GAIN_FILE.gains)
    assert np.array_equal(fast.trace, ref.trace)
    sig = fast.sig
    # c2 omega_a's share: the engine's t_ref is not the angle's alone
    by_angle = sig[SIG_T_REF] + sig[SIG_LOAD_K] * fast.trace[TR_THETA_A]
    assert 0.05 < np.max(np.abs(fast.trace[TR_T_REF] - by_angle)) < 20.0


# --- the daemon's loop and profiles --------------------------------------------------------
def test_a_live_profile_carries_the_load_rows_and_a_command_one_does_not():
    live = sampled_profile("live-varying-1hz", get_scenario("live-varying-1hz"), DT)
    command = sampled_profile("rated-sine-1hz", get_scenario("rated-sine-1hz"), DT)
    sig = get_scenario("live-varying-1hz").signals(DT, P)
    assert live.live and not command.live and len(command.load_k) == 0
    for values, row in ((live.t_ref, SIG_T_REF), (live.load_k, SIG_LOAD_K), (live.load_c, SIG_LOAD_C),
                        (live.dt_ref, SIG_DT_REF)):
        assert np.array_equal(np.asarray(values), sig[row])
    again = Profile.from_signals("live-varying-1hz", sig)
    assert again.live and np.array_equal(np.asarray(again.load_k), sig[SIG_LOAD_K])
    assert not Profile.from_signals("x", get_scenario("rated-sine-1hz").signals(DT, P)).live
    with pytest.raises(ValueError, match="load rows"):
        Profile("bad", [0.0] * 3, [0.0] * 3, [0.0] * 3, [0.0] * 3, [0.0] * 3, [1.0] * 2, [0.0] * 2)


def test_the_daemons_loop_loads_on_the_encoder_it_received():
    drive = BenchDrive("live-varying-1hz")
    loop = make_loop(drive)
    prof = Profile.from_signals("live-varying-1hz",
                                get_scenario("live-varying-1hz").with_(duration_s=1.0).signals(DT, P))
    run = start(loop, prof).arg
    seen, k = 0, 1
    while k < 3000 and not run.outcome:
        loop.step(k, 0)
        j = k - run.start_cycle
        if run.start_cycle >= 0 and 0 <= j < prof.samples and run.samples == j + 1:
            m = loop.m
            want = prof.t_ref[j] + prof.load_k[j] * m.theta_a_rad + prof.load_c[j] * m.omega_a_rad_s
            assert loop.t_ref == want and loop.error == want - m.torque_nm, j
            assert loop.last_dt_ref == prof.dt_ref[j] + prof.load_k[j] * (m.omega_a_rad_s - prof.omega_ref[j])
            seen += 1
        k += 1
    assert seen == prof.samples and run.outcome == "completed"
    assert np.max(np.abs(prof.load_k)) > 100.0 and run.max_abs_error > 0.0


def test_past_the_limit_the_daemon_faults_with_zero_torque_and_the_drive_disabled():
    c1 = 1.2 * routh_limits(P)[0]
    drive = BenchDrive()
    loop = make_loop(drive)
    prof = Profile.from_signals("probe", probe_scenario(c1, duration_s=5.0).signals(DT, P))
    run = start(loop, prof).arg
    run_cycles(loop, 6000)
    assert loop.state is State.FAULT and loop.fault is Fault.OVERTORQUE
    cycle, u, enable, _ = drive.syncs[-1]
    assert (u, enable) == (0.0, False) and not loop.sync_active
    assert run.outcome == "fault" and 0 < run.samples < prof.samples
    print(f"\nc1 = {c1:.0f} N*m/rad: OVERTORQUE at sample {run.samples} of {prof.samples}")


# --- the stability limit -------------------------------------------------------------------
def test_the_derived_limits_and_the_lag_moves_them_little():
    c1, c2 = routh_limits(P)
    assert c1 == pytest.approx(599.003, abs=1e-3) and c2 == pytest.approx(80.1107, abs=1e-4)
    assert delayed_limit(P, "c1", 0.0) == pytest.approx(c1, rel=1e-5)
    assert delayed_limit(P, "c2", 0.0) == pytest.approx(c2, rel=1e-5)
    assert delayed_limit(P, "c1", 0.002) == pytest.approx(c1, rel=1e-3)
    assert delayed_limit(P, "c2", 0.002) == pytest.approx(c2, rel=2e-3)


# c2's boundary sits at 19.5 Hz, where the loading loop's response to the live t_ref is not 1:
# with the shipped file the engine's c2 limit is 1.26 x the derived one (docs/model.md section 20,
# `python -m elsd.sim.live_limit`: 101.2 N.m.s/rad on the DBC drive), so c2 is tripped at 1.5 x
@pytest.mark.parametrize("which, above", [("c1", 1.2), ("c2", 1.5)])
def test_the_engine_is_stable_at_0_8_of_the_limit_and_trips_above_it(which, above):
    limit = routh_limits(P)[0 if which == "c1" else 1]
    runs = {}
    for factor in (0.8, above):
        c = factor * limit
        sc = probe_scenario(c, 0.0) if which == "c1" else probe_scenario(0.0, c)
        runs[factor] = simulate_fast(setup_of(sc), "stsmc", GAIN_FILE.gains)
    assert not runs[0.8].tripped and growth(runs[0.8], DT) <= 1.0 + 1e-3
    assert runs[above].tripped and runs[above].trip_name == "overtorque"


def test_the_engines_limit_of_the_shipped_gains_is_the_derived_one_within_2_percent():
    c1 = engine_limit(setup_of, "stsmc", GAIN_FILE.gains, "c1", 400.0, 800.0, rel_tol=0.005)
    print(f"\nengine c1 limit {c1:.1f} N*m/rad, derived {routh_limits(P)[0]:.1f}; GROWTH {GROWTH}")
    assert c1 == pytest.approx(routh_limits(P)[0], rel=0.02)
