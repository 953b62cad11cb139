"""The motor's ratings as protections (issue 19): the current limit T_m_max on both drives and
the I2t monitor of the continuous rating T_m_nominal, in the offline engine and in the daemon's
loop. The I2t state is the first-order lag of the commanded motor torque's square,
s_k = s_(k-1) + a (T_m,k^2 - s_(k-1)), a = 1 - exp(-dt / tau); it trips where s > T_m_nominal^2."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from elsd.control import Controller, actuator_model
from elsd.daemon.loop import ControlLoop
from elsd.daemon.state import DRIVE_ENABLED, Fault, Limits, State, supervise, thermal_state
from elsd.scenario import get_scenario
from elsd.sim.engine import (
    LIM_COMMAND_RMS, LIM_THERMAL_TAU, TRIP_MOTOR_OVERLOAD, TRIP_NAMES, SimSetup, heated, overloaded,
    simulate_fast, thermal_weight,
)
from plant_emulator.params import ARMATURE_VOLTAGE, MOTOR_TORQUE, load_params
from tests.support.loop_bench import DT, GAINS, RAMP_S, BenchDrive, profile, run_cycles, start

P = load_params()
UNSTABLE_PID = {"Kp": 25.0, "Ki": 15.0, "Kd": 10.0}      # a saturated limit cycle at +-T_m_max


def test_the_i2t_limits_are_the_parameter_files_in_the_commands_unit():
    volt = SimSetup(get_scenario("rated-sine-1hz"), P).limits()
    torque = SimSetup(get_scenario("rated-sine-1hz"), P, command=MOTOR_TORQUE).limits()
    assert volt[LIM_COMMAND_RMS] == P.T_m_nominal / P.K_d == 5.0           # V
    assert torque[LIM_COMMAND_RMS] == P.T_m_nominal == 100.0                # N*m
    assert volt[LIM_THERMAL_TAU] == torque[LIM_THERMAL_TAU] == P.thermal_tau_s == 20.0
    daemon = Limits.of(P, ARMATURE_VOLTAGE, 150.0, P.command_limit(), 3)
    assert (daemon.command_rms_max, daemon.thermal_tau_s) == (volt[LIM_COMMAND_RMS], P.thermal_tau_s)
    assert Limits.of(P, MOTOR_TORQUE, 150.0, P.T_m_max, 3).command_rms_max == P.T_m_nominal
    # off where the protections are: the weight is 0 and the state stays cold
    off = SimSetup(get_scenario("thesis-sine-1hz"), P).limits()
    assert thermal_weight(1e-3, off) == 0.0 and not overloaded(1e12, off)
    assert Limits(150.0, 17.5, 3).thermal_weight(1e-3) == 0.0


@pytest.mark.parametrize("torque_nm", [110.0, 200.0, 350.0])
def test_a_constant_overload_trips_when_the_thermal_model_says(torque_nm):
    """s_k = T^2 (1 - (1 - a)^k): the trip at t = -tau ln(1 - (T_n / T)^2), to a period; the
    engine's and the daemon's state agree to rounding."""
    lim = SimSetup(get_scenario("rated-sine-1hz"), P).limits()
    a = thermal_weight(DT, lim)
    u = torque_nm / P.K_d
    s = d = 0.0
    k = 0
    while not overloaded(s, lim):
        k += 1
        s = heated(s, u, a)
        d = thermal_state(d, u, Limits.of(P, ARMATURE_VOLTAGE, 150.0, 17.5, 3).thermal_weight(DT))
        assert d == pytest.approx(s, rel=1e-12)
    expected = -P.thermal_tau_s * math.log(1.0 - (P.T_m_nominal / torque_nm) ** 2)
    print(f"\n{torque_nm:g} N.m held: I2t trip after {k * DT:.3f} s (model {expected:.3f} s)")
    assert abs(k * DT - expected) <= DT
    # the continuous rating itself never trips
    s = 0.0
    for _ in range(round(10 * P.thermal_tau_s / DT)):
        s = heated(s, P.T_m_nominal / P.K_d, a)
    assert not overloaded(s, lim)


@pytest.mark.parametrize("command", [ARMATURE_VOLTAGE, MOTOR_TORQUE])
def test_the_engine_trips_a_run_whose_motor_overheats_and_only_with_protections_on(command):
    scale = 1.0 if command == ARMATURE_VOLTAGE else P.K_d     # the same loop on a torque drive
    gains = {k: v * scale for k, v in UNSTABLE_PID.items()}
    scenario = get_scenario("rated-sine-1hz").with_(duration_s=3.0)
    run = simulate_fast(SimSetup(scenario, P, command=command), "pid", gains)
    assert TRIP_NAMES[run.trip] == "motor_overload" and run.trip == TRIP_MOTOR_OVERLOAD
    assert run.cost == np.inf and 1.0 < run.t[-1] < 3.0
    # the loop saturates at the current limit: the motor's peak torque, never more
    per_unit = P.motor_torque_per_unit(command)
    assert np.max(np.abs(run.command)) * per_unit == pytest.approx(P.T_m_max, rel=1e-9)
    unprotected = simulate_fast(SimSetup(scenario, P, command=command, protect=False), "pid", gains)
    assert not unprotected.tripped
    print(f"\n{command}: motor_overload at {run.t[-1]:.3f} s, RMS motor torque "
          f"{np.sqrt(np.mean((run.command * per_unit) ** 2)):.0f} N.m")


def test_the_supervisor_checks_the_i2t_state_after_the_drives_own_faults():
    limits = Limits.of(P, ARMATURE_VOLTAGE, 150.0, P.command_limit(), 3)
    hot = np.nextafter(limits.command_rms_max ** 2, np.inf)
    args = (State.RUNNING, 10.0, 0, False, DRIVE_ENABLED, True, False, 1.0, limits)
    assert supervise(*args, limits.command_rms_max ** 2) is None          # at the rating: no fault
    assert supervise(*args, hot) is Fault.MOTOR_OVERLOAD
    assert supervise(State.RUNNING, 151.0, 0, False, DRIVE_ENABLED, True, False, 1.0, limits,
                     hot) is Fault.OVERTORQUE
    assert supervise(State.IDLE, 10.0, 0, False, DRIVE_ENABLED, True, False, 1.0, limits, hot) is None
    assert Fault.MOTOR_OVERLOAD.ramp, "the torque comes off under control (UNLOAD)"


def overload_loop(drive, params):
    limits = Limits.of(params, ARMATURE_VOLTAGE, 150.0, params.command_limit(), 3)
    ctrl = Controller("stsmc", GAINS.gains, params.loading_model(), params.command_limit(), DT,
                      options=GAINS.options, actuator=actuator_model(params))
    return ControlLoop(drive, ctrl, limits, DT, RAMP_S, 0.5, "gains.yaml", params.N)


def test_the_daemon_faults_on_an_overheating_motor_unloads_and_disables():
    """A motor rated 5 N.m with a 0.2 s time constant on the rated 1 Hz sine (about 12 N.m RMS
    of motor torque): MOTOR_OVERLOAD where the I2t state of the commands sent passes 25 N.m^2,
    the torque reference ramped to zero under control, the last SYNC U_d = 0 with the drive
    disabled, the reason and its figures in the transition."""
    weak = dataclasses.replace(P, T_m_nominal=5.0, thermal_tau_s=0.2)
    drive = BenchDrive()
    loop = overload_loop(drive, weak)
    start(loop, profile(duration_s=10.0))
    run_cycles(loop, 3000)
    assert loop.state is State.FAULT and loop.fault is Fault.MOTOR_OVERLOAD
    fault = next(t for t in loop.transitions if t.target is State.FAULT)
    assert fault.reason == Fault.MOTOR_OVERLOAD.text
    assert fault.detail["motor_torque_rms_nm"] > fault.detail["limit_nm"] == 5.0
    assert "motor torque beyond its continuous rating (I2t)" in fault.describe()
    # the I2t state of the commands the SYNCs carried (one SYNC a cycle from the first on; none
    # before it: a cold motor)
    cycles = [s[0] for s in drive.syncs]
    assert cycles == list(range(cycles[0], cycles[0] + len(cycles)))
    a = -math.expm1(-DT / weak.thermal_tau_s)
    s, first = 0.0, None
    for cycle, u, *_ in drive.syncs:
        s = s + a * (u * u - s)
        if first is None and s * weak.K_d ** 2 > weak.T_m_nominal ** 2:
            first = cycle
    assert first == fault.cycle
    # the torque comes off under control, then the drive is disabled at zero
    after = [s for s in drive.syncs if s[0] > fault.cycle]
    assert after and all(s[2] for s in after[:-1]), "enabled through the unload"
    assert drive.syncs[-1][1:3] == (0.0, False) and not loop.sync_active
    assert loop.u_cmd == 0.0


def test_the_daemon_runs_the_same_profile_on_the_rated_motor_without_a_fault():
    drive = BenchDrive()
    loop = overload_loop(drive, P)
    start(loop, profile(duration_s=1.0))
    run_cycles(loop, 3000)
    assert loop.fault is None and loop.runs[0].outcome == "completed"
    assert 0.0 < loop.heat * P.K_d ** 2 < P.T_m_nominal ** 2


def test_the_emulators_dbc_drive_applies_at_most_the_motors_peak_torque():
    """A SYNC asking 100 V (2,000 N.m at K_d = 20) of the lock-step emulator's DBC drive: the
    plant is driven with T_m_max / K_d = 17.5 V, 350 N.m of motor torque (the current limit)."""
    from elsd.protocol import Transmitter, default_protocol
    from plant_emulator.config import load_config
    from plant_emulator.node import Bench
    running = default_protocol().enum("HEARTBEAT", "STATE").RUNNING
    bench = Bench(dataclasses.replace(load_config(), mode="lock-step"), lambda msg: None)
    tx = Transmitter()
    bench.on_frame(tx.encode("HEARTBEAT", {"STATE": running}), 0.0)
    for k in range(3):
        bench.on_frame(tx.encode("SYNC", {"CYCLE": k, "DRIVE_MODE": 0, "DRIVE_ENABLE": 1, "U_D": 100.0}), 0.0)
    assert bench.drive.output_v == pytest.approx(100.0)      # what the drive took from the bus (its U_D step)
    assert bench.plant.motor_torque == pytest.approx(P.T_m_max, rel=1e-12)
