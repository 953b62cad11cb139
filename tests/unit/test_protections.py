"""The bench's protections in the offline engine: the same limits, at the same sample, as the
lock-step emulator's drive and the daemon's supervisor; every shipped gain file within ratings."""
import dataclasses

import numpy as np
import pytest

from elsd.control import Controller
from elsd.daemon.state import DRIVE_ENABLED, Fault, Limits, State, supervise, thermal_state
from elsd.gains import default_gain_path, load_gain_file
from elsd.protocol import Receiver, Transmitter, default_protocol
from elsd.reference import Sine
from elsd.sim.corners import corners
from elsd.sim.engine import (
    TRIP_MOTOR_OVERLOAD, TRIP_NAMES, TRIP_NONE, TRIP_OVERSPEED, TRIP_OVERTORQUE, SimSetup, simulate_batch,
    simulate_fast, simulate_grid, simulate_reference,
)
from elsd.scenario import (
    SCENARIOS, SIG_DDT_REF, SIG_DT_REF, SIG_OMEGA_REF, SIG_T_REF, SIG_THETA_REF, get_scenario,
)
from plant_emulator.config import load_config
from plant_emulator.node import Bench
from plant_emulator.params import load_params

P = load_params()
PROTOCOL = default_protocol()
RUNNING = PROTOCOL.enum("HEARTBEAT", "STATE").RUNNING
# A PID tuned on the nominal plant (the GWO-PID of the thesis reproduction, fixed here so the
# test does not move with the shipped files): at 10 Hz without the fade-in its start-up peak
# overspeeds the motor; on a 100 N.m step its overshoot passes 150 N.m.
PID = {"Kp": 0.5155823981031494, "Ki": 0.006044909092780619, "Kd": 0.0018430658389849085}
SINE_10HZ_UNRAMPED = get_scenario("rated-sine-10hz").with_(actuator=Sine(0.5, 10.0), duration_s=0.3)
STEP = get_scenario("rated-step").with_(duration_s=0.3)
# The motor's current limit at the supply's (K_d U_d_max = 3,000 N.m): the bench before issue 19,
# on which that PID overspeeds the motor on the un-faded sine and overshoots the step past 150 N.m.
# With the 350 N.m limit the step stays below 150 N.m (test_the_current_limit_...).
WIDE = dataclasses.replace(P, T_m_max=P.K_d * P.U_d_max)
# A PID whose loop is unstable: its saturated limit cycle asks the motor's peak torque, RMS
# far above T_m_nominal, and the I2t monitor trips it once its state passes T_m_nominal^2.
UNSTABLE_PID = {"Kp": 25.0, "Ki": 15.0, "Kd": 10.0}
SINE_1HZ = get_scenario("rated-sine-1hz").with_(duration_s=2.5)


def lock_step_first_fault(setup: SimSetup, gains) -> tuple[Fault | None, int]:
    """The lock-step emulator's nodes driven by a minimal daemon (ACT_CMD(k), SYNC(k) with the
    command from the answers to SYNC(k-1)) whose supervisor is the daemon's own `supervise`
    with the limits the daemon builds from the parameter file (the setup's), its I2t monitor
    heated by the command of each SYNC as the daemon's loop does. (first fault, its cycle)."""
    params = setup.params
    # the sensor as the scenario has it (none of the emulator's noise and step): over the
    # 1,700 periods of an I2t trip the difference moves the limit cycle by a sample or two
    config = dataclasses.replace(load_config(), mode="lock-step", params=params,
                                 noise_std_nm=0.0, resolution_nm=setup.scenario.torque_resolution_nm)
    assert setup.scenario.torque_noise_nm == 0.0
    sent = []
    bench = Bench(config, sent.append)
    tx, rx = Transmitter(), Receiver()
    limits = Limits.of(params, setup.command, params.torque_limit_nm(), params.command_limit(), 3)
    weight = limits.thermal_weight(setup.dt)
    ctrl = Controller("pid", gains, params.loading_model(), setup.u_max, setup.dt)
    sig = setup.signals()
    bench.on_frame(tx.encode("HEARTBEAT", {"STATE": RUNNING}), 0.0)
    u = 0.0
    heat = 0.0
    for k in range(sig.shape[1]):
        if k and k % 100 == 0:              # the daemon's heartbeat, every 100 ms
            bench.on_frame(tx.encode("HEARTBEAT", {"STATE": RUNNING}), 0.0)
        bench.on_frame(tx.encode("ACT_CMD", {"COUNTER": k & 0x0F, "ACT_ENABLE": 1,
                                             "THETA_A_REF": sig[SIG_THETA_REF, k],
                                             "OMEGA_A_REF": sig[SIG_OMEGA_REF, k]}), 0.0)
        bench.on_frame(tx.encode("SYNC", {"CYCLE": k, "DRIVE_MODE": 0, "DRIVE_ENABLE": 1, "U_D": u}), 0.0)
        answers = {r.name: r.signals for r in map(rx.decode, sent) if r is not None}
        sent.clear()
        torque = answers["TORQUE"]["T_S"]
        heat = thermal_state(heat, u, weight)
        fault = supervise(State.RUNNING, torque, 0, False, answers["DRIVE_STATUS"]["STATE"], True,
                          False, u, limits, heat)
        if fault is not None:
            return fault, k
        assert answers["DRIVE_STATUS"]["STATE"] == DRIVE_ENABLED
        u = ctrl.step(torque, sig[SIG_T_REF, k], sig[SIG_DT_REF, k], sig[SIG_DDT_REF, k])
    return None, -1


@pytest.mark.parametrize("scenario, params, gains, trip, fault", [
    (SINE_10HZ_UNRAMPED, WIDE, PID, TRIP_OVERSPEED, Fault.DRIVE_FAULT),
    (STEP, WIDE, PID, TRIP_OVERTORQUE, Fault.OVERTORQUE),
    (SINE_10HZ_UNRAMPED, P, PID, TRIP_OVERTORQUE, Fault.OVERTORQUE),
    (SINE_1HZ, P, UNSTABLE_PID, TRIP_MOTOR_OVERLOAD, Fault.MOTOR_OVERLOAD),
], ids=["overspeed-wide", "overtorque-wide", "overtorque", "motor-overload"])
def test_engine_trips_at_the_sample_the_emulator_and_daemon_do(scenario, params, gains, trip, fault):
    setup = SimSetup(scenario, params)
    fast, ref = simulate_fast(setup, "pid", gains), simulate_reference(setup, "pid", gains)
    assert (fast.trip, fast.trip_sample) == (ref.trip, ref.trip_sample)
    assert fast.trip == trip and fast.cost == np.inf
    assert lock_step_first_fault(setup, gains) == (fault, fast.trip_sample)
    # the run stops at the trip: its arrays end there
    assert fast.torque.size == fast.trip_sample + 1 == fast.t.size == fast.sig.shape[1]
    if trip == TRIP_OVERSPEED:
        assert abs(fast.trace[4, -1]) > P.overspeed_rad_s >= np.max(np.abs(fast.trace[4, :-1]))
    elif trip == TRIP_OVERTORQUE:
        assert abs(fast.torque[-1]) > P.torque_limit_nm() >= np.max(np.abs(fast.torque[:-1]))
    else:
        # the commands applied up to the trip (the engine's one-period delay): their I2t state
        # passes T_m_nominal^2 at the trip sample and not before
        u = np.concatenate(([0.0], fast.command[:-1])) * params.K_d
        a = -np.expm1(-setup.dt / params.thermal_tau_s)
        s = np.zeros(u.size)
        for k in range(u.size):
            s[k] = (s[k - 1] if k else 0.0) + a * (u[k] ** 2 - (s[k - 1] if k else 0.0))
        assert s[-1] > params.T_m_nominal ** 2 >= np.max(s[:-1])
        assert np.max(np.abs(fast.command)) <= params.command_limit()     # saturated, not beyond
        assert np.max(np.abs(fast.torque)) <= params.torque_limit_nm()    # no other protection


def test_the_current_limit_holds_the_pid_step_below_the_overtorque_limit():
    # the same PID and step that overtorque on the bench without the motor's current limit:
    # saturated at T_m_max / K_d = 17.5 V, the overshoot stays below 150 N.m
    wide = simulate_fast(SimSetup(STEP, WIDE), "pid", PID)
    limited = simulate_fast(SimSetup(STEP, P), "pid", PID)
    assert wide.trip == TRIP_OVERTORQUE and np.max(np.abs(wide.command)) > P.command_limit()
    assert not limited.tripped and np.max(np.abs(limited.torque)) <= P.torque_limit_nm()
    assert np.max(np.abs(limited.command)) == pytest.approx(P.command_limit(), rel=1e-12)


def test_the_emulator_drive_latches_overspeed_at_the_limit_the_engine_uses():
    config = dataclasses.replace(load_config(), mode="lock-step")
    bench = Bench(config, lambda msg: None)
    assert bench.drive.overspeed_rad_s == P.overspeed_rad_s == 1.2 * P.speed_max
    bench.drive.supervise(0.0, P.overspeed_rad_s)
    assert not bench.drive.faults
    bench.drive.supervise(0.0, np.nextafter(P.overspeed_rad_s, np.inf))
    assert bench.drive.faults == {"FAULT_OVERSPEED"} and bench.drive.output_v == 0.0


def test_the_daemon_limits_come_from_the_parameter_file():
    from elsd.daemon.config import load_config as load_daemon_config
    limits = load_daemon_config(None).limits
    assert limits.torque_max_nm == P.torque_limit_nm() == 1.5 * P.T_rated
    assert limits.command_max_v == P.command_limit() == P.T_m_max / P.K_d      # the current limit, 17.5 V


def test_protections_are_off_without_limits_and_when_asked():
    thesis = SimSetup(get_scenario("thesis-step").with_(duration_s=0.3), P)
    assert np.all(thesis.limits() == np.inf)
    run = simulate_fast(thesis, "pid", PID)            # 100 N.m step, same overshoot, no limits
    assert not run.tripped and np.max(run.torque) > P.torque_limit_nm()
    unprotected = simulate_fast(SimSetup(STEP, P, protect=False), "pid", PID)
    assert not unprotected.tripped and np.isfinite(unprotected.cost)


def test_batch_reports_trips_and_costs_them_infeasible():
    setup = SimSetup(get_scenario("rated-sine-1hz").with_(duration_s=0.5), P)
    gains = np.array([[50.0, 50.0, 0.0], list(PID.values())])       # unstable, then stable
    batch = simulate_batch(setup, "pid", gains)
    single = simulate_fast(setup, "pid", gains[0])
    assert single.tripped and batch.trips.tolist() == [single.trip, TRIP_NONE]
    assert batch.costs[0] == np.inf and batch.costs[1] == simulate_fast(setup, "pid", gains[1]).cost
    assert batch.samples[0] == single.trip_sample and batch.samples[1] == setup.signals().shape[1]


def test_corners_move_one_parameter_each_and_the_controller_keeps_the_nominal_model():
    cs = corners(P)
    assert list(cs) == ["nominal", "J_d x0.7", "J_d x1.3", "K_s x0.7", "K_s x1.3", "K_d x0.7",
                        "K_d x1.3", "J_a x1.3"]
    assert cs["K_s x1.3"].K_s == pytest.approx(1.3 * P.K_s) and cs["K_s x1.3"].J_d == P.J_d
    setup = SimSetup(get_scenario("rated-sine-1hz").with_(duration_s=0.5), P)
    corner = setup.on(cs["J_d x0.7"])
    assert corner.controller_model is P
    assert np.array_equal(corner.coefficients("stsmc", (300.0, 0.01, 10.0)),
                          setup.coefficients("stsmc", (300.0, 0.01, 10.0)))
    gains = np.array([[300.0, 0.01, 10.0], [200.0, 0.04, 0.003]])
    grid = simulate_grid([setup.on(p) for p in cs.values()], "stsmc", gains)
    assert grid.costs.shape == grid.trips.shape == (len(cs), 2)
    for i, p in enumerate(cs.values()):
        assert grid.costs[i, 1] == simulate_fast(setup.on(p), "stsmc", gains[1]).cost


GAIN_FILES = ("stsmc_gwo", "pid_gwo", "pid_zn")
# the closed-loop rated scenarios (rated-extra-* run with U_d = 0: no gains involved)
RATED = sorted(n for n, s in SCENARIOS.items() if "rated" in s.tags and s.loading_enabled)


# The ZN-PID (kept as the thesis tuned it): its +189 % amplitude at 10 Hz passes 150 N.m, and
# it overshoots the 100 N.m step past it. The robust GWO files clear every rated scenario (the
# step and the random one are guards of their tune). strict: each mark fails the suite once
# the gain file clears the scenario, and must go then.
TRIPPED_TODAY = {("pid_zn", "rated-chirp"), ("pid_zn", "rated-random"), ("pid_zn", "rated-sine-10hz"),
                 ("pid_zn", "rated-step"),
                 # the dwells' 10 Hz step (dwell-quick at 5.219 s) and 7 Hz step (dwell-rated at 24.092 s)
                 ("pid_zn", "dwell-quick"), ("pid_zn", "dwell-rated")}


@pytest.mark.parametrize("gain_file, scenario", [
    pytest.param(g, s, marks=[pytest.mark.xfail(strict=True, reason="trips with today's gains")]
                 if (g, s) in TRIPPED_TODAY else []) for g in GAIN_FILES for s in RATED])
def test_shipped_gains_stay_within_ratings_closed_loop(gain_file, scenario):
    """Every shipped gain file on every rated scenario, the whole run, protections on: nothing
    trips, and the motor's real speed N (w_a + T'/K_s) stays within its rating."""
    gf = load_gain_file(default_gain_path(gain_file))
    run = simulate_fast(SimSetup(get_scenario(scenario), P, options=gf.options), gf.controller, gf.gains)
    omega_m = run.trace[4]
    print(f"\n{gain_file} on {scenario}: {TRIP_NAMES[run.trip]} at {run.t[-1]:.3f} s, "
          f"max |omega_m| {np.max(np.abs(omega_m)):.0f} rad/s, max |T| {np.max(np.abs(run.torque)):.1f} N.m")
    assert not run.tripped, f"{TRIP_NAMES[run.trip]} at sample {run.trip_sample}"
    assert np.max(np.abs(omega_m)) <= P.speed_max, np.max(np.abs(omega_m))
