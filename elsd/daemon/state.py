"""The daemon's state machine and supervisor: pure functions, no I/O, unit-tested.

    IDLE --start--> ARMED --drive ready--> RUNNING --profile end / stop--> STOPPING --ramp done--> IDLE
                      \\--stop--> STOPPING
    IDLE, ARMED, RUNNING, STOPPING --fault--> FAULT   (latched until the daemon restarts)

What each state means for the drive: `drive_output` says what it is commanded; the loop
(elsd/daemon/loop.py) asks the drive adapter's lifecycle (elsd/daemon/lifecycle.py) to
activate, enable, disable and deactivate it, and the lifecycle decides whether a SYNC goes
out (from activate until the deactivating SYNC) and refuses an enable out of turn:
- IDLE: no SYNC, drive disabled; HEARTBEAT only.
- ARMED: SYNC with the drive disabled and the actuator held where it is (it does not move
  while the loading motor is a free inertia with friction on the shaft's far end); FAULT_RESET
  while the drive reports a latched fault (e.g. its watchdog after an earlier run: the
  operator's `start` is the intent to reset). RUNNING once the drive answers DISABLED (no fault),
  the actuator's position is known and all three nodes have answered in time for
  ARM_STEADY_CYCLES periods in a row; FAULT after ARM_TIMEOUT_S.
- RUNNING: the drive enables on its first SYNC: els.dbc allows a drive to enable only while the
  HEARTBEAT says RUNNING, and the HEARTBEAT goes out at once on the change of state, ahead of
  that SYNC. RUNNING begins with the approach (elsd/daemon/approach.py): the controller on
  T_ref = 0 while the actuator moves to the profile's first position, until the shaft is
  unloaded there; then the controller's command on the profile's references from sample 0.
- STOPPING: from RUNNING (a profile's end, an operator's stop, a signal) the unload of
  Response.UNLOAD, the drive following the actuator at zero torque until the motor is at rest;
  from ARMED (the drive never enabled) the ramp of a zero command. Then one SYNC with enable = 0
  and the SYNC stops.
- FAULT: the fault's declared `Response` (RAMP as STOPPING, or CUT: U_d = 0 and enable = 0 in
  the next SYNC, the actuator held, then the SYNC stops); docs/reliability.md tables them.
"""
from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from elsd.protocol import values as protocol_values

ARM_TIMEOUT_S = 2.0     # the nodes must answer steadily and the drive be ready this long after `start`
ARM_STEADY_CYCLES = 20  # periods in a row with every answer in time before the drive enables


# The daemon's states are HEARTBEAT.STATE's VAL_ table in els.dbc (IDLE, ARMED, RUNNING,
# STOPPING, FAULT): an IntEnum built from the DBC at import.
State = protocol_values.State


class Event(enum.Enum):
    START = "start"                 # operator: play a profile
    DRIVE_READY = "drive ready"     # drive reports ENABLED and a valid torque arrived
    PROFILE_END = "profile end"     # the profile's last sample was played
    STOP = "stop"                   # operator stop, SIGTERM, SIGINT
    RAMP_DONE = "ramp done"         # command at zero and the drive disabled
    FAULT = "fault"                 # supervisor, e-stop, exception, a record that cannot be written


_TRANSITIONS: dict[State, dict[Event, State]] = {
    State.IDLE: {Event.START: State.ARMED, Event.FAULT: State.FAULT},
    State.ARMED: {Event.DRIVE_READY: State.RUNNING, Event.STOP: State.STOPPING,
                  Event.FAULT: State.FAULT},
    State.RUNNING: {Event.PROFILE_END: State.STOPPING, Event.STOP: State.STOPPING,
                    Event.FAULT: State.FAULT},
    State.STOPPING: {Event.RAMP_DONE: State.IDLE, Event.FAULT: State.FAULT},
    State.FAULT: {},
}

def transition(state: State, event: Event) -> State | None:
    """The state `event` leads to from `state`, or None if it does not apply there.

    None is not an error: a `stop` in IDLE or a second fault in FAULT changes nothing; the
    caller tells the operator when it refuses a request (a `start` while RUNNING)."""
    return _TRANSITIONS[state].get(event)


@dataclass(frozen=True)
class Transition:
    """One change of state, as summary.json and the text log record it.

    reason: what caused it (an Event's or a Fault's text); detail: the values behind it, kept
    raw so the loop formats nothing (`describe` does, outside the loop)."""
    t_s: float          # time.monotonic() since the daemon started
    cycle: int
    source: State
    target: State
    reason: str
    detail: object = None

    def describe(self) -> str:
        return self.reason if self.detail is None else f"{self.reason}: {format_detail(self.detail)}"

    def as_dict(self, wall_start_s: float) -> dict:
        return {"t_s": round(self.t_s, 6), "utc": utc_text(wall_start_s + self.t_s),
                "cycle": self.cycle, "from": self.source.name, "to": self.target.name,
                "reason": self.describe()}


def utc_text(wall_s: float) -> str:
    """ISO-8601 UTC with milliseconds, e.g. 2026-12-13T04:02:31.125Z."""
    from datetime import datetime, timezone
    return datetime.fromtimestamp(wall_s, timezone.utc).strftime("%Y-%m-%dT%H:%M:%S.%f")[:-3] + "Z"


def format_detail(detail: object) -> str:
    """Detail values as text: a mapping as `name = value` pairs, anything else as it prints."""
    if isinstance(detail, dict):
        return ", ".join(f"{k} = {v:.6g}" if isinstance(v, float) else f"{k} = {v}"
                         for k, v in detail.items())
    return str(detail)


class Response(enum.Enum):
    """What a fault does to the loading drive's command and enable, and to the actuator.

    Why (docs/reliability.md, "Fault responses", has the measurements): in the model the drive's
    torque is K_d U_d, zero at U_d = 0 whether it is enabled or not (plant_emulator/model.py; a
    disabled drive outputs U_d = 0), and the loading motor's reflected inertia N^2 J_d = 4.29
    kg.m^2 then moves with the actuator only through the shaft spring: a step of the command to
    zero while the actuator moves lets the shaft twist (2.43 Hz), and |T| grows past its value at
    the fault. What bounds |T| is the torque loop itself, kept closed while the torque comes off.

    UNLOAD: the controller keeps stepping, on a torque reference ramped from the measured torque
    to zero over supervisor.ramp_down_s (not the last command ramped: that command is what
    pushed |T| over its limit), while the actuator holds its position at the fault; then one
    SYNC disables the drive. For the over-torque and the approach's timeout while the controller
    steps (RUNNING: the approach and the profile), and for a stop from RUNNING (an operator's,
    a signal's or the profile's end: ControlLoop.stop_response); a command beyond its limit or
    not finite during it cuts.
    RAMP: the command ramps linearly from its last value to zero over ramp_down_s, then one
    SYNC disables; the actuator keeps its last reference meanwhile. For faults that leave no
    torque to close the loop on (the torque missing or flagged bad, the bus failing), the
    over-torque outside RUNNING, and DRIVE_NOT_READY (ARMED: the command is zero already).
    FOLLOW: the drive has faulted (its own overspeed or watchdog: it has zeroed its output and
    ignores commands until a reset), so the next SYNC disables it and the motor coasts; the
    SYNC goes on and the actuator follows the coasting motor (speed reference w_m / N from
    DRIVE_STATUS), so the shaft's twist stays what it was instead of the actuator dragging the
    motor's inertia and friction (N F_c ~ 95 N.m), until the motor is at rest; then the SYNC
    stops and the actuator holds.
    CUT: the next SYNC carries U_d = 0 and enable = 0, the actuator is told to hold (ACT_ENABLE
    = 0). For faults that say the command cannot be trusted: the command beyond its limit or
    not finite, an e-stop, an exception, and another transmitter on our identifiers
    (BUS_INTEGRITY: the nodes may take its frames for ours, 1 in 256 random ones passes the
    CRC, so the fewer SYNCs still go out the better; every node's SYNC watchdog backs the one
    disabling SYNC).
    """
    UNLOAD = "unload"
    FOLLOW = "follow"
    RAMP = "ramp"
    CUT = "cut"


class Fault(enum.Enum):
    """Why the supervisor (or the loop) faulted, and the response it declares.

    estop_reason is the REASON code an ESTOP_ELSD frame carries for it, looked up by name in
    els.dbc's VAL_ table (a name the DBC lacks fails at import)."""

    TORQUE_TIMEOUT = ("no valid TORQUE frame", Response.RAMP, "WATCHDOG")
    OVERTORQUE = ("|T| beyond the torque limit", Response.UNLOAD, "OVERTORQUE")
    SENSOR_FAULT = ("torque sensor reports a fault", Response.RAMP, "SENSOR_FAULT")
    COMMAND_LIMIT = ("drive command beyond its limit", Response.CUT, "INTERNAL")
    # the I2t monitor of the motor torque commanded (thermal_state): the motor's continuous
    # rating exceeded; it heats over tens of seconds, so the torque comes off under control
    MOTOR_OVERLOAD = ("motor torque beyond its continuous rating (I2t)", Response.UNLOAD, "OVERCURRENT")
    NOT_FINITE = ("NaN or infinite value in the loop", Response.CUT, "INTERNAL")
    DRIVE_FAULT = ("loading drive reports a fault", Response.FOLLOW, "OVERCURRENT")
    DRIVE_NOT_READY = ("loading drive did not enable", Response.RAMP, "WATCHDOG")
    APPROACH_TIMEOUT = ("actuator not at its start with the shaft unloaded in time",
                        Response.UNLOAD, "WATCHDOG")
    ESTOP_RECEIVED = ("ESTOP frame received", Response.CUT, "OPERATOR")
    ESTOP_OPERATOR = ("operator e-stop", Response.CUT, "OPERATOR")
    BUS_ERROR = ("CAN send failed", Response.RAMP, "PROTOCOL")
    BUS_INTEGRITY = ("foreign frames on the bus", Response.CUT, "PROTOCOL")
    INTERNAL = ("exception in the control loop", Response.CUT, "INTERNAL")
    # a record of the run cannot be written (a full disk: a recorder child's file, summary.json,
    # elsd.log); the daemon's main thread reports it (Request "record_failed"): nothing wrong
    # with the bench, so the torque comes off as at a profile's end
    RECORD_FAILED = ("a record of the run cannot be written", Response.UNLOAD, "INTERNAL")

    def __init__(self, text: str, response: Response, estop_reason_name: str):
        self.text = text
        self.response = response
        self.estop_reason_name = estop_reason_name
        self.estop_reason = int(protocol_values.EstopReason[estop_reason_name])

    @property
    def ramp(self) -> bool:
        """The command comes off gradually (RAMP or UNLOAD), not in one step."""
        return self.response in (Response.RAMP, Response.UNLOAD)


class Command(enum.Enum):
    """Where the SYNC's U_d comes from."""
    NONE = "no SYNC"                # IDLE, and FAULT/STOPPING once the drive is disabled
    ZERO = "zero"
    CONTROL = "the controller"
    UNLOAD = "the controller, its torque reference ramped to zero"
    RAMP = "the ramp to zero"


@dataclass(frozen=True)
class DriveOutput:
    """What the drive and the actuator are commanded in one period."""
    command: Command
    enable: bool            # SYNC.DRIVE_ENABLE
    actuator_follows: bool  # ACT_CMD.ACT_ENABLE: the actuator follows the references (else holds)


# The few outputs there are, built once: drive_output allocates nothing.
DRIVE_OFF = DriveOutput(Command.NONE, False, False)
_ARMING = DriveOutput(Command.ZERO, False, True)
_CONTROL = DriveOutput(Command.CONTROL, True, True)
_UNLOAD = DriveOutput(Command.UNLOAD, True, False)
_FOLLOW = DriveOutput(Command.ZERO, False, True)
_RAMP = DriveOutput(Command.RAMP, True, True)


def drive_output(state: State, fault: Fault | None, ramp_done: bool,
                 controlling: bool = False, stop: Response = Response.RAMP) -> DriveOutput:
    """The drive's and the actuator's command in `state` (FAULT: after `fault`).

    ramp_done: STOPPING or a fault's ramp or unload has brought the command to zero and sent the
    disabling SYNC. controlling: the controller was stepping when the fault or the stop came
    (RUNNING: the approach and the profile). stop: STOPPING's response, UNLOAD for a stop from
    RUNNING (an operator's, a signal's, the profile's end: ControlLoop._profile_end says why), RAMP
    from ARMED. ARMED commands zero with the drive disabled and the actuator holding (the loop
    holds it until its position is known, then sends that position). The drive is enabled only where this says so, and only once the
    loop has enabled it on DRIVE_READY (the adapter refuses an enable elsewhere)."""
    if state is State.IDLE:
        return DRIVE_OFF
    if state is State.ARMED:
        return _ARMING
    if state is State.RUNNING:
        return _CONTROL
    if state is State.FAULT:
        response = fault.response if fault is not None else Response.RAMP
    else:
        response = stop
    if response is Response.CUT or ramp_done:
        return DRIVE_OFF
    if response is Response.UNLOAD and controlling:
        return _UNLOAD
    if response is Response.FOLLOW:
        return _FOLLOW
    return _RAMP


@dataclass(frozen=True)
class Limits:
    torque_max_nm: float
    command_max_v: float
    torque_timeout_periods: int
    # The I2t monitor (docs/model.md section 15), in the command's unit: the RMS command of the
    # motor's continuous torque (T_m_nominal / K_d for the DBC drive, T_m_nominal for a CiA 402
    # drive) and its time constant (loading_motor.thermal_tau_s); inf: off.
    command_rms_max: float = math.inf
    thermal_tau_s: float = math.inf
    motor_torque_per_unit: float = 1.0      # N*m of motor torque per unit of command (the log's)

    @classmethod
    def of(cls, params, command: str, torque_max_nm: float, command_max: float,
           torque_timeout_periods: int) -> "Limits":
        """The daemon's limits for a drive taking `command` (plant_emulator.params), the I2t
        monitor's from the parameter file `params`."""
        per_unit = params.motor_torque_per_unit(command)
        return cls(torque_max_nm, command_max, torque_timeout_periods,
                   params.T_m_nominal / per_unit, params.thermal_tau_s, per_unit)

    def thermal_weight(self, period_s: float) -> float:
        """The I2t monitor's per-period weight a = 1 - exp(-dt / tau) (0: off)."""
        return -math.expm1(-period_s / self.thermal_tau_s)


def thermal_state(state: float, command: float, weight: float) -> float:
    """The I2t monitor's state after a period of `command`: s + a (u^2 - s), the first-order lag
    of the command's square (its mean square over the last tau); the engine's
    elsd/sim/engine.py heated()."""
    return state + weight * (command * command - state)


# The drive's answer as every adapter reports it in Measurement.drive_state (plain ints: the
# loop compares them every period): DRIVE_STATUS.STATE's values, from els.dbc's VAL_ table, and
# DRIVE_NOT_READY for no answer yet or a drive still switching on (elsd/daemon/lifecycle.py)
_DRIVE_STATE = protocol_values.DriveState
DRIVE_DISABLED, DRIVE_ENABLED, DRIVE_FAULTED = (int(_DRIVE_STATE.DISABLED), int(_DRIVE_STATE.ENABLED),
                                                int(_DRIVE_STATE.FAULT))
DRIVE_NOT_READY = -1


def supervise(state: State, torque_nm: float, torque_age: int, sensor_fault: bool,
              drive_state: int, drive_enable_sent: bool, estop_received: bool,
              command_v: float, limits: Limits, command_heat: float = 0.0) -> Fault | None:
    """The first fault in this cycle's inputs, or None. Checks in order of severity.

    torque_age: periods since the last valid TORQUE frame (0: one arrived this cycle).
    drive_state: the drive's last report (Measurement.drive_state; DRIVE_NOT_READY before any).
    drive_enable_sent: that DRIVE_STATUS answered a SYNC that enabled the drive, so it must
    report ENABLED.
    A received e-stop counts in every state; the rest while SYNC runs and the drive answers
    (ARMED, RUNNING, STOPPING), the torque timeout only once the drive follows commands
    (RUNNING, STOPPING): ARMED has its own ARM_TIMEOUT_S, long enough for a node's first answer,
    which may come late (page faults, loading compiled code). A command of exactly
    +-command_max_v is the controller saturating, not a fault. command_heat: the I2t monitor's
    state (thermal_state) with this period's command; MOTOR_OVERLOAD beyond command_rms_max^2.
    """
    if estop_received:
        return Fault.ESTOP_RECEIVED
    if state not in (State.ARMED, State.RUNNING, State.STOPPING):
        return None
    if torque_age > limits.torque_timeout_periods and state is not State.ARMED:
        return Fault.TORQUE_TIMEOUT
    if sensor_fault:
        return Fault.SENSOR_FAULT
    if not math.isfinite(torque_nm) or not math.isfinite(command_v):
        return Fault.NOT_FINITE
    if abs(torque_nm) > limits.torque_max_nm:
        return Fault.OVERTORQUE
    if abs(command_v) > limits.command_max_v:
        return Fault.COMMAND_LIMIT
    if drive_enable_sent and drive_state != DRIVE_ENABLED:
        return Fault.DRIVE_FAULT
    if command_heat > limits.command_rms_max * limits.command_rms_max:
        return Fault.MOTOR_OVERLOAD
    return None


def ramp_command(start_v: float, elapsed_s: float, ramp_s: float) -> float:
    """Linear ramp from start_v to zero over ramp_s; zero from then on (and for ramp_s = 0)."""
    if elapsed_s >= ramp_s:
        return 0.0
    return start_v * (1.0 - elapsed_s / ramp_s)


# --- bus integrity: a foreign transmitter told from a fault of the node it imitates ---------

# More suspect frames than INTEGRITY_LIMIT on one identifier within INTEGRITY_WINDOW_S (a leaky
# bucket that drains INTEGRITY_LIMIT per window) is a foreign transmitter: BUS_INTEGRITY. A
# healthy bench has none (CAN's own CRC-15 catches line errors; a restarting node costs one
# repeated counter); an operator's few test frames stay below it, a flood trips it in a period.
INTEGRITY_LIMIT = 32
INTEGRITY_WINDOW_S = 1.0

# The faults a foreign frame on these identifiers could fake: raised while that identifier has
# had a suspect frame within INTEGRITY_WINDOW_S, they are BUS_INTEGRITY instead (CUT, which is
# at least as safe as each one's own response), naming the fault they looked like. An e-stop's
# identifier is its frame's (ESTOP_RECEIVED: Measurement.estop_source).
FAKEABLE: dict[Fault, tuple[str, ...]] = {
    Fault.SENSOR_FAULT: ("TORQUE",),
    Fault.OVERTORQUE: ("TORQUE",),
    Fault.TORQUE_TIMEOUT: ("TORQUE",),
    Fault.DRIVE_FAULT: ("DRIVE_STATUS",),
    Fault.DRIVE_NOT_READY: ("TORQUE", "DRIVE_STATUS", "ACT_FB"),
    Fault.ESTOP_RECEIVED: (),
}


def integrity_level(level: float, elapsed_cycles: int, added: int, drain_per_cycle: float) -> float:
    """The leaky bucket of one identifier after `elapsed_cycles` and `added` suspect frames."""
    return max(0.0, level - elapsed_cycles * drain_per_cycle) + added


def recent_suspect(names: tuple[str, ...], suspect_cycle: dict[str, int], cycle: int,
                   window_cycles: int) -> str | None:
    """The first of `names` with a suspect frame in the last window_cycles, or None."""
    for name in names:
        last = suspect_cycle.get(name)
        if last is not None and cycle - last <= window_cycles:
            return name
    return None
