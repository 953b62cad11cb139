"""CiA 402 (CANopen drive profile) for a drive in cyclic synchronous torque mode, master side.

Pure code, no bus: the statusword decoded as the profile defines it, the controlword sequence
that brings a drive to Operation enabled as a state machine stepped once per control period
(never blocking, a timeout per transition), the drive's torque units, EMCY frames, and the PDO
layouts resolved once from the object dictionary so that the per-period path is one
`struct` call per frame, not canopen's per-variable objects (tests/bench/bench_cia402.py measures
both). The SDO start-up (device type, identity, mapping, mode 10) and the bus belong to the
drive adapter that uses this module; `canopen` is used there and here only to read the EDS.

Statusword (CiA 402, object 0x6041): the state is bits 0-3, 5, 6 under the masks below; bit 4
voltage enabled, 7 warning, 8 manufacturer-specific (several drives report "in sync with the
SYNC" there in the cyclic modes, so it is decoded but no decision rests on it), 9 remote (0:
the drive is in local control and ignores the controlword), 10 target reached, 11 internal
limit active, 12 in the cyclic synchronous modes "drive follows the command value" (0: the
target is ignored, e.g. while HALT is set).
"""
from __future__ import annotations

import enum
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cache
from importlib import resources
from typing import NamedTuple

import canopen
from canopen.objectdictionary import ObjectDictionary, datatypes

EDS_NAME = "cia402_drive.eds"       # the emulated drive's EDS (elsd/data)

# --- Objects and constants ------------------------------------------------------------------
DEVICE_TYPE = 0x1000
ERROR_REGISTER = 0x1001
CYCLE_PERIOD = 0x1006               # us
SYNC_WINDOW = 0x1007                # us
CONSUMER_HEARTBEAT = 0x1016
PRODUCER_HEARTBEAT = 0x1017         # ms
IDENTITY = 0x1018
SYNC_COUNTER_OVERFLOW = 0x1019      # the SYNC's 1-byte counter runs 1..this
ERROR_CODE = 0x603F
CONTROLWORD = 0x6040
STATUSWORD = 0x6041
QUICK_STOP_OPTION = 0x605A
MODES_OF_OPERATION = 0x6060
MODES_DISPLAY = 0x6061
POSITION_ACTUAL = 0x6064
VELOCITY_ACTUAL = 0x606C
TARGET_TORQUE = 0x6071              # INTEGER16, 0.1 % of MOTOR_RATED_TORQUE
MAX_TORQUE = 0x6072                 # UNSIGNED16, 0.1 % of MOTOR_RATED_TORQUE
MOTOR_RATED_TORQUE = 0x6076         # UNSIGNED32, mN*m
TORQUE_ACTUAL = 0x6077              # INTEGER16, 0.1 % of MOTOR_RATED_TORQUE
MAX_MOTOR_SPEED = 0x6080
INTERPOLATION_PERIOD = 0x60C2
SUPPORTED_DRIVE_MODES = 0x6502

PROFILE_NUMBER = 402                # low 16 bits of 0x1000
MODE_CST = 10                       # 0x6060 / 0x6061: cyclic synchronous torque
SUPPORTS_CST = 1 << 9               # 0x6502 bit 9

SYNC_COB_ID = 0x80
SYNC_COUNTER_MODULUS = 240          # 0x1019: 240 = 15 x 16, so the counter's cycle nibble
                                    # (below) stays continuous across its wrap
EMCY_BASE, RPDO1_BASE, TPDO1_BASE, TPDO2_BASE, HEARTBEAT_BASE = 0x80, 0x200, 0x180, 0x280, 0x700


def is_cia402(device_type: int) -> bool:
    """0x1000: the low 16 bits carry the device profile number."""
    return device_type & 0xFFFF == PROFILE_NUMBER


def supports_cst(supported_modes: int) -> bool:
    return bool(supported_modes & SUPPORTS_CST)


def sync_counter(cycle: int) -> int:
    """The counter the SYNC of control cycle `cycle` carries: 1..240 (CiA 301 0x1019)."""
    return cycle % SYNC_COUNTER_MODULUS + 1


def cycle_nibble(counter: int) -> int:
    """The control cycle mod 16 of a SYNC with this counter: the E2E counter the DBC nodes
    answer it with (240 is a multiple of 16, so this equals cycle & 0xF across the wrap)."""
    return (counter - 1) & 0x0F


def interpolation_period(period_s: float) -> tuple[int, int]:
    """0x60C2 (value, index): period = value x 10^index s, value 1..255 (ms to us)."""
    for index in (-3, -4, -5, -6):
        value = period_s / 10.0 ** index
        if abs(value - round(value)) < 1e-6 and 1 <= round(value) <= 255:
            return round(value), index
    raise ValueError(f"period {period_s:g} s is not a whole number of ms, 100 us, 10 us or us"
                     f" up to 255 (0x60C2)")


# --- Statusword -----------------------------------------------------------------------------
class DriveState(enum.Enum):
    """The CiA 402 device states with the statusword (mask, value) that identifies each."""
    NOT_READY_TO_SWITCH_ON = (0x4F, 0x00)
    SWITCH_ON_DISABLED = (0x4F, 0x40)
    READY_TO_SWITCH_ON = (0x6F, 0x21)
    SWITCHED_ON = (0x6F, 0x23)
    OPERATION_ENABLED = (0x6F, 0x27)
    QUICK_STOP_ACTIVE = (0x6F, 0x07)
    FAULT_REACTION_ACTIVE = (0x4F, 0x0F)
    FAULT = (0x4F, 0x08)

    @property
    def mask(self) -> int:
        return self.value[0]

    @property
    def pattern(self) -> int:
        return self.value[1]


def _state_table() -> tuple[DriveState | None, ...]:
    """State for each value of the statusword's low 7 bits; None where the profile has none."""
    table = []
    for low in range(0x80):
        matches = [s for s in DriveState if low & s.mask == s.pattern]
        assert len(matches) <= 1, (low, matches)
        table.append(matches[0] if matches else None)
    return tuple(table)


_STATE_OF_LOW_BITS = _state_table()

SW_VOLTAGE_ENABLED = 1 << 4
SW_QUICK_STOP = 1 << 5              # 0 while a quick stop is active
SW_WARNING = 1 << 7
SW_IN_SYNC = 1 << 8                 # manufacturer-specific, see the module header
SW_REMOTE = 1 << 9
SW_TARGET_REACHED = 1 << 10
SW_INTERNAL_LIMIT = 1 << 11
SW_FOLLOWS_TARGET = 1 << 12         # cyclic synchronous modes


def drive_state(statusword: int) -> DriveState | None:
    """The device state the statusword shows, or None for a combination the profile lacks."""
    return _STATE_OF_LOW_BITS[statusword & 0x7F]


class Status(NamedTuple):
    state: DriveState | None
    voltage_enabled: bool
    warning: bool
    in_sync: bool
    remote: bool
    target_reached: bool
    internal_limit: bool
    follows_target: bool


def decode_statusword(statusword: int) -> Status:
    return Status(drive_state(statusword), bool(statusword & SW_VOLTAGE_ENABLED),
                  bool(statusword & SW_WARNING), bool(statusword & SW_IN_SYNC),
                  bool(statusword & SW_REMOTE), bool(statusword & SW_TARGET_REACHED),
                  bool(statusword & SW_INTERNAL_LIMIT), bool(statusword & SW_FOLLOWS_TARGET))


# --- Controlword ----------------------------------------------------------------------------
CW_SHUTDOWN = 0x06
CW_SWITCH_ON = 0x07
CW_ENABLE_OPERATION = 0x0F
CW_DISABLE_VOLTAGE = 0x00
CW_QUICK_STOP = 0x02
CW_FAULT_RESET = 0x80               # acts on its rising edge
CW_HALT = 0x100


class Target(enum.Enum):
    """What the master asks of the drive."""
    DISABLED = "disabled"               # Switch on disabled, no voltage on the motor
    SWITCHED_ON = "switched on"         # ready: power stage on, no torque (the daemon's ACTIVE)
    OPERATION_ENABLED = "enabled"       # torque follows the target
    QUICK_STOP = "quick stop"           # drive's quick-stop reaction, then Switch on disabled


S = DriveState
# (state, target) -> (controlword, the state it should bring, None: stay)
_STEP: dict[tuple[DriveState, Target], tuple[int, DriveState | None]] = {
    (S.SWITCH_ON_DISABLED, Target.OPERATION_ENABLED): (CW_SHUTDOWN, S.READY_TO_SWITCH_ON),
    (S.READY_TO_SWITCH_ON, Target.OPERATION_ENABLED): (CW_SWITCH_ON, S.SWITCHED_ON),
    (S.SWITCHED_ON, Target.OPERATION_ENABLED): (CW_ENABLE_OPERATION, S.OPERATION_ENABLED),
    (S.OPERATION_ENABLED, Target.OPERATION_ENABLED): (CW_ENABLE_OPERATION, None),
    # from quick stop a master goes back through Switch on disabled, never straight back on
    (S.QUICK_STOP_ACTIVE, Target.OPERATION_ENABLED): (CW_DISABLE_VOLTAGE, S.SWITCH_ON_DISABLED),
    (S.SWITCH_ON_DISABLED, Target.SWITCHED_ON): (CW_SHUTDOWN, S.READY_TO_SWITCH_ON),
    (S.READY_TO_SWITCH_ON, Target.SWITCHED_ON): (CW_SWITCH_ON, S.SWITCHED_ON),
    (S.SWITCHED_ON, Target.SWITCHED_ON): (CW_SWITCH_ON, None),
    (S.OPERATION_ENABLED, Target.SWITCHED_ON): (CW_SWITCH_ON, S.SWITCHED_ON),   # disable operation
    (S.QUICK_STOP_ACTIVE, Target.SWITCHED_ON): (CW_DISABLE_VOLTAGE, S.SWITCH_ON_DISABLED),
    (S.SWITCH_ON_DISABLED, Target.DISABLED): (CW_DISABLE_VOLTAGE, None),
    (S.READY_TO_SWITCH_ON, Target.DISABLED): (CW_DISABLE_VOLTAGE, S.SWITCH_ON_DISABLED),
    (S.SWITCHED_ON, Target.DISABLED): (CW_DISABLE_VOLTAGE, S.SWITCH_ON_DISABLED),
    (S.OPERATION_ENABLED, Target.DISABLED): (CW_DISABLE_VOLTAGE, S.SWITCH_ON_DISABLED),
    (S.QUICK_STOP_ACTIVE, Target.DISABLED): (CW_DISABLE_VOLTAGE, S.SWITCH_ON_DISABLED),
    (S.SWITCH_ON_DISABLED, Target.QUICK_STOP): (CW_DISABLE_VOLTAGE, None),
    (S.READY_TO_SWITCH_ON, Target.QUICK_STOP): (CW_QUICK_STOP, S.SWITCH_ON_DISABLED),
    (S.SWITCHED_ON, Target.QUICK_STOP): (CW_QUICK_STOP, S.SWITCH_ON_DISABLED),
    (S.OPERATION_ENABLED, Target.QUICK_STOP): (CW_QUICK_STOP, S.QUICK_STOP_ACTIVE),
    (S.QUICK_STOP_ACTIVE, Target.QUICK_STOP): (CW_QUICK_STOP, None),
}
del S

# a state the drive leaves by itself: the master only waits (with the same timeout)
_TRANSIENT = {DriveState.NOT_READY_TO_SWITCH_ON: DriveState.SWITCH_ON_DISABLED}
_FAULT_STATES = (DriveState.FAULT_REACTION_ACTIVE, DriveState.FAULT)
_NEEDS_REMOTE = (Target.SWITCHED_ON, Target.OPERATION_ENABLED)    # the drive must obey


class Sequencer:
    """The master's half of the CiA 402 state machine: one `step(statusword)` per period.

    `step` returns the controlword to send in this period's RPDO. The target is set by
    `enable()`, `switch_on()`, `disable()`, `quick_stop()`; `reset_fault()` asks for one fault reset (bit 7
    low for a period, then high until the drive leaves Fault). Anything the drive does that
    was not asked for ends with the target DISABLED and `refusal` set to one line saying why:
    a transition not made within `timeout_periods`, an undefined statusword, the drive in local
    control, Operation enabled lost while enabled, a fault. `refusal` stays until the next
    request. Only `enabled` (Operation enabled, asked for, HALT off) allows a torque command.
    """

    def __init__(self, timeout_periods: int):
        if timeout_periods < 1:
            raise ValueError(f"CiA 402 transition timeout must be >= 1 period, got {timeout_periods}")
        self.timeout_periods = timeout_periods
        self.target = Target.DISABLED
        self.halt = False
        self.state: DriveState | None = None
        self.refusal: str | None = None
        self._reset_requested = False
        self._reset_edge_sent = False
        self._controlword = CW_DISABLE_VOLTAGE
        self._waiting_for: DriveState | None = None
        self._waited = 0

    # requests
    def enable(self) -> None:
        self._request(Target.OPERATION_ENABLED)

    def switch_on(self) -> None:
        self._request(Target.SWITCHED_ON)

    def disable(self) -> None:
        self._request(Target.DISABLED)

    def quick_stop(self) -> None:
        self._request(Target.QUICK_STOP)

    def reset_fault(self) -> None:
        self.refusal = None
        self._reset_requested, self._reset_edge_sent = True, False

    def _request(self, target: Target) -> None:
        self.target = target
        self.refusal = None

    @property
    def resetting(self) -> bool:
        """A fault reset was asked for and the drive has not left Fault yet."""
        return self._reset_requested

    @property
    def enabled(self) -> bool:
        return (self.state is DriveState.OPERATION_ENABLED
                and self.target is Target.OPERATION_ENABLED and not self.halt)

    def _refuse(self, reason: str) -> None:
        self.target = Target.DISABLED
        if self.refusal is None:            # the first cause is the one to log
            self.refusal = reason
        self._waiting_for = None

    def step(self, statusword: int) -> int:
        state = drive_state(statusword)
        previous, self.state = self.state, state
        if state is None:
            self._refuse(f"statusword 0x{statusword:04X} shows no CiA 402 state")
            return self._send(CW_DISABLE_VOLTAGE)
        if state in _FAULT_STATES:
            if previous not in _FAULT_STATES:
                self._refuse(f"drive entered {state.name} (its EMCY carries the 0x603F code)")
            if state is DriveState.FAULT_REACTION_ACTIVE:
                return self._send(CW_DISABLE_VOLTAGE, DriveState.FAULT, "fault reaction")
            if not self._reset_requested:
                return self._send(CW_DISABLE_VOLTAGE)
            if not self._reset_edge_sent and self._controlword & CW_FAULT_RESET:
                return self._send(CW_DISABLE_VOLTAGE)      # low first: bit 7 acts on an edge
            self._reset_edge_sent = True
            return self._send(CW_FAULT_RESET, DriveState.SWITCH_ON_DISABLED, "fault reset")
        self._reset_requested = self._reset_edge_sent = False
        if self.target in _NEEDS_REMOTE and not statusword & SW_REMOTE:
            self._refuse("drive in local control (statusword bit 9 remote = 0)")
        if (previous is DriveState.OPERATION_ENABLED and state is not previous
                and self.target is Target.OPERATION_ENABLED):
            self._refuse(f"drive left OPERATION_ENABLED for {state.name} unasked")
        if state in _TRANSIENT:
            return self._send(CW_DISABLE_VOLTAGE, _TRANSIENT[state], "start-up")
        controlword, goal = _STEP[state, self.target]
        if self.halt and controlword == CW_ENABLE_OPERATION:
            controlword |= CW_HALT
        return self._send(controlword, goal)

    def _send(self, controlword: int, goal: DriveState | None = None, what: str = "") -> int:
        """Send `controlword`; with a `goal`, count the periods the drive takes to reach it.
        `what` names the request in a refusal (default: the controlword)."""
        if goal is None:
            self._waiting_for = None
        else:
            if self._waiting_for is not goal:
                self._waiting_for, self._waited = goal, 0
            self._waited += 1
            if self._waited > self.timeout_periods:
                if self.refusal is None:
                    what = what or f"controlword 0x{controlword:04X}"
                    self.refusal = (f"{what} refused: drive still in {self.state.name} after"
                                    f" {self.timeout_periods} periods, expected {goal.name}")
                self.target = Target.DISABLED
                self._reset_requested = self._reset_edge_sent = False
                self._waiting_for = None
                controlword = CW_DISABLE_VOLTAGE
        self._controlword = controlword
        return controlword


# --- Torque units ---------------------------------------------------------------------------
class TorqueScale:
    """Motor torque in N*m <-> the drive's INTEGER16 in 0.1 % of 0x6076 (mN*m), clamped to
    +-0x6072. `target_raw` rounds to the nearest unit and records what it did: `saturated`
    (the request was beyond 0x6072 and the limit was sent), `saturations` (count), and
    `rounding_nm` (what was sent minus what was asked, below saturation)."""

    def __init__(self, rated_torque_mnm: int, max_torque_permille: int):
        if not 0 < rated_torque_mnm < 1 << 32:
            raise ValueError(f"0x6076 motor rated torque must be 1..2^32-1 mN*m,"
                             f" got {rated_torque_mnm}")
        if not 0 < max_torque_permille < 1 << 16:
            raise ValueError(f"0x6072 max torque must be 1..65535 (0.1 % of rated),"
                             f" got {max_torque_permille}")
        self.rated_torque_mnm = rated_torque_mnm
        self.limit_raw = min(max_torque_permille, 0x7FFF)
        self.nm_per_raw = rated_torque_mnm * 1e-6        # 0.1 % of rated, mN*m -> N*m
        self._raw_per_nm = 1.0 / self.nm_per_raw
        self.saturated = False
        self.saturations = 0
        self.rounding_nm = 0.0

    @property
    def limit_nm(self) -> float:
        return self.limit_raw * self.nm_per_raw

    def target_raw(self, torque_nm: float) -> int:
        raw = round(torque_nm * self._raw_per_nm)
        limit = self.limit_raw
        if raw > limit or raw < -limit:
            raw = limit if raw > 0 else -limit
            self.saturated = True
            self.saturations += 1
            self.rounding_nm = 0.0
        else:
            self.saturated = False
            self.rounding_nm = raw * self.nm_per_raw - torque_nm
        return raw

    def to_nm(self, raw: int) -> float:
        return raw * self.nm_per_raw


# --- EMCY -----------------------------------------------------------------------------------
EMCY_NO_ERROR = 0x0000              # sent on a fault reset
EMCY_HEARTBEAT = 0x8130             # CiA 301: life guard or heartbeat error
EMCY_RPDO_TIMEOUT = 0x8250          # CiA 301: RPDO timeout
EMCY_SPEED = 0x8400                 # CiA 402: velocity speed controller (overspeed)
EMCY_SYNC = 0x8700                  # CiA 402: sync controller (SYNC missing)
ERROR_REGISTER_GENERIC, ERROR_REGISTER_COMMUNICATION = 0x01, 0x10

_EMCY = struct.Struct("<HB5s")


class Emergency(NamedTuple):
    code: int               # 0x603F
    register: int           # 0x1001
    manufacturer: bytes


def encode_emcy(code: int, register: int, manufacturer: bytes = bytes(5)) -> bytes:
    return _EMCY.pack(code, register, manufacturer)


def decode_emcy(data: bytes) -> Emergency:
    if len(data) != 8:
        raise ValueError(f"EMCY frame must carry 8 bytes, got {len(data)}")
    return Emergency(*_EMCY.unpack(data))


# --- PDO layouts ----------------------------------------------------------------------------
_STRUCT_CODE = {datatypes.INTEGER8: "b", datatypes.INTEGER16: "h", datatypes.INTEGER32: "i",
                datatypes.UNSIGNED8: "B", datatypes.UNSIGNED16: "H", datatypes.UNSIGNED32: "I"}

# What the daemon maps (and the EDS's default mapping): index, in frame order. The statusword
# every SYNC is what the loop needs each period; torque actual (a plausibility value, never the
# feedback: the shaft sensor is) and the speed every TPDO2_EVERY-th SYNC keep the worst-case
# bus load at 1 kHz, 1 Mbit/s under 60 % with the SYNC counter (docs/protocol.md section 9).
RPDO1_OBJECTS = (CONTROLWORD, TARGET_TORQUE)
TPDO1_OBJECTS = (STATUSWORD,)
TPDO2_OBJECTS = (TORQUE_ACTUAL, VELOCITY_ACTUAL)
TPDO2_EVERY = 20                    # TPDO2's transmission type: SYNCs 20, 40, ... after NMT start
# (communication parameter, mapping parameter) of each PDO
PDO_PARAMETERS = {"RPDO1": (0x1400, 0x1600), "TPDO1": (0x1800, 0x1A00),
                  "TPDO2": (0x1801, 0x1A01)}


@dataclass(frozen=True)
class PdoLayout:
    """One PDO resolved for the hot path: COB-ID, the mapped objects, one struct, and its
    transmission type (synchronous: sent or applied every n-th SYNC)."""
    name: str
    cob_id: int
    objects: tuple[int, ...]
    codec: struct.Struct
    transmission_type: int = 1

    @property
    def length(self) -> int:
        return self.codec.size

    @property
    def mapping_entries(self) -> tuple[int, ...]:
        """The UNSIGNED32 values of 0x16xx/0x1Axx sub 1..n: index << 16 | sub << 8 | bits."""
        return tuple(index << 16 | 8 * struct.calcsize("<" + code)
                     for index, code in zip(self.objects, self.codec.format[1:]))


def pdo_layout(od: ObjectDictionary, name: str, cob_id: int, objects: Sequence[int],
               transmission_type: int = 1) -> PdoLayout:
    """Layout of a PDO mapping `objects` (sub-index 0 each), with their types from `od`."""
    if not 1 <= transmission_type <= 240:
        raise ValueError(f"{name}: transmission type must be 1..240 SYNCs, got {transmission_type}")
    codes = []
    for index in objects:
        if index not in od:
            raise ValueError(f"{name}: object 0x{index:04X} is not in the object dictionary")
        variable = od[index]
        if not isinstance(variable, canopen.objectdictionary.ODVariable) or not variable.pdo_mappable:
            raise ValueError(f"{name}: object 0x{index:04X} is not a PDO-mappable variable")
        if variable.data_type not in _STRUCT_CODE:
            raise ValueError(f"{name}: object 0x{index:04X} has data type"
                             f" 0x{variable.data_type:X}, not an integer PDOs here carry")
        codes.append(_STRUCT_CODE[variable.data_type])
    codec = struct.Struct("<" + "".join(codes))
    if codec.size > 8:
        raise ValueError(f"{name}: {codec.size} bytes do not fit a classic CAN frame")
    return PdoLayout(name, cob_id, tuple(objects), codec, transmission_type)


class CstLayouts(NamedTuple):
    rpdo1: PdoLayout        # controlword, target torque
    tpdo1: PdoLayout        # statusword, every SYNC
    tpdo2: PdoLayout        # torque actual, velocity actual, every TPDO2_EVERY-th SYNC


def cst_layouts(od: ObjectDictionary, node_id: int) -> CstLayouts:
    if not 1 <= node_id <= 127:
        raise ValueError(f"CANopen node id must be 1..127, got {node_id}")
    return CstLayouts(pdo_layout(od, "RPDO1", RPDO1_BASE + node_id, RPDO1_OBJECTS),
                      pdo_layout(od, "TPDO1", TPDO1_BASE + node_id, TPDO1_OBJECTS),
                      pdo_layout(od, "TPDO2", TPDO2_BASE + node_id, TPDO2_OBJECTS,
                                 TPDO2_EVERY))


def default_eds_path() -> str:
    return str(resources.files("elsd") / "data" / EDS_NAME)


@cache
def default_od(node_id: int) -> ObjectDictionary:
    """The emulated drive's object dictionary, shared read-only: copy it to change it."""
    return canopen.import_od(default_eds_path(), node_id)


# --- What a drive's EDS must have --------------------------------------------------------------
# the objects the master's SDO start-up reads or writes (the mapped ones: the PDO layouts)
STARTUP_OBJECTS = (DEVICE_TYPE, IDENTITY, SUPPORTED_DRIVE_MODES, MOTOR_RATED_TORQUE, MAX_TORQUE,
                   MODES_OF_OPERATION, MODES_DISPLAY, CYCLE_PERIOD, SYNC_WINDOW, INTERPOLATION_PERIOD,
                   PRODUCER_HEARTBEAT, CONSUMER_HEARTBEAT,
                   *(index for pair in PDO_PARAMETERS.values() for index in pair))


def check_od(od: ObjectDictionary, node_id: int) -> CstLayouts:
    """The CST layouts of a drive's object dictionary, or ValueError naming what is wrong: an
    object the start-up needs is missing, 0x1000 or 0x6502 (where the EDS gives a value) say
    it is not a CiA 402 drive or has no CST, a mapped object cannot be carried."""
    for index in STARTUP_OBJECTS:
        if index not in od:
            raise ValueError(f"object 0x{index:04X} ({_OBJECT_NAMES.get(index, 'PDO parameter')})"
                             f" is not in the object dictionary")
    device_type = getattr(od[DEVICE_TYPE], "default", None)
    if isinstance(device_type, int) and not is_cia402(device_type):
        raise ValueError(f"0x1000 device type 0x{device_type:08X} is not a CiA 402 drive"
                         f" (profile {device_type & 0xFFFF}, expected {PROFILE_NUMBER})")
    modes = getattr(od[SUPPORTED_DRIVE_MODES], "default", None)
    if isinstance(modes, int) and not supports_cst(modes):
        raise ValueError(f"0x6502 supported drive modes 0x{modes:08X} has no cyclic synchronous"
                         f" torque (bit 9)")
    return cst_layouts(od, node_id)


_OBJECT_NAMES = {DEVICE_TYPE: "device type", IDENTITY: "identity",
                 SUPPORTED_DRIVE_MODES: "supported drive modes",
                 MOTOR_RATED_TORQUE: "motor rated torque", MAX_TORQUE: "max torque",
                 MODES_OF_OPERATION: "modes of operation",
                 MODES_DISPLAY: "modes of operation display", CYCLE_PERIOD: "cycle period",
                 SYNC_WINDOW: "synchronous window", INTERPOLATION_PERIOD: "interpolation period",
                 PRODUCER_HEARTBEAT: "producer heartbeat time",
                 CONSUMER_HEARTBEAT: "consumer heartbeat time"}
