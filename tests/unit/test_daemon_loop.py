"""The control loop against an in-process bench: the state machine in action, each supervisor
fault ending with the command at zero and the drive disabled, and the offline timing."""
from __future__ import annotations

import math
import time

import numpy as np
import pytest

from elsd.control import ControlOptions, actuator_model
from elsd.daemon.loop import Request
from elsd.daemon.reload import prepare
from elsd.daemon.approach import APPROACH_SETTLE_S
from elsd.daemon.state import (
    ARM_STEADY_CYCLES, ARM_TIMEOUT_S, DRIVE_DISABLED, DRIVE_ENABLED, DRIVE_FAULTED, Fault, State,
)
from elsd.gains import default_gain_path
from elsd.sim.engine import SimSetup, simulate_fast
from elsd.scenario import get_scenario
from tests.support.issue11_gains import issue11_stsmc
from tests.support.loop_bench import (
    DT, GAINS, LIMITS, PARAMS, RAMP_S, BenchDrive, StepClock, make_loop, profile, run_cycles, running, start,
    start_in_fault,
)

# RUNNING begins with the approach: with the actuator at the start and the shaft unloaded (a
# first run) it lasts APPROACH_SETTLE_S
SETTLE = round(APPROACH_SETTLE_S / DT)


def assert_safe_stop(loop, drive, fault: Fault, cycles=100, k=200):
    run_cycles(loop, cycles, k)
    assert loop.state is State.FAULT and loop.fault is fault
    cycle, u, enable, _ = drive.syncs[-1]
    assert (u, enable) == (0.0, False), "the last SYNC disables the drive with U_d = 0"
    assert not loop.sync_active, "no SYNC after the disabling one"
    assert loop.transitions[-1].reason == fault.text
    return [s for s in drive.syncs if s[0] >= k]


def test_start_arms_then_runs_once_the_drive_is_enabled():
    drive = BenchDrive()
    loop = make_loop(drive)
    reply = start(loop)
    run_cycles(loop, ARM_STEADY_CYCLES + 3)
    assert reply.reply["ok"]
    assert [t.target for t in loop.transitions] == [State.ARMED, State.RUNNING]
    armed = drive.syncs[:ARM_STEADY_CYCLES]
    assert all(s[1:3] == (0.0, False) for s in armed), "armed: the drive stays disabled"
    assert drive.syncs[ARM_STEADY_CYCLES][2] is True and drive.state == DRIVE_ENABLED


def test_arming_resets_a_latched_drive_fault_first():
    drive = BenchDrive()
    drive.state = DRIVE_FAULTED
    loop = make_loop(drive)
    start(loop)
    run_cycles(loop, ARM_STEADY_CYCLES + 4)
    resets = [s[3] for s in drive.syncs]
    assert resets[:2] == [False, True] and loop.state is State.RUNNING
    assert drive.state == DRIVE_ENABLED


def test_nodes_working_off_a_backlog_keep_the_loop_armed():
    drive = BenchDrive()
    drive.backlog_until = 100
    loop = make_loop(drive)
    start(loop)
    run_cycles(loop, 100)
    assert loop.state is State.ARMED
    run_cycles(loop, ARM_STEADY_CYCLES + 1, 101)
    assert loop.state is State.RUNNING


def test_nodes_that_never_keep_pace_fault_armed_and_say_so():
    """A host that keeps the nodes' answers off pace: the drive answers DISABLED, the actuator
    its position, and still no enable; the fault's values say which of the three kept it."""
    drive = BenchDrive()
    drive.backlog_until = 10**9
    loop = make_loop(drive)
    start(loop)
    run_cycles(loop, round(ARM_TIMEOUT_S / DT) + 2)
    assert loop.fault is Fault.DRIVE_NOT_READY and drive.syncs[-1][2] is False
    detail = next(t.detail for t in loop.transitions if t.target is State.FAULT)
    assert detail["drive_state"] == DRIVE_DISABLED and detail["actuator_position_known"] is True
    assert detail["longest_steady_row"] == 0 and detail["steady_row_needed"] == ARM_STEADY_CYCLES
    assert detail["periods_off_pace"] == detail["armed_periods"] >= round(ARM_TIMEOUT_S / DT)


def test_drive_that_never_enables_faults_after_the_arm_timeout():
    drive = BenchDrive()
    drive.drive_fault = True
    loop = make_loop(drive)
    start(loop)
    run_cycles(loop, round(ARM_TIMEOUT_S / DT) + 2)
    assert loop.fault is Fault.DRIVE_NOT_READY and drive.syncs[-1][2] is False


def test_profile_plays_to_the_end_then_ramps_disables_and_idles():
    drive = BenchDrive()
    loop = make_loop(drive)
    start(loop, profile(duration_s=0.2))
    run_cycles(loop, 260 + ARM_STEADY_CYCLES + SETTLE)
    assert [t.target for t in loop.transitions] == [State.ARMED, State.RUNNING, State.STOPPING,
                                                   State.IDLE]
    run = loop.runs[0]
    assert run.outcome == "completed" and run.samples == 200
    assert drive.syncs[-1][1:3] == (0.0, False) and not loop.sync_active


def test_periods_skipped_past_the_end_of_the_profile_end_it():
    drive = BenchDrive()
    loop = make_loop(drive)
    start(loop, profile(duration_s=0.1))
    k = run_cycles(loop, ARM_STEADY_CYCLES + SETTLE + 50)
    k = run_cycles(loop, 30, k + 100)                 # the clock skipped 100 periods
    assert loop.runs[0].outcome == "completed" and loop.state is State.IDLE


def test_ramp_down_is_linear_over_ramp_down_s():
    # a fault that leaves no torque to close the loop on (Response.RAMP): the last command ramps
    drive = BenchDrive()
    loop, k = running(drive)
    u0 = loop.u_cmd
    drive.sensor_fault = True
    run_cycles(loop, 30, k)
    ramp = [s[1:3] for s in drive.syncs if s[0] > k]
    n = round(RAMP_S / DT)
    np.testing.assert_allclose([u for u, _ in ramp[:n]], [u0 * (1 - i / n) for i in range(n)],
                               rtol=1e-12)
    assert ramp[n:] == [(0.0, False)] and loop.fault is Fault.SENSOR_FAULT


def test_an_operator_stop_of_a_moving_actuator_unloads_under_control_then_disables():
    # issue 20: the stop ramped the last voltage, so the released motor twisted the shaft as the
    # actuator stopped; now it unloads as a profile's end does: the controller on a torque
    # reference ramped from the measured torque to zero, the drive enabled, the actuator held,
    # the drive disabled once the motor is at rest
    drive = BenchDrive()
    drive.report_omega_m = True
    loop, k = running(drive, cycles=ARM_STEADY_CYCLES + SETTLE + 1002)   # sample 1000: full speed
    speed = abs(drive.plant.x[3])
    assert speed > 1.0, speed
    loop.commands.append(Request("stop"))
    peak = 0.0
    while loop.state is not State.IDLE:
        loop.step(k, 0)
        k += 1
        peak = max(peak, abs(drive.plant.torque))
        assert loop.state is not State.FAULT and k < 10_000
    stop = [s for s in drive.syncs if s[0] > loop.transitions[-2].cycle]
    assert loop.transitions[-2].reason == "operator stop" and loop.runs[0].outcome == "stopped"
    assert all(enable for _, _, enable, _ in stop[:-1]) and stop[-1][1:3] == (0.0, False)
    assert len({u for _, u, _, _ in stop[:-1]}) > 3, "the controller's command, not a ramp of it"
    assert all(drive.act[c][2] is False for c, *_ in stop), "the actuator holds"
    assert abs(drive.plant.x[1]) <= 2.0 + 1e-9, "the motor at rest before the drive is disabled"
    for _ in range(1000):        # 1 s on, the drive off, the actuator held where it stopped
        drive.plant.advance(0.0, drive.applied[1], 0.0, 0.0, DT)
        peak = max(peak, abs(drive.plant.torque))
    # measured here: 18.3 N.m at most from the stop on (the voltage ramp: 111.8 N.m, the motor
    # released at 148 rad/s)
    assert peak < 30.0, peak


def test_a_stop_in_armed_ramps_a_zero_command_the_drive_never_enabled():
    drive = BenchDrive()
    loop = make_loop(drive)
    start(loop)
    run_cycles(loop, 5)
    loop.commands.append(Request("stop"))
    run_cycles(loop, 5, 6)
    assert loop.state is State.IDLE and loop.runs[0].outcome == "stopped"
    assert all(s[1:3] == (0.0, False) for s in drive.syncs)


@pytest.mark.parametrize("scenario, options", [
    ("rated-sine-1hz", ControlOptions()), ("rated-sine-10hz", ControlOptions("motion", "eso")),
    ("rated-sine-5hz", ControlOptions("motion")), ("rated-sine-1hz", ControlOptions(observer="eso"))],
    ids=["thesis-law", "motion+eso", "motion", "eso"])
def test_closed_loop_matches_the_offline_simulation(scenario, options):
    # With compensation the loop feeds the controller ACT_FB's encoder and the profile's
    # references for this period and the next two, as the offline engine does.
    drive = BenchDrive(scenario)
    loop = make_loop(drive, options=options)
    start(loop, profile(scenario, duration_s=2.0))
    run_cycles(loop, 2100 + ARM_STEADY_CYCLES)
    offline = simulate_fast(SimSetup(get_scenario(scenario).with_(duration_s=2.0), PARAMS, DT,
                                     options=options), "stsmc", GAINS.gains)
    run = loop.runs[0]
    assert run.iae == pytest.approx(offline.cost, rel=1e-9)
    assert run.max_abs_error == pytest.approx(np.max(np.abs(offline.error)), rel=1e-9)


def test_torque_timeout_faults_ramps_and_disables():
    drive = BenchDrive()
    loop, k = running(drive)
    drive.answer_torque = False
    after = assert_safe_stop(loop, drive, Fault.TORQUE_TIMEOUT, k=k)
    assert after[LIMITS.torque_timeout_periods + 1][1] != 0.0, "ramps, not a step to zero"
    assert "periods_without_torque = 4" in loop.transitions[-1].describe()


def test_torque_beyond_the_limit_faults():
    drive = BenchDrive()
    loop, k = running(drive)
    drive.torque_override = 151.0
    assert_safe_stop(loop, drive, Fault.OVERTORQUE, k=k)


def test_a_drive_fault_disables_at_once_and_the_actuator_follows_the_coasting_motor():
    # the drive has zeroed its own output (overspeed, watchdog): no ramp, every SYNC from the
    # next one on carries U_d = 0 with enable = 0; the actuator's speed reference is the motor's
    # over N until the motor is at rest, then the last ACT_CMD tells it to hold
    drive = BenchDrive()
    loop, k = running(drive)
    drive.drive_fault = True
    after = assert_safe_stop(loop, drive, Fault.DRIVE_FAULT, k=k)
    fault_cycle = loop.transitions[-1].cycle
    follow = [s for s in after if s[0] > fault_cycle]
    assert all(s[1:3] == (0.0, False) for s in follow)
    acts = [drive.act[c] for c, *_ in follow]
    assert acts[-1][2] is False and all(a[2] for a in acts[:-1]), "follows, then holds"


def test_an_overtorque_unloads_under_control_the_actuator_held_then_disables():
    # not the last command ramped (issue 10): the controller on a torque reference ramped from
    # the measured torque to zero over ramp_down_s, then the disabling SYNC
    drive = BenchDrive()
    loop, k = running(drive)
    drive.torque_override = 151.0
    after = assert_safe_stop(loop, drive, Fault.OVERTORQUE, k=k)
    fault_cycle = loop.transitions[-1].cycle
    unload = [s for s in after if s[0] > fault_cycle]
    n = round(RAMP_S / DT)
    assert len(unload) == n + 1 and all(s[2] for s in unload[:n]), "enabled through the unload"
    assert all(drive.act[c][2] is False for c, *_ in unload), "the actuator holds"


def test_nan_torque_faults():
    drive = BenchDrive()
    loop, k = running(drive)
    drive.torque_override = math.nan
    after = assert_safe_stop(loop, drive, Fault.NOT_FINITE, k=k)
    assert all(math.isfinite(s[1]) for s in after), "no NaN ever reaches the drive"


def test_nan_command_faults_and_never_reaches_the_drive():
    drive = BenchDrive()
    prof = profile()
    prof.t_ref[50] = math.nan
    loop = make_loop(drive)
    start(loop, prof)
    assert_safe_stop(loop, drive, Fault.NOT_FINITE, cycles=200, k=1)
    assert all(math.isfinite(s[1]) for s in drive.syncs)


def test_drive_fault_bit_faults():
    drive = BenchDrive()
    loop, k = running(drive)
    drive.drive_fault = True
    assert_safe_stop(loop, drive, Fault.DRIVE_FAULT, k=k)


def test_sensor_fault_flag_faults():
    drive = BenchDrive()
    loop, k = running(drive)
    drive.sensor_fault = True
    assert_safe_stop(loop, drive, Fault.SENSOR_FAULT, k=k)


def test_received_estop_disables_at_once_without_a_ramp():
    drive = BenchDrive()
    loop, k = running(drive)
    drive.estop_from = "ESTOP_ACTUATOR"
    after = assert_safe_stop(loop, drive, Fault.ESTOP_RECEIVED, k=k)
    assert after[1][1:3] == (0.0, False) and len(after) == 2


def test_bus_error_faults():
    drive = BenchDrive()
    loop, k = running(drive)
    drive.bus_error = "SYNC: unix bus: hub is gone"
    assert_safe_stop(loop, drive, Fault.BUS_ERROR, k=k)


def test_operator_estop_sends_estop_frames_and_disables_at_once():
    drive = BenchDrive()
    loop, k = running(drive)
    loop.commands.append(Request("estop"))
    assert_safe_stop(loop, drive, Fault.ESTOP_OPERATOR, cycles=250, k=k)
    assert len(drive.estops) >= 3, "sent at once, then every 100 ms while latched"


def test_an_estop_is_served_in_the_next_period_ahead_of_every_queued_request():
    drive = BenchDrive()
    loop, k = running(drive)
    queued = [Request("stop"), Request("reload"), Request("stop")]
    loop.commands.extend(queued)
    estop = Request("estop")
    loop.estops.append(estop)
    loop.step(k, 0)
    assert estop.reply == {"ok": True, "state": "FAULT", "cycle": k}
    assert loop.fault is Fault.ESTOP_OPERATOR and drive.estops
    assert queued[0].reply == {"ok": True, "state": "FAULT"}, "the stop after it changes nothing"


def test_a_request_taken_after_its_deadline_is_refused_and_changes_nothing():
    drive = BenchDrive()
    loop = make_loop(drive)
    request = start(loop)
    request.deadline_ns = time.monotonic_ns() - 1
    run_cycles(loop, 5)
    assert request.reply["ok"] is False and "deadline" in request.reply["error"]
    assert loop.state is State.IDLE and not loop.runs and not loop.transitions


def test_fault_is_latched_and_start_is_refused():
    loop, request = start_in_fault(BenchDrive())
    assert loop.state is State.FAULT and request.reply["ok"] is False


def test_exception_in_the_loop_leaves_the_drive_disabled():
    drive = BenchDrive()
    loop = make_loop(drive)
    start(loop)
    clock = StepClock()
    drive_fails_after = 150

    original = drive.read

    def read(m, cycle, wait):
        if cycle > drive_fails_after:
            raise RuntimeError("decoder bug")
        return original(m, cycle, wait)
    drive.read = read
    with pytest.raises(RuntimeError):
        loop.run_forever(clock)
    assert loop.state is State.FAULT and loop.fault is Fault.INTERNAL
    assert drive.syncs[-1][1:3] == (0.0, False)
    assert loop.runs[0].outcome == "fault"


def test_shutdown_ramps_disables_and_ends_the_loop():
    def shutdown_at_100(cycle):
        if cycle == 100:
            loop.commands.append(Request("shutdown"))

    drive = BenchDrive()
    loop = make_loop(drive)
    start(loop, profile(duration_s=10.0))
    loop.run_forever(StepClock(shutdown_at_100))
    assert loop.state is State.IDLE and loop.runs[0].outcome == "stopped"
    assert drive.syncs[-1][1:3] == (0.0, False)


def test_reload_swaps_gains_during_a_run_and_records_the_file():
    drive = BenchDrive()
    loop, k = running(drive)
    # the shipped file runs the motion compensation: its model needs the actuator, as the daemon passes
    prepared = prepare(default_gain_path("stsmc_gwo"), "stsmc", PARAMS.loading_model(),
                       PARAMS.U_d_max, DT, actuator=actuator_model(PARAMS))
    request = Request("reload", prepared)
    loop.commands.append(request)
    run_cycles(loop, 5, k)
    assert request.reply["ok"] and loop.runs[0].reloads[0]["gain_file"].endswith("stsmc_gwo.yaml")


def test_heartbeat_every_100_ms_and_on_each_change_of_state():
    drive = BenchDrive()
    loop = make_loop(drive)
    run_cycles(loop, 300)
    assert len(drive.heartbeats) == 3 + 1          # cycles 100, 200, 300 and the first one
    start(loop)
    run_cycles(loop, ARM_STEADY_CYCLES + 3, 301)
    assert drive.heartbeats[-2:] == [State.ARMED, State.RUNNING]


def play(loop, k, prof):
    """Start `prof` at cycle k and step until the loop is IDLE again; the run's |e| per sample."""
    start(loop, prof)
    errors = {}
    while True:
        loop.step(k, 0)
        k += 1
        run = loop.run
        if run is not None and run.samples and run.samples - 1 not in errors:
            errors[run.samples - 1] = abs(loop.error)
        if loop.state is State.IDLE:
            return k, np.array([errors[j] for j in range(len(errors))])
        assert loop.state is not State.FAULT and k < 100_000, loop.transitions[-1].reason


# The motion compensation without its observer runs the robust tune of issue 11 (stsmc_gwo.yaml
# before issue 19): the shipped margin tune (q = 17.9 1/s) leaves 1.3-1.8 N.m of friction twist at
# rest without the ESO, above the approach's 1 N.m, and the approach faults (APPROACH_TIMEOUT).
ISSUE_11_GAINS = issue11_stsmc().gains


@pytest.mark.parametrize("options, gains", [(ControlOptions(), GAINS.gains), (GAINS.options, GAINS.gains),
                                            (ControlOptions("motion"), ISSUE_11_GAINS)],
                         ids=["thesis-law", "shipped", "motion"])
def test_ten_runs_of_one_daemon_start_unloaded_and_their_iae_agree(options, gains):
    """Issue 20: the approach with the drive disabled dragged the motor through its friction, so
    every run after the first started with the twist it left (34.5 N.m of error at sample 0
    here, whole-run IAE 1.52 against 0.91 N.m.s). The approach with the drive enabled and the
    controller on T_ref = 0 unloads the shaft before sample 0; the motion model's estimate of
    the actuator's integrator is set from the actuator at rest there (without it, the motion
    compensation's runs after the first had 2.3 times the first's IAE)."""
    from elsd.daemon.loop import STEADY_FROM_S
    drive = BenchDrive()
    loop = make_loop(drive, gains=gains, options=options)
    k, errors = 1, []
    for _ in range(10):
        k, e = play(loop, k, profile(duration_s=1.0))
        errors.append(e)
    first = loop.runs[0]
    n = round(STEADY_FROM_S / DT)
    for run, e in zip(loop.runs, errors):
        assert len(e) == run.samples == 1000 and run.outcome == "completed"
        assert run.initial_abs_error == e[0] <= 5.0, "the shaft unloaded at sample 0"
        assert run.iae == pytest.approx(first.iae, rel=0.10)
        assert run.iae == pytest.approx(np.trapezoid(e) * DT)
        assert run.steady_iae == pytest.approx(np.trapezoid(e[n:]) * DT)
        assert run.steady_max_abs_error == e[n:].max()
    assert first.initial_abs_error == 0.0, "a first run starts at rest"
    assert all(run.approach_cycle < run.start_cycle for run in loop.runs)
