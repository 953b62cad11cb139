"""The emulated CiA 402 drive on the bench's CAN bus: canopen's LocalNode around a Cia402Drive,
in one thread and on plant time.

LocalNode gives the SDO server (the EDS's objects; the drive's live values through a read
callback, the parameters it acts on through a write callback), the NMT slave and the EMCY
producer. Nothing of canopen runs by itself: the emulator's serve loop hands each CANopen frame
to `receive` (which passes it to `network.notify`), the node's sends go out through the
Bench's `send`, and time is whatever the caller says it is (plant time), so the drive behaves
the same in lock-step as in real time. The heartbeat is therefore produced here, every 0x1017
of plant time, not by canopen's periodic-send thread.

The PDOs are ours, packed with layouts resolved once from the mapping records of the node's
own EDS (whatever map that file fixes): LocalNode keeps TPDO data apart from what SDO reads
(canopen issues #558, #328) and applies an RPDO on arrival rather than at the SYNC (#400),
which a drive in a synchronous mode must not do. The mapping is static: writing 0x16xx/0x1Axx
with the mapping the EDS gives is accepted, anything else is aborted with 0x06040041 (object
cannot be mapped), as such a drive answers. Transmission types 1..240 may be written; a TPDO of
type n goes out on every n-th SYNC counted from NMT start. PDOs flow only in NMT OPERATIONAL;
EMCY in PRE-OPERATIONAL and OPERATIONAL; in STOPPED only NMT and the heartbeat.

Choices a real drive makes too: leaving OPERATIONAL while the power stage is on switches it off
(0x6007 abort connection option "disable voltage"); reset node restores every object to the
EDS and the drive to Not ready to switch on, reset communication the 0x1000-0x1FFF objects;
both send the boot-up and end in PRE-OPERATIONAL. 0x6060 = 10 is refused (0x06090030) when
0x6502 lacks the CST bit.
"""
from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import can
import canopen
from canopen.nmt import NmtSlave
from canopen.objectdictionary import ObjectDictionary
from canopen.sdo import SdoAbortedError

from elsd.protocol import cia402 as c
from plant_emulator.cia402_drive import Cia402Drive

ABORT_CANNOT_MAP = 0x06040041
ABORT_VALUE_RANGE = 0x06090030
MASTER_NODE_ID = 1
NMT_COB_ID = 0x000
NMT_PRE_OPERATIONAL, NMT_OPERATIONAL, NMT_STOPPED, NMT_INITIALISING = 127, 5, 4, 0
RESET_NODE, RESET_COMMUNICATION = 0x81, 0x82
INCREMENTS_PER_TURN = 65536         # 0x6064 / 0x606C: the EDS's encoder resolution
_INC_PER_RAD = INCREMENTS_PER_TURN / (2.0 * math.pi)
_RAD_S_PER_RPM = 2.0 * math.pi / 60.0
_PDOS = (("RPDO1", 0x1400, 0x1600), ("TPDO1", 0x1800, 0x1A00), ("TPDO2", 0x1801, 0x1A01))
_COMMUNICATION = range(0x1000, 0x2000)


@dataclass(frozen=True)
class FaultInjections:
    """Test faults at instants of plant time (None: off); each acts once."""
    emcy_at_s: float | None = None         # the drive raises a fault with EMCY `emcy_code`
    emcy_code: int = 0x2310
    heartbeat_stop_s: float | None = None  # the drive's heartbeat producer falls silent
    leave_operation_at_s: float | None = None  # Operation enabled -> Switch on disabled, unasked


@dataclass
class Pdo:
    layout: c.PdoLayout
    mapping: int                # 0x16xx / 0x1Axx
    communication: int          # 0x14xx / 0x18xx
    transmission_type: int
    valid: bool = True          # COB-ID bit 31 clear


class DriveDictionary:
    """The EDS read and checked once: what the node needs from it, or ValueError naming the
    object. Only the node's own needs are checked (RPDO1 carrying 0x6040 and 0x6071, the PDOs
    resolving); a device type or supported modes a master should refuse are left as written."""

    def __init__(self, eds: str | Path, node_id: int):
        if not 1 <= node_id <= 127:
            raise ValueError(f"CANopen node id must be 1..127, got {node_id}")
        self.path = str(eds)
        self.node_id = node_id
        try:
            self.od = canopen.import_od(self.path, node_id)
        except (OSError, ValueError, KeyError) as exc:
            raise ValueError(f"cannot read the EDS: {exc}") from None
        for index in (c.DEVICE_TYPE, c.CONTROLWORD, c.STATUSWORD, c.TARGET_TORQUE,
                      c.MOTOR_RATED_TORQUE, c.MAX_TORQUE, c.MAX_MOTOR_SPEED,
                      c.SUPPORTED_DRIVE_MODES, c.MODES_OF_OPERATION, c.PRODUCER_HEARTBEAT):
            if index not in self.od:
                raise ValueError(f"object 0x{index:04X} is missing")
        self.pdos = {name: self._pdo(name, comm, mapping) for name, comm, mapping in _PDOS}
        rpdo = self.pdos["RPDO1"].layout.objects
        for index in (c.CONTROLWORD, c.TARGET_TORQUE):
            if index not in rpdo:
                raise ValueError(f"RPDO1 (0x1600) does not map 0x{index:04X}")

    def default(self, index: int, subindex: int = 0) -> int:
        entry = self.od[index]
        variable = entry if isinstance(entry, canopen.objectdictionary.ODVariable) else entry[subindex]
        value = variable.value if variable.value is not None else variable.default
        return int(value or 0)

    def _pdo(self, name: str, communication: int, mapping: int) -> Pdo:
        for index in (communication, mapping):
            if index not in self.od:
                raise ValueError(f"{name}: object 0x{index:04X} is missing")
        objects = []
        for sub in range(1, self.default(mapping, 0) + 1):
            entry = self.default(mapping, sub)
            index, subindex, bits = entry >> 16, entry >> 8 & 0xFF, entry & 0xFF
            if subindex != 0 or index not in self.od:
                raise ValueError(f"{name}: 0x{mapping:04X} sub {sub} maps 0x{index:04X}"
                                 f" sub {subindex}, not an object of this drive")
            if len(self.od[index]) != bits:
                raise ValueError(f"{name}: 0x{mapping:04X} sub {sub} gives {bits} bits for"
                                 f" 0x{index:04X}, its type has {len(self.od[index])}")
            objects.append(index)
        cob_id = self.default(communication, 1) & 0x7FF
        layout = c.pdo_layout(self.od, name, cob_id, objects)
        kind = self.default(communication, 2)
        if not 1 <= kind <= 240:
            raise ValueError(f"{name}: transmission type {kind} (0x{communication:04X} sub 2);"
                             f" this drive runs synchronous PDOs, 1..240")
        return Pdo(layout, mapping, communication, kind)


class _PlantTimeNmt(NmtSlave):
    """LocalNode's NMT slave without its heartbeat thread: Cia402Node produces the heartbeat
    on plant time; here only the producer time is kept. `code` is the state as the heartbeat
    byte carries it (canopen keeps it in `_state`; its public `state` is the name)."""

    @property
    def code(self) -> int:
        return self._state

    def enter(self, code: int) -> None:
        """A state the node enters by itself (boot-up: INITIALISING, then PRE-OPERATIONAL)."""
        self._state = code

    def start_heartbeat(self, heartbeat_time_ms: int) -> None:
        self._heartbeat_time_ms = heartbeat_time_ms

    def stop_heartbeat(self) -> None:
        pass

    def update_heartbeat(self) -> None:
        pass


class _SendThrough:
    """What canopen's Network calls `bus`: only `send`, into the Bench's output."""

    def __init__(self, send: Callable[[can.Message], None]):
        self._send = send

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._send(msg)


def canopen_filters(node_id: int) -> list[dict]:
    """The CANopen frames the drive listens to, as python-can acceptance filters."""
    ids = (NMT_COB_ID, c.SYNC_COB_ID, 0x600 + node_id, c.RPDO1_BASE + node_id,
           c.HEARTBEAT_BASE + MASTER_NODE_ID)
    return [{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in ids]


class Cia402Node:
    """One CiA 402 drive node. Inputs: `receive(msg, t)` for its CANopen frames, `sync(t)` at
    each SYNC, `supervise(t, omega_m)` between them, `feedback(...)` with the plant's values.
    Output: `torque_demand_nm`, the motor torque asked of the current loop."""

    def __init__(self, dictionary: DriveDictionary, send: Callable[[can.Message], None], *,
                 faults: FaultInjections = FaultInjections(), t: float = 0.0,
                 rpdo_timeout_periods: int = 3, sync_timeout_periods: int = 10):
        self.dictionary = dictionary
        self.rpdo_timeout_periods = rpdo_timeout_periods
        self.sync_timeout_periods = sync_timeout_periods
        self.node_id = node_id = dictionary.node_id
        self.faults = faults
        self.network = canopen.Network(bus=_SendThrough(send))
        self.node = canopen.LocalNode(node_id, dictionary.od)
        self.node._write_callbacks.clear()      # LocalNode's NMT would start a send thread
        self.node.nmt = _PlantTimeNmt(node_id, self.node)
        self.node.add_read_callback(self._read)
        self.node.add_write_callback(self._write)
        self.network.add_node(self.node)
        self.network.subscribe(c.HEARTBEAT_BASE + MASTER_NODE_ID, self._on_master_heartbeat)
        self.sdo_cob_id = 0x600 + node_id
        self.rpdo_cob_id = dictionary.pdos["RPDO1"].layout.cob_id
        rpdo = dictionary.pdos["RPDO1"].layout.objects
        self._controlword_at = rpdo.index(c.CONTROLWORD)
        self._target_at = rpdo.index(c.TARGET_TORQUE)
        self.counts = Counter()
        self.emcy_codes: list[int] = []
        self.torque_actual_nm = 0.0
        self.position_inc = 0
        self.velocity_inc_s = 0
        self._live = {c.STATUSWORD: lambda: self.drive.statusword,
                      c.MODES_DISPLAY: lambda: self.drive.mode_display,
                      c.ERROR_CODE: lambda: self.drive.error_code,
                      c.ERROR_REGISTER: lambda: self.drive.error_register,
                      c.CONTROLWORD: lambda: self.drive.controlword,
                      c.TARGET_TORQUE: lambda: self.drive.target_raw,
                      c.TORQUE_ACTUAL: self._torque_actual_raw,
                      c.POSITION_ACTUAL: lambda: self.position_inc,
                      c.VELOCITY_ACTUAL: lambda: self.velocity_inc_s}
        self._tpdos = [(dictionary.pdos[name], tuple(self._live[i] for i in
                                                    dictionary.pdos[name].layout.objects))
                       for name in ("TPDO1", "TPDO2")]
        for pdo, _ in self._tpdos:
            missing = [i for i in pdo.layout.objects if i not in self._live]
            if missing:
                raise ValueError(f"{pdo.layout.name} maps 0x{missing[0]:04X}, which this drive"
                                 f" does not produce")
        self._injected: list[tuple[float, Callable[[], None]]] = sorted(
            (at, act) for at, act in ((faults.emcy_at_s, self._inject_emcy),
                                      (faults.heartbeat_stop_s, self._stop_heartbeat),
                                      (faults.leave_operation_at_s, self._leave_operation))
            if at is not None)
        self._heartbeat_stopped = False
        self._now = t
        self._reset_application(t)
        self._boot(t)

    # --- state --------------------------------------------------------------------------------
    @property
    def nmt_state(self) -> str:
        return self.node.nmt.state

    @property
    def operational(self) -> bool:
        return self.node.nmt.code == NMT_OPERATIONAL

    @property
    def torque_demand_nm(self) -> float:
        return self.drive.torque_demand_nm

    def feedback(self, torque_actual_nm: float, theta_m: float, omega_m: float) -> None:
        """The plant's values the drive measures, for the next TPDOs and SDO reads."""
        self.torque_actual_nm = torque_actual_nm
        self.position_inc = _int32(theta_m * _INC_PER_RAD)
        self.velocity_inc_s = _int32(omega_m * _INC_PER_RAD)

    # --- frames -------------------------------------------------------------------------------
    def receive(self, msg: can.Message, t: float) -> None:
        """A CANopen frame for this node (NMT, SDO, RPDO1, the master's heartbeat) at time t."""
        self._now = t
        can_id, data = msg.arbitration_id, msg.data
        if can_id == self.rpdo_cob_id:
            self._on_rpdo(data, t)
        elif can_id == NMT_COB_ID:
            self._on_nmt(data, t)
        elif can_id == self.sdo_cob_id:
            if self.node.nmt.code != NMT_STOPPED:
                self.counts["sdo_requests"] += 1
                self.network.notify(can_id, data, t)
        else:
            self.network.notify(can_id, data, t)

    def sync(self, t: float) -> None:
        """A SYNC at time t: the drive applies the RPDO it holds, then the TPDOs due go out."""
        self._now = t
        self.drive.sync(t)
        self._send_emcy()
        if not self.operational:
            return
        self._syncs += 1
        for pdo, getters in self._tpdos:
            if pdo.valid and self._syncs % pdo.transmission_type == 0:
                data = pdo.layout.codec.pack(*[get() for get in getters])
                self.network.send_message(pdo.layout.cob_id, data)
                self.counts[pdo.layout.name.lower() + "_sent"] += 1

    def _on_rpdo(self, data: bytes, t: float) -> None:
        layout = self.dictionary.pdos["RPDO1"].layout
        if not self.operational or not self.dictionary.pdos["RPDO1"].valid:
            self.counts["rpdo1_ignored"] += 1
            return
        if len(data) != layout.length:
            self.counts["rpdo1_wrong_length"] += 1
            return
        values = layout.codec.unpack(data)
        late = self.drive.late_rpdos
        self.drive.receive_rpdo(values[self._controlword_at], values[self._target_at], t)
        self.counts["rpdo1_received" if self.drive.late_rpdos == late else "rpdo1_late"] += 1

    def _on_master_heartbeat(self, can_id: int, data: bytearray, timestamp: float) -> None:
        self.drive.receive_heartbeat(timestamp)

    def _on_nmt(self, data: bytes, t: float) -> None:
        if len(data) != 2 or data[1] not in (0, self.node_id):
            return
        before = self.node.nmt.code
        self.network.notify(NMT_COB_ID, data, t)
        command = data[0]
        self.counts["nmt_commands"] += 1
        if command == RESET_NODE:
            self.node.data_store.clear()
            self._reset_application(t)
            self._boot(t)
        elif command == RESET_COMMUNICATION:
            for index in [i for i in self.node.data_store if i in _COMMUNICATION]:
                del self.node.data_store[index]
            self._reset_communication(t)
            self._boot(t)
        after = self.node.nmt.code
        if before == NMT_OPERATIONAL and after != NMT_OPERATIONAL:
            self.drive.disable_voltage()
        if after == NMT_OPERATIONAL and before != NMT_OPERATIONAL:
            self._syncs = 0

    # --- plant time ---------------------------------------------------------------------------
    def deadline(self) -> float:
        """The next instant something happens if no frame arrives: a drive timeout, the
        heartbeat to produce, an injected fault."""
        d = self.drive.deadline()
        if self._heartbeat_period_s > 0.0 and not self._heartbeat_stopped:
            d = min(d, self._next_heartbeat_s)
        if self._injected:
            d = min(d, self._injected[0][0])
        return d

    def supervise(self, t: float, omega_m: float) -> None:
        """Everything due at t: the drive's checks (overspeed at 0x6080, heartbeat, SYNC),
        the injected faults, the heartbeat."""
        self._now = t
        self.drive.supervise(t, omega_m)
        while self._injected and self._injected[0][0] <= t:
            self._injected.pop(0)[1]()
        self._send_emcy()
        if (self._heartbeat_period_s > 0.0 and not self._heartbeat_stopped
                and t >= self._next_heartbeat_s):
            self.network.send_message(c.HEARTBEAT_BASE + self.node_id, bytes([self.node.nmt.code]))
            self.counts["heartbeats_sent"] += 1
            self._next_heartbeat_s += self._heartbeat_period_s
            if self._next_heartbeat_s <= t:
                self._next_heartbeat_s = t + self._heartbeat_period_s

    def _inject_emcy(self) -> None:
        self.counts["injected_emcy"] += 1
        self.drive.raise_fault(self.faults.emcy_code)

    def _stop_heartbeat(self) -> None:
        self._heartbeat_stopped = True

    def _leave_operation(self) -> None:
        if self.drive.state is c.DriveState.OPERATION_ENABLED:
            self.counts["injected_leave_operation"] += 1
            self.drive.disable_voltage()

    def _send_emcy(self) -> None:
        while self.drive.emcy:
            emcy = self.drive.emcy.popleft()
            if self.node.nmt.code == NMT_STOPPED:
                self.counts["emcy_suppressed_stopped"] += 1
                continue
            self.node.emcy.send(emcy.code, emcy.register, emcy.manufacturer)
            self.emcy_codes.append(emcy.code)

    # --- start-up and resets --------------------------------------------------------------
    def _boot(self, t: float) -> None:
        """Boot-up frame, then PRE-OPERATIONAL (CiA 301: a node enters it by itself)."""
        self.node.nmt.enter(NMT_INITIALISING)
        self.network.send_message(c.HEARTBEAT_BASE + self.node_id, b"\x00")
        self.node.nmt.enter(NMT_PRE_OPERATIONAL)
        self._syncs = 0

    def _reset_application(self, t: float) -> None:
        d = self.dictionary
        self.drive = Cia402Drive(
            rated_torque_mnm=d.default(c.MOTOR_RATED_TORQUE),
            max_torque_permille=d.default(c.MAX_TORQUE),
            max_speed_rad_s=d.default(c.MAX_MOTOR_SPEED) * _RAD_S_PER_RPM,
            quick_stop_option=(d.default(c.QUICK_STOP_OPTION)
                               if c.QUICK_STOP_OPTION in d.od else 2),
            rpdo_timeout_periods=self.rpdo_timeout_periods,
            sync_timeout_periods=self.sync_timeout_periods)
        self._reset_communication(t)

    def _reset_communication(self, t: float) -> None:
        d, drive = self.dictionary, self.drive
        drive.cycle_period_s = d.default(c.CYCLE_PERIOD) * 1e-6 if c.CYCLE_PERIOD in d.od else 0.0
        drive.sync_window_s = d.default(c.SYNC_WINDOW) * 1e-6 if c.SYNC_WINDOW in d.od else 0.0
        consumer = d.default(c.CONSUMER_HEARTBEAT, 1) if c.CONSUMER_HEARTBEAT in d.od else 0
        drive.heartbeat_timeout_s = (consumer & 0xFFFF) * 1e-3
        for pdo in d.pdos.values():
            pdo.transmission_type = d.default(pdo.communication, 2)
            pdo.valid = True
        self._set_heartbeat_period(d.default(c.PRODUCER_HEARTBEAT) * 1e-3, t)

    def _set_heartbeat_period(self, period_s: float, t: float) -> None:
        self._heartbeat_period_s = period_s
        self._next_heartbeat_s = t + period_s

    # --- SDO ----------------------------------------------------------------------------------
    def _read(self, index: int, subindex: int, od) -> int | None:
        live = self._live.get(index)
        return None if live is None else live()

    def _write(self, index: int, subindex: int, od, data: bytes) -> None:
        value = od.decode_raw(data)
        drive = self.drive
        pdo = next((p for p in self.dictionary.pdos.values()
                    if index in (p.mapping, p.communication)), None)
        if pdo is not None:
            self._write_pdo(pdo, index, subindex, value)
        elif index == c.MODES_OF_OPERATION:
            if value == c.MODE_CST and not c.supports_cst(self._value(c.SUPPORTED_DRIVE_MODES)):
                raise SdoAbortedError(ABORT_VALUE_RANGE)
            drive.mode = value
        elif index == c.CYCLE_PERIOD:
            drive.cycle_period_s = value * 1e-6
        elif index == c.SYNC_WINDOW:
            drive.sync_window_s = value * 1e-6
        elif index == c.PRODUCER_HEARTBEAT:
            self._set_heartbeat_period(value * 1e-3, self._now)
        elif index == c.CONSUMER_HEARTBEAT and subindex == 1:
            producer, time_ms = value >> 16 & 0x7F, value & 0xFFFF
            if time_ms and producer != MASTER_NODE_ID:
                raise SdoAbortedError(ABORT_VALUE_RANGE)
            drive.heartbeat_timeout_s = time_ms * 1e-3
        elif index == c.QUICK_STOP_OPTION:
            if not 0 <= value <= 8:
                raise SdoAbortedError(ABORT_VALUE_RANGE)
            drive.quick_stop_option = value
        elif index in (c.MOTOR_RATED_TORQUE, c.MAX_TORQUE):
            rated = value if index == c.MOTOR_RATED_TORQUE else drive.scale.rated_torque_mnm
            limit = value if index == c.MAX_TORQUE else drive.scale.limit_raw
            try:
                drive.scale = c.TorqueScale(rated, limit)
            except ValueError:
                raise SdoAbortedError(ABORT_VALUE_RANGE) from None
        elif index == c.MAX_MOTOR_SPEED:
            drive.max_speed_rad_s = value * _RAD_S_PER_RPM

    def _write_pdo(self, pdo: Pdo, index: int, subindex: int, value: int) -> None:
        entries = pdo.layout.mapping_entries
        if index == pdo.mapping:
            if subindex == 0 and value not in (0, len(entries)):
                raise SdoAbortedError(ABORT_CANNOT_MAP)
            if subindex >= 1 and value != (entries[subindex - 1] if subindex <= len(entries) else 0):
                raise SdoAbortedError(ABORT_CANNOT_MAP)
        elif subindex == 1:
            if value & 0x7FF != pdo.layout.cob_id or value & 0x3FFFF800:
                raise SdoAbortedError(ABORT_VALUE_RANGE)
            pdo.valid = not value & 0x80000000
        elif subindex == 2:
            if not 1 <= value <= 240:
                raise SdoAbortedError(ABORT_VALUE_RANGE)
            pdo.transmission_type = value

    def _value(self, index: int) -> int:
        """The object's value as SDO would read it (written, else the EDS's)."""
        return self.node.object_dictionary[index].decode_raw(self.node.get_data(index, 0))

    # --- report -------------------------------------------------------------------------------
    def _torque_actual_raw(self) -> int:
        raw = round(self.torque_actual_nm / self.drive.scale.nm_per_raw)
        return max(-0x8000, min(0x7FFF, raw))

    def summary(self) -> dict:
        drive = self.drive
        return {
            "node_id": self.node_id,
            "eds": self.dictionary.path,
            "nmt_state": self.nmt_state,
            "drive_state": drive.state.name,
            "error_code": drive.error_code,
            "emcy_sent": list(self.emcy_codes),
            "late_rpdos": drive.late_rpdos,
            "sdo_requests": self.counts["sdo_requests"],
            "nmt_commands": self.counts["nmt_commands"],
            "heartbeats_sent": self.counts["heartbeats_sent"],
            "pdos": {name: self.counts[name] for name in (
                "rpdo1_received", "rpdo1_late", "rpdo1_ignored", "rpdo1_wrong_length",
                "tpdo1_sent", "tpdo2_sent")},
            "injected": {"emcy": self.counts["injected_emcy"],
                         "leave_operation": self.counts["injected_leave_operation"],
                         "heartbeat_stopped": self._heartbeat_stopped},
            "emcy_suppressed_stopped": self.counts["emcy_suppressed_stopped"],
        }


def _int32(value: float) -> int:
    """A measured count as the drive's INTEGER32 shows it: wrapping."""
    raw = round(value) if math.isfinite(value) else 0
    return (raw + 0x80000000) % 0x100000000 - 0x80000000
