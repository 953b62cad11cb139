"""The drive adapter's lifecycle: what the loop may ask of a loading drive, and when.

In the ros2_control sense (hardware interface: configure, activate, then read and write once per
period), with the power stage's own steps added:

    UNCONFIGURED --configure--> INACTIVE --activate--> ACTIVE --enable--> ENABLED
                                   ^                    | ^ |               |
                                   |                    | | +--fault-->  FAULTED <--fault--+
                                   +----deactivate------+ +----reset-------+  |
                                   +-------------------deactivate-------------+

- configure: read and check what the drive is, set it up; nothing cyclic runs yet.
- activate(cycle): the cyclic exchange starts with the period `cycle` (the DBC drive: SYNC every
  period), the power stage off.
- enable(cycle): the power stage follows the command from the period `cycle` on. Refused unless
  ACTIVE and the drive's last report is DRIVE_DISABLED (ready, no fault).
- disable: the power stage off, the exchange goes on (ENABLED -> ACTIVE).
- deactivate: the exchange ends; its last period tells the drive to switch off (enable = 0, the
  actuator held), then INACTIVE.
- fault: the daemon's on_error: the power stage off at once and no enable until reset.
- reset: acknowledge a fault (the DBC drive: DRIVE_MODE = FAULT_RESET in the next SYNC).

A request the table does not allow raises LifecycleRefused: the loop asks only for what its
state machine allows, so a refusal is a defect, and the loop's exception path disables the drive.

Per period the loop calls `begin_cycle` (the deadline: the nodes sample now, the command written
a period ahead takes effect), `read` (newest valid values into the preallocated Measurement)
and `write` (the next period's command in the adapter's `command_quantity`, with the
`DriveOutput` that `state.drive_output` gives for the daemon's state). The adapter honours the
DriveOutput within its lifecycle: power only while ENABLED (a DriveOutput that no longer enables
disables it), Command.NONE ends the exchange (deactivate), a DriveOutput that holds the actuator
holds it.

The drive's own answer is in the Measurement, in the daemon's terms whatever the protocol:
m.drive_state is DRIVE_NOT_READY (no answer yet, or a drive still switching on), DRIVE_DISABLED
(ready, power off), DRIVE_ENABLED or DRIVE_FAULTED, m.drive_faults the reason (the adapter's own
code, which `fault_names` turns into text outside the loop).

How a CANopen CiA 402 drive maps onto it (elsd/daemon/cia402_drive.py, docs/protocol.md
section 9): configure is the SDO start-up in PRE-OPERATIONAL (0x1000/0x1018/0x6502 checked,
0x6076/0x6072 read, PDO mapping written, 0x6060 = 10 CST, cycle period, sync window,
heartbeats), activate the NMT start with the CANopen SYNC every period and the controlword
"shutdown" (0x06) then "switch on" (0x07) sent in successive RPDOs while the statusword walks
Switch on disabled -> Ready to switch on -> Switched on (m.drive_state = DRIVE_NOT_READY until
Switched on, then DRIVE_DISABLED); enable sends "enable operation" (0x0F), Operation enabled
with bit 12 reads as DRIVE_ENABLED; disable sends 0x07 again, deactivate "disable voltage" in
its last RPDO and then NMT enter pre-operational; fault a quick stop; reset a rising edge of
controlword bit 7; a statusword in Fault or a supervision fault reads as DRIVE_FAULTED with the
EMCY / 0x603F code and the adapter's causes in m.drive_faults. The per-period write packs the
controlword and the target torque (0x6071, the command: motor torque in N*m, in 0.1 % of
0x6076) into RPDO1 and sends it at once, the read unpacks TPDO1/TPDO2. The loop does not
change: it sees the same lifecycle, the same DriveOutput and the same Measurement.
"""
from __future__ import annotations

import enum

from elsd.daemon.state import DRIVE_DISABLED
from plant_emulator.params import ARMATURE_VOLTAGE

NEVER_ENABLED = 1 << 62      # enabled_cycle of an activation that has not enabled the drive


class DriveState(enum.Enum):
    """The adapter's lifecycle state (the daemon's side: what it has asked of the drive)."""
    UNCONFIGURED = "unconfigured"
    INACTIVE = "inactive"       # configured, no cyclic exchange
    ACTIVE = "active"           # the exchange runs every period, the power stage off
    ENABLED = "enabled"         # ... and the power stage follows the command
    FAULTED = "faulted"         # ... the power stage off until a reset


class Change(enum.Enum):
    CONFIGURE = "configure"
    ACTIVATE = "activate"
    ENABLE = "enable"
    DISABLE = "disable"
    DEACTIVATE = "deactivate"
    FAULT = "fault"
    RESET = "reset"


S, C = DriveState, Change
_LIFECYCLE: dict[DriveState, dict[Change, DriveState]] = {
    S.UNCONFIGURED: {C.CONFIGURE: S.INACTIVE},
    # nothing runs: disabling, deactivating, faulting change nothing (a fault in IDLE, the
    # loop's exit path)
    S.INACTIVE: {C.ACTIVATE: S.ACTIVE, C.DISABLE: S.INACTIVE, C.DEACTIVATE: S.INACTIVE,
                 C.FAULT: S.INACTIVE},
    # reset while ACTIVE: the drive reports a fault latched from earlier (its watchdog after a
    # run), the daemon has none of its own
    S.ACTIVE: {C.ENABLE: S.ENABLED, C.DISABLE: S.ACTIVE, C.DEACTIVATE: S.INACTIVE,
               C.FAULT: S.FAULTED, C.RESET: S.ACTIVE},
    S.ENABLED: {C.DISABLE: S.ACTIVE, C.DEACTIVATE: S.INACTIVE, C.FAULT: S.FAULTED},
    S.FAULTED: {C.DISABLE: S.FAULTED, C.DEACTIVATE: S.INACTIVE, C.FAULT: S.FAULTED,
                C.RESET: S.ACTIVE},
}
del S, C

# States with the cyclic exchange running.
CYCLIC = frozenset({DriveState.ACTIVE, DriveState.ENABLED, DriveState.FAULTED})


def lifecycle_transition(state: DriveState, change: Change) -> DriveState | None:
    """The state `change` leads to from `state`, or None if it is refused there."""
    return _LIFECYCLE[state].get(change)


class LifecycleRefused(RuntimeError):
    """A lifecycle request the adapter's state does not allow."""


class DriveAdapter:
    """The lifecycle bookkeeping every drive adapter shares; a protocol subclasses it and
    implements the per-period calls (`begin_cycle`, `read`, `write`), `heartbeat`, `estop`,
    `fault_names`, `frame_counts`, and the hooks `_configured` (configure's work: may raise
    ConfigError or OSError, nothing cyclic started) and `_reset` (carry a fault reset).

    state: the lifecycle state. active_cycle: the first period of the running exchange.
    enabled_cycle: its first period with the power stage on (NEVER_ENABLED before).
    deactivating: deactivate was asked; the exchange's last period is still to go out."""

    command_quantity = ARMATURE_VOLTAGE     # what write's command is (COMMAND_QUANTITIES)

    def __init__(self) -> None:
        self._set(DriveState.UNCONFIGURED)
        self.active_cycle = 0
        self.enabled_cycle = NEVER_ENABLED
        self.deactivating = False
        self.report = -1            # the drive's last m.drive_state (read keeps it)

    def _set(self, state: DriveState) -> None:
        # cyclic: the exchange runs this period (until the deactivating period has gone out);
        # enabled: the power stage is on. Plain bools: the loop asks every period, and an
        # enum's attribute or hash costs ~0.1 us each in CPython 3.11.
        self.state = state
        self.cyclic = state in CYCLIC
        self.enabled = state is DriveState.ENABLED

    def _change(self, change: Change) -> DriveState:
        target = lifecycle_transition(self.state, change)
        if target is None:
            raise LifecycleRefused(f"drive {change.value} refused in state {self.state.value}")
        return target

    def configure(self) -> None:
        target = self._change(Change.CONFIGURE)
        self._configured()
        self._set(target)

    def activate(self, cycle: int) -> None:
        self._set(self._change(Change.ACTIVATE))
        self.active_cycle = cycle
        self.enabled_cycle = NEVER_ENABLED
        self.deactivating = False

    def enable(self, cycle: int) -> None:
        target = self._change(Change.ENABLE)
        if self.report != DRIVE_DISABLED:
            raise LifecycleRefused(f"drive enable refused: the drive reports state {self.report}, "
                                   f"not ready ({DRIVE_DISABLED})")
        if self.deactivating:
            raise LifecycleRefused("drive enable refused: the exchange is ending")
        self._set(target)
        self.enabled_cycle = cycle

    def disable(self) -> None:
        self._set(self._change(Change.DISABLE))

    def deactivate(self) -> None:
        """The next begin_cycle is the exchange's last (power off, actuator held); then
        INACTIVE. Nothing cyclic running: INACTIVE at once."""
        target = self._change(Change.DEACTIVATE)
        if self.cyclic:
            self.deactivating = True
        else:
            self._set(target)

    def fault(self) -> None:
        self._set(self._change(Change.FAULT))

    def reset(self) -> None:
        self._set(self._change(Change.RESET))
        self._reset()

    def _deactivated(self) -> None:
        """The deactivating period went out: the exchange has ended."""
        self._set(DriveState.INACTIVE)
        self.deactivating = False

    def _configured(self) -> None:
        pass

    def _reset(self) -> None:
        pass
