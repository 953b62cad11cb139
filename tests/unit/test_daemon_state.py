"""The daemon's state machine and supervisor: which event leads where, which input faults."""
from __future__ import annotations

import math

import pytest

from elsd.daemon.state import (
    DRIVE_DISABLED, DRIVE_ENABLED, DRIVE_FAULTED, Command, DriveOutput, Event, Fault, Limits, Response,
    State, drive_output, ramp_command, supervise, transition,
)

LIMITS = Limits(torque_max_nm=150.0, command_max_v=150.0, torque_timeout_periods=3)
HEALTHY = dict(torque_nm=50.0, torque_age=0, sensor_fault=False, drive_state=DRIVE_ENABLED,
               drive_enable_sent=True, estop_received=False, command_v=10.0)


def check(state=State.RUNNING, **changes):
    return supervise(state, **{**HEALTHY, **changes}, limits=LIMITS)


@pytest.mark.parametrize("source, event, target", [
    (State.IDLE, Event.START, State.ARMED),
    (State.ARMED, Event.DRIVE_READY, State.RUNNING),
    (State.ARMED, Event.STOP, State.STOPPING),
    (State.RUNNING, Event.PROFILE_END, State.STOPPING),
    (State.RUNNING, Event.STOP, State.STOPPING),
    (State.STOPPING, Event.RAMP_DONE, State.IDLE),
    (State.IDLE, Event.FAULT, State.FAULT),
    (State.ARMED, Event.FAULT, State.FAULT),
    (State.RUNNING, Event.FAULT, State.FAULT),
    (State.STOPPING, Event.FAULT, State.FAULT),
])
def test_transition_leads_to_the_documented_state(source, event, target):
    assert transition(source, event) is target


@pytest.mark.parametrize("source, event", [
    (State.IDLE, Event.STOP), (State.IDLE, Event.DRIVE_READY), (State.IDLE, Event.RAMP_DONE),
    (State.ARMED, Event.START), (State.RUNNING, Event.START), (State.STOPPING, Event.START),
    (State.STOPPING, Event.STOP), (State.RUNNING, Event.RAMP_DONE),
])
def test_event_that_does_not_apply_changes_nothing(source, event):
    assert transition(source, event) is None


@pytest.mark.parametrize("event", list(Event))
def test_fault_is_latched(event):
    assert transition(State.FAULT, event) is None


def test_every_state_has_a_way_to_fault_except_fault_itself():
    for state in State:
        expected = None if state is State.FAULT else State.FAULT
        assert transition(state, Event.FAULT) is expected


def test_state_values_are_the_heartbeat_encoding():
    from elsd.protocol import default_protocol
    heartbeat = default_protocol().enum("HEARTBEAT", "STATE")
    assert {s.name: int(s) for s in State} == {s.name: int(s) for s in heartbeat}


def test_healthy_inputs_raise_no_fault():
    assert check() is None


def test_saturated_command_is_not_a_fault():
    assert check(command_v=LIMITS.command_max_v) is None
    assert check(command_v=-LIMITS.command_max_v) is None


def test_torque_missing_for_more_than_the_timeout_faults():
    assert check(torque_age=LIMITS.torque_timeout_periods) is None
    assert check(torque_age=LIMITS.torque_timeout_periods + 1) is Fault.TORQUE_TIMEOUT


def test_torque_timeout_does_not_apply_while_armed():
    assert check(State.ARMED, torque_age=100) is None


def test_torque_beyond_the_limit_faults():
    assert check(torque_nm=-150.1) is Fault.OVERTORQUE


def test_command_beyond_the_limit_faults():
    assert check(command_v=150.5) is Fault.COMMAND_LIMIT


@pytest.mark.parametrize("field", ["torque_nm", "command_v"])
@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_non_finite_value_faults(field, value):
    assert check(**{field: value}) is Fault.NOT_FINITE


@pytest.mark.parametrize("drive_state", [DRIVE_FAULTED, DRIVE_DISABLED, -1])
def test_drive_not_enabled_while_running_faults(drive_state):
    assert check(drive_state=drive_state) is Fault.DRIVE_FAULT


@pytest.mark.parametrize("state", [State.ARMED, State.RUNNING])
def test_drive_not_yet_asked_to_enable_may_report_disabled(state):
    assert check(state, drive_state=DRIVE_DISABLED, drive_enable_sent=False) is None


def test_sensor_fault_flag_faults():
    assert check(sensor_fault=True) is Fault.SENSOR_FAULT


@pytest.mark.parametrize("state", list(State))
def test_received_estop_faults_in_every_state(state):
    assert check(state, estop_received=True) is Fault.ESTOP_RECEIVED


@pytest.mark.parametrize("state", [State.IDLE, State.FAULT])
def test_measurements_are_not_checked_while_no_sync_is_due(state):
    assert check(state, torque_age=10_000, drive_state=DRIVE_FAULTED) is None


# This replaces test_estops_and_exceptions_disable_at_once_every_other_fault_ramps, whose set
# {ESTOP_RECEIVED, ESTOP_OPERATOR, INTERNAL} was the old one-ramp-for-all behaviour (issue 10:
# the ramp from the command that caused an over-torque drove |T| to the sensor's clamp). Its
# e-stops and exception still disable at once; the faults against the command now do too.
def test_each_fault_declares_its_response_estops_exceptions_and_faults_against_the_command_cut():
    at_once = {f for f in Fault if not f.ramp}
    assert {Fault.ESTOP_RECEIVED, Fault.ESTOP_OPERATOR, Fault.INTERNAL} <= at_once
    assert at_once == {Fault.ESTOP_RECEIVED, Fault.ESTOP_OPERATOR, Fault.INTERNAL,
                       Fault.COMMAND_LIMIT, Fault.NOT_FINITE, Fault.DRIVE_FAULT, Fault.BUS_INTEGRITY}
    # the approach's timeout comes while the controller steps on T_ref = 0, and a record that
    # cannot be written (a full disk) is nothing wrong with the bench: both unload under control;
    # so does the motor's I2t overload (it heats over seconds, the unload takes ramp_down_s)
    assert {f for f in Fault if f.response is Response.UNLOAD} == {
        Fault.OVERTORQUE, Fault.APPROACH_TIMEOUT, Fault.RECORD_FAILED, Fault.MOTOR_OVERLOAD}
    assert {f for f in Fault if f.response is Response.FOLLOW} == {Fault.DRIVE_FAULT}
    assert all(f.ramp == (f.response in (Response.RAMP, Response.UNLOAD)) for f in Fault)


@pytest.mark.parametrize("controlling", [False, True])
@pytest.mark.parametrize("ramp_done", [False, True])
@pytest.mark.parametrize("fault", [None, *Fault], ids=lambda f: getattr(f, "name", str(f)))
@pytest.mark.parametrize("state", list(State), ids=lambda s: s.name)
def test_drive_output_over_every_state_and_fault(state, fault, ramp_done, controlling):
    out = drive_output(state, fault, ramp_done, controlling)
    response = fault.response if state is State.FAULT and fault is not None else Response.RAMP
    if state is State.IDLE:
        assert out == DriveOutput(Command.NONE, False, False)
    elif state is State.ARMED:              # the drive stays disabled until RUNNING
        assert out == DriveOutput(Command.ZERO, False, True)
    elif state is State.RUNNING:
        assert out == DriveOutput(Command.CONTROL, True, True)
    elif response is Response.CUT or ramp_done:
        # cut: no ramp from the last command, the drive off and the actuator held at once
        assert out == DriveOutput(Command.NONE, False, False)
    elif response is Response.UNLOAD and controlling:
        # the torque loop stays closed on a reference ramped to zero, the actuator held
        assert out == DriveOutput(Command.UNLOAD, True, False)
    elif response is Response.FOLLOW:
        # the faulted drive off at once, the SYNC goes on, the actuator follows the motor
        assert out == DriveOutput(Command.ZERO, False, True)
    else:                                   # STOPPING, a ramping fault, an over-torque outside RUNNING
        assert out == DriveOutput(Command.RAMP, True, True)
    assert out.enable <= (out.command is not Command.NONE), "never enabled without a SYNC"
    if state is State.FAULT:
        assert out.command is not Command.CONTROL, "a fault never lets the profile's control act"
        if fault is not None and not fault.ramp:
            assert not out.enable, "a fault against the command or the drive disables at once"


def test_estop_reason_codes_exist_in_the_dbc():
    from elsd.protocol import default_protocol
    codes = {int(c) for c in default_protocol().enum("ESTOP_ELSD", "REASON")}
    assert {f.estop_reason for f in Fault} <= codes


def test_ramp_falls_linearly_to_zero_and_stays_there():
    assert ramp_command(10.0, 0.0, 0.05) == 10.0
    assert ramp_command(10.0, 0.025, 0.05) == pytest.approx(5.0)
    assert ramp_command(-10.0, 0.05, 0.05) == 0.0
    assert ramp_command(10.0, 1.0, 0.05) == 0.0


def test_zero_ramp_time_zeroes_at_once():
    assert ramp_command(10.0, 0.0, 0.0) == 0.0


def test_every_protocol_constant_the_daemon_uses_is_the_dbcs():
    # read els.dbc with cantools directly, not through elsd.protocol, which the daemon uses
    import cantools
    from importlib import resources

    from elsd.daemon import drive
    db = cantools.database.load_string((resources.files("elsd") / "data" / "els.dbc").read_text(encoding="ascii"))

    def choices(message, signal):
        return {str(name): int(value) for value, name in
                db.get_message_by_name(message).get_signal_by_name(signal).choices.items()}
    assert choices("DRIVE_STATUS", "STATE") == {"DISABLED": DRIVE_DISABLED, "ENABLED": DRIVE_ENABLED,
                                                 "FAULT": DRIVE_FAULTED}
    assert choices("SYNC", "DRIVE_MODE") == {"VOLTAGE": drive.DRIVE_MODE_VOLTAGE,
                                              "FAULT_RESET": drive.DRIVE_MODE_FAULT_RESET}
    assert choices("HEARTBEAT", "STATE") == {s.name: int(s) for s in State}
    reasons = choices("ESTOP_ELSD", "REASON")
    assert all(reasons[f.estop_reason_name] == f.estop_reason for f in Fault)
    # the codes the daemon sent before they came from the DBC (a DBC edit must not move them unseen)
    assert {f.name: f.estop_reason for f in Fault} == {
        "TORQUE_TIMEOUT": 2, "OVERTORQUE": 4, "SENSOR_FAULT": 6, "COMMAND_LIMIT": 9, "NOT_FINITE": 9,
        "DRIVE_FAULT": 5, "DRIVE_NOT_READY": 2, "APPROACH_TIMEOUT": 2, "ESTOP_RECEIVED": 1,
        "ESTOP_OPERATOR": 1, "BUS_ERROR": 7, "INTERNAL": 9, "BUS_INTEGRITY": 7, "RECORD_FAILED": 9,
        "MOTOR_OVERLOAD": 5}
