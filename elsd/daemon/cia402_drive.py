"""The CiA 402 drive adapter: a CANopen servo drive in cyclic synchronous torque (mode 10).

The lifecycle of elsd/daemon/lifecycle.py on a CANopen drive (docs/protocol.md section 9):
- configure: the SDO start-up in PRE-OPERATIONAL, with canopen's RemoteNode and SdoClient on
  the daemon's bus and a can.Notifier for the start-up only: 0x1000 (CiA 402), 0x1018
  (identity, against the configuration), 0x6502 (CST), 0x6076 and 0x6072 (the torque scale
  and limit) read; the PDO map written the CiA 301 way (COB-ID bit 31 set, count 0, entries,
  count, transmission type, bit 31 clear); 0x6060 = 10 (0x6061 read back), 0x1006 = the period, 0x1007 = 0.8
  period, 0x60C2 = the period, 0x1017 = 100 ms, 0x1016 = the master's heartbeat, 500 ms. Any
  refusal, abort or timeout is one ConfigError line naming the node, the object and the value.
- activate: NMT start; from the next period the SYNC with its counter, and the Sequencer walks
  the drive to Switched on (m.drive_state DRIVE_NOT_READY until then, DRIVE_DISABLED in it).
- enable: enable operation (0x0F); DRIVE_ENABLED once the statusword shows Operation enabled
  with bit 12 (follows the target); that period is enabled_cycle. disable: switch on (0x07,
  back to Switched on). fault: quick stop (0x02). deactivate: disable voltage (0x00) in the
  last period's RPDO, then NMT enter pre-operational. reset: a rising edge of bit 7.
Per period k: begin_cycle sends ACT_CMD(k) and SYNC(k) back to back; read takes the torque
sensor's and actuator's DBC frames (ElsCanDrive) and, through its foreign-frame handlers,
TPDO1 (the statusword: the answer to SYNC(k)), TPDO2 (torque actual and speed, every
TPDO2_EVERY-th SYNC), EMCY and the drive's heartbeat, then supervises; write steps the
Sequencer once and sends RPDO1 (controlword, target torque) at once: the drive holds it and
applies it at SYNC(k + 1), the same one-period transport delay as the DBC drive. No SDO after
NMT start: the canopen objects exist only inside configure; the per-period path packs and
unpacks with the precomputed layouts and allocates nothing but its frames.

Supervision while the exchange runs, each latched into drive_faults (low 16 bits: the EMCY's
0x603F code; the FAULT_* bits below: the adapter's own causes) until a reset: an EMCY with a
code, the drive's heartbeat missing heartbeat_timeout_s, its NMT state leaving OPERATIONAL
after it got there, TPDO1 missing tpdo_timeout_periods, the statusword leaving Operation
enabled (or bit 12) while enabled, a refusal of the Sequencer. A statusword in Fault reads as
DRIVE_FAULTED for as long as it lasts.
"""
from __future__ import annotations

import math
import threading
import time

import can
import canopen
from canopen.sdo import SdoAbortedError, SdoCommunicationError

from elsd.daemon.drive import DRIVE_ANSWER_BIT, NEVER, ElsCanDrive, Measurement
from elsd.daemon.lifecycle import NEVER_ENABLED, DriveAdapter
from elsd.daemon.state import (
    DRIVE_DISABLED, DRIVE_ENABLED, DRIVE_FAULTED, DRIVE_NOT_READY, Command, DriveOutput,
)
from elsd.protocol import cia402 as c
from elsd.schema import ConfigError
from plant_emulator.params import MOTOR_TORQUE

MASTER_NODE_ID = 1
PRODUCER_HEARTBEAT_MS = 100             # 0x1017: the drive's heartbeat
CONSUMER_HEARTBEAT_MS = 500             # 0x1016 sub 1: the drive's watch on the master's
SYNC_WINDOW_FRACTION = 0.8              # 0x1007 = this x the period
NMT_START, NMT_PRE_OPERATIONAL = 0x01, 0x80
NMT_OPERATIONAL = 0x05
NMT_STATES = {0x00: "boot-up", 0x04: "stopped", 0x05: "operational", 0x7F: "pre-operational"}
PDO_DISABLED = 1 << 31                  # COB-ID bit 31: the PDO does not exist
INCREMENTS_PER_TURN = 65536             # 0x606C's unit, increments/s (the EDS's comment)
RAD_S_PER_INCREMENT_S = 2 * math.pi / INCREMENTS_PER_TURN
EMCY_CODES_KEPT = 16                    # summary: the first EMCY codes received

# drive_faults: the adapter's own causes above the EMCY code's 16 bits
FAULT_EMCY = 1 << 16
FAULT_HEARTBEAT_LOST = 1 << 17
FAULT_NMT_STATE = 1 << 18
FAULT_TPDO_MISSING = 1 << 19
FAULT_LEFT_OPERATION = 1 << 20
FAULT_REFUSED = 1 << 21
FAULT_STATE = 1 << 22                   # the statusword shows Fault (not latched)
EMCY_CODE_MASK = 0xFFFF

# CiA 301's error code classes (the high nibble; 0x80xx communication, 0xFFxx device-specific)
_EMCY_CLASSES = {0x1: "generic error", 0x2: "current", 0x3: "voltage", 0x4: "temperature",
                 0x5: "device hardware", 0x6: "device software", 0x7: "additional modules",
                 0x8: "monitoring", 0x9: "external error", 0xF: "additional functions"}
_EMCY_NAMES = {c.EMCY_HEARTBEAT: "heartbeat or life guard error",
               c.EMCY_RPDO_TIMEOUT: "RPDO timeout", c.EMCY_SPEED: "speed controller (overspeed)",
               c.EMCY_SYNC: "sync controller (SYNC missing)", 0xFF00: "device specific"}

_STATE_OF = c.drive_state
_OPERATION_ENABLED = c.DriveState.OPERATION_ENABLED
_SWITCHED_ON = c.DriveState.SWITCHED_ON
_FAULT_STATES = (c.DriveState.FAULT, c.DriveState.FAULT_REACTION_ACTIVE)
_FOLLOWS = c.SW_FOLLOWS_TARGET
_ENABLE_OPERATION = c.CW_ENABLE_OPERATION
_NONE = Command.NONE
# the frames this adapter sends that the DBC does not have
KINDS_SENT = ("CANopen SYNC", "RPDO1", "NMT", "master heartbeat", "SDO")


def _frame(cob_id: int, data: bytes) -> can.Message:
    return can.Message(arbitration_id=cob_id, is_extended_id=False, data=data, check=False)


def emcy_text(code: int) -> str:
    name = _EMCY_NAMES.get(code) or _EMCY_CLASSES.get(code >> 12, "unknown class")
    return f"EMCY 0x{code:04X} ({name})"


class Cia402Drive(DriveAdapter):
    """The drive adapter of a CiA 402 CST drive on `bus`, configured by `config`
    (elsd.daemon.config.DriveConfig, protocol cia402: node id, object dictionary, identity,
    timeouts). recorder: the CAN log's record (every frame, the start-up's too). spin: as
    ElsCanDrive's. The command is motor torque, N*m (command_quantity)."""

    command_quantity = MOTOR_TORQUE

    def __init__(self, bus: can.BusABC, config, period_s: float, recorder=None,
                 spin: bool = False, where: str = "drive"):
        super().__init__()
        self.config = config
        self.node_id = node = config.node_id
        self.where = where                          # names the node in messages
        self.period_s = period_s
        self.layouts = config.layouts
        self.bus = bus
        self.recorder = recorder
        cob = {c.TPDO1_BASE + node: self._on_tpdo1, c.TPDO2_BASE + node: self._on_tpdo2,
               c.EMCY_BASE + node: self._on_emcy, c.HEARTBEAT_BASE + node: self._on_heartbeat,
               0x580 + node: self._on_sdo, 0x600 + node: self._on_sdo}
        self.port = ElsCanDrive(bus, recorder=recorder, spin=spin, foreign=cob,
                                foreign_kinds=KINDS_SENT)
        self.heartbeat_timeout_periods = max(1, round(config.heartbeat_timeout_s / period_s))
        self.tpdo_timeout_periods = config.tpdo_timeout_periods
        self.sequencer = c.Sequencer(max(1, round(config.transition_timeout_s / period_s)))
        self.scale: c.TorqueScale | None = None     # from 0x6076 and 0x6072, at configure
        # The per-period frames, built once and sent again and again: every bus and the CAN
        # log copy a frame when it is sent, so a frame object can be reused (RPDO1's data is
        # packed into it in place) and the period allocates no frame at all.
        self._syncs = tuple(_frame(c.SYNC_COB_ID, bytes([c.sync_counter(k)]))
                            for k in range(c.SYNC_COUNTER_MODULUS))
        self._rpdo1 = _frame(self.layouts.rpdo1.cob_id, bytes(self.layouts.rpdo1.length))
        self._rpdo1_pack_into = self.layouts.rpdo1.codec.pack_into
        self._heartbeat = _frame(c.HEARTBEAT_BASE + MASTER_NODE_ID, bytes([NMT_OPERATIONAL]))
        self._tpdo1_unpack = self.layouts.tpdo1.codec.unpack
        self._tpdo1_size = self.layouts.tpdo1.length
        self._tpdo2_unpack = self.layouts.tpdo2.codec.unpack
        self._tpdo2_size = self.layouts.tpdo2.length
        # what the drive said last
        self.statusword = 0
        self.torque_actual_nm = 0.0
        self.nmt_state: int | None = None
        self._tpdo1_cycle = NEVER
        self._heartbeat_cycle: int | None = None
        # supervision (latched until a reset)
        self.faults = 0
        self.refusal: str | None = None             # the Sequencer's, for fault_names
        self.left_with = 0                          # the statusword that left Operation enabled
        self.nmt_left_with = 0                      # the NMT state that left OPERATIONAL
        self._operation_seen = False                # Operation enabled since the enable
        self._nmt_seen = False                      # OPERATIONAL heartbeat since NMT start
        # counts for the summary
        self.received = {"TPDO1": 0, "TPDO2": 0, "EMCY": 0, "drive heartbeat": 0}
        self.wrong_length = 0
        # SDO frames to the drive (requests, 0x600 + id) and from it (responses, 0x580 + id)
        self.sdo_startup = {"requests": 0, "responses": 0}
        self.sdo_after_start = {"requests": 0, "responses": 0}     # seen on the bus: none expected
        self.emcy_codes: list[int] = []
        self.max_rounding_nm = 0.0
        self.not_finite = 0
        self._record_lock = threading.Lock()        # start-up: the notifier's thread and ours

    @property
    def command_limit(self) -> float:
        """|T_m| the drive accepts, N*m: 0x6072 x 0x6076 read at start-up."""
        if self.scale is None:
            raise RuntimeError("the CiA 402 drive is not configured: no torque limit read yet")
        return self.scale.limit_nm

    # --- configure: the SDO start-up --------------------------------------------------------

    def _configured(self) -> None:
        network = _StartupNetwork(self.bus, self._send_startup)
        network.listeners.append(_StartupListener(self))
        node = canopen.RemoteNode(self.node_id, self.config.od)
        node.sdo.RESPONSE_TIMEOUT = self.config.sdo_timeout_s
        network.add_node(node)
        self._send_nmt(NMT_PRE_OPERATIONAL)
        network.connect()                            # the notifier only: the bus is ours
        try:
            self._startup(_Sdo(node, f"{self.where}: node {self.node_id}",
                               self.config.sdo_timeout_s))
        finally:
            network.notifier.stop()

    def _startup(self, sdo: _Sdo) -> None:
        device_type = sdo.read(c.DEVICE_TYPE, None, "device type")
        if not c.is_cia402(device_type):
            sdo.refuse(c.DEVICE_TYPE, None, f"device type 0x{device_type:08X} is not a CiA 402"
                       f" drive (profile {device_type & 0xFFFF}, expected {c.PROFILE_NUMBER})")
        identity = self.config.identity
        if identity is not None:
            for sub, name, expected in ((1, "vendor id", identity[0]),
                                        (2, "product code", identity[1])):
                if expected is None:
                    continue
                value = sdo.read(c.IDENTITY, sub, name)
                if value != expected:
                    sdo.refuse(c.IDENTITY, sub, f"{name} 0x{value:08X}, the configuration"
                               f" (drive.identity) expects 0x{expected:08X}")
        modes = sdo.read(c.SUPPORTED_DRIVE_MODES, None, "supported drive modes")
        if not c.supports_cst(modes):
            sdo.refuse(c.SUPPORTED_DRIVE_MODES, None, f"supported drive modes 0x{modes:08X}"
                       f" without cyclic synchronous torque (bit 9)")
        rated = sdo.read(c.MOTOR_RATED_TORQUE, None, "motor rated torque")
        limit = sdo.read(c.MAX_TORQUE, None, "max torque")
        try:
            self.scale = c.TorqueScale(rated, limit)
        except ValueError as exc:
            sdo.refuse(c.MAX_TORQUE if rated else c.MOTOR_RATED_TORQUE, None, str(exc))
        for layout in self.layouts:
            self._map(sdo, layout)
        sdo.write(c.MODES_OF_OPERATION, None, c.MODE_CST, "modes of operation (CST)")
        mode = sdo.read(c.MODES_DISPLAY, None, "modes of operation display")
        if mode != c.MODE_CST:
            sdo.refuse(c.MODES_DISPLAY, None, f"modes of operation display {mode} after 0x6060 ="
                       f" {c.MODE_CST}: the drive does not take cyclic synchronous torque")
        period_us = round(self.period_s * 1e6)
        sdo.write(c.CYCLE_PERIOD, None, period_us, "communication cycle period, us")
        sdo.write(c.SYNC_WINDOW, None, round(SYNC_WINDOW_FRACTION * period_us),
                  "synchronous window, us")
        value, index = c.interpolation_period(self.period_s)
        sdo.write(c.INTERPOLATION_PERIOD, 2, index, "interpolation time index")
        sdo.write(c.INTERPOLATION_PERIOD, 1, value, "interpolation time period")
        sdo.write(c.PRODUCER_HEARTBEAT, None, PRODUCER_HEARTBEAT_MS, "producer heartbeat, ms")
        sdo.write(c.CONSUMER_HEARTBEAT, 1, MASTER_NODE_ID << 16 | CONSUMER_HEARTBEAT_MS,
                  "consumer heartbeat (master node, ms)")

    def _map(self, sdo: _Sdo, layout: c.PdoLayout) -> None:
        """CiA 301's procedure: the PDO off (COB-ID bit 31), its mapping emptied, written,
        counted, its transmission type, the PDO on."""
        communication, mapping = c.PDO_PARAMETERS[layout.name]
        name = layout.name
        sdo.write(communication, 1, layout.cob_id | PDO_DISABLED, f"{name} COB-ID, disabled")
        sdo.write(mapping, 0, 0, f"{name} mapping count, emptied")
        for sub, entry in enumerate(layout.mapping_entries, start=1):
            sdo.write(mapping, sub, entry, f"{name} mapped object {sub}")
        sdo.write(mapping, 0, len(layout.objects), f"{name} mapping count")
        sdo.write(communication, 2, layout.transmission_type, f"{name} transmission type")
        sdo.write(communication, 1, layout.cob_id, f"{name} COB-ID, enabled")

    def _send_startup(self, msg: can.Message) -> None:
        """A frame of the start-up (SDO, NMT): sent, counted, in the CAN log; a send failure
        raises (configure reports it)."""
        msg.timestamp = time.time()
        msg.is_rx = False
        self.bus.send(msg)
        sdo = 0x600 <= msg.arbitration_id <= 0x67F
        kind = "SDO" if sdo else "NMT"
        self.port.sent[kind] += 1
        if sdo:
            self.sdo_startup["requests"] += 1
        if self.recorder is not None:
            with self._record_lock:
                self.recorder(msg)

    def _startup_received(self, msg: can.Message) -> None:
        """The notifier's thread: a frame received during the start-up."""
        if msg.arbitration_id == 0x580 + self.node_id:
            self.sdo_startup["responses"] += 1
        elif msg.arbitration_id == c.HEARTBEAT_BASE + self.node_id:
            self.received["drive heartbeat"] += 1
        if self.recorder is not None:
            msg.is_rx = True
            with self._record_lock:
                self.recorder(msg)

    def _send_nmt(self, command: int) -> None:
        self.port.transmit("NMT", _frame(0x000, bytes([command, self.node_id])))

    # --- lifecycle hooks --------------------------------------------------------------------

    def activate(self, cycle: int) -> None:
        super().activate(cycle)
        self._send_nmt(NMT_START)
        self._nmt_seen = False
        self._operation_seen = False
        if self._heartbeat_cycle is None:           # none yet: a timeout's grace from now
            self._heartbeat_cycle = cycle
        self.sequencer.switch_on()

    def enable(self, cycle: int) -> None:
        super().enable(cycle)
        self.enabled_cycle = NEVER_ENABLED          # until the statusword shows it (read)
        self._operation_seen = False
        self.sequencer.enable()

    def disable(self) -> None:
        was_enabled = self.enabled
        super().disable()
        if was_enabled and not self.deactivating:  # (deactivating: disable voltage)
            self.sequencer.switch_on()

    def fault(self) -> None:
        super().fault()
        if self.cyclic and not self.deactivating:  # a deactivating period disables anyway
            self.sequencer.quick_stop()

    def deactivate(self) -> None:
        super().deactivate()
        if self.deactivating:
            self.sequencer.disable()

    def _reset(self) -> None:
        self.faults = 0
        self.refusal = None
        self._operation_seen = False
        self.sequencer.switch_on()
        if not self.sequencer.resetting:
            self.sequencer.reset_fault()

    # --- per period -------------------------------------------------------------------------

    def begin_cycle(self, cycle: int) -> None:
        if not self.cyclic:
            return
        port = self.port
        port.send_actuator_command(cycle)
        port.transmit("CANopen SYNC", self._syncs[cycle % c.SYNC_COUNTER_MODULUS])
        if self.deactivating:                       # its RPDO said disable voltage
            self._send_nmt(NMT_PRE_OPERATIONAL)
            self._deactivated()

    def read(self, m: Measurement, cycle: int, wait_until_ns: int) -> int:
        idle_ns = self.port.read(m, cycle, wait_until_ns)
        if self.cyclic:
            self._supervise(m, cycle)
        self.report = m.drive_state
        return idle_ns

    def _supervise(self, m: Measurement, cycle: int) -> None:
        latched = self.faults
        statusword = self.statusword
        state = _STATE_OF(statusword)
        follows = state is _OPERATION_ENABLED and statusword & _FOLLOWS
        if self._tpdo1_cycle >= self.active_cycle and \
                cycle - self._tpdo1_cycle > self.tpdo_timeout_periods:
            latched |= FAULT_TPDO_MISSING
        if cycle - self._heartbeat_cycle > self.heartbeat_timeout_periods:
            latched |= FAULT_HEARTBEAT_LOST
        if self.enabled and self._operation_seen and not follows and not latched & FAULT_LEFT_OPERATION:
            latched |= FAULT_LEFT_OPERATION
            self.left_with = statusword
        if self.sequencer.refusal is not None and self.refusal is None:
            self.refusal = self.sequencer.refusal
            latched |= FAULT_REFUSED
        if latched != self.faults:
            self.faults = latched
            m.drive_cycle = cycle                   # the adapter's verdict answers this period
        faults = latched | FAULT_STATE if state in _FAULT_STATES else latched
        m.drive_faults = faults
        if faults:
            m.drive_state = DRIVE_FAULTED
        elif follows:
            m.drive_state = DRIVE_ENABLED
        elif state is _SWITCHED_ON or state is _OPERATION_ENABLED:
            m.drive_state = DRIVE_DISABLED
        else:
            m.drive_state = DRIVE_NOT_READY
        if self.enabled:
            if follows and not faults:
                self._operation_seen = True
            if self.enabled_cycle == NEVER_ENABLED and (follows or faults):
                self.enabled_cycle = cycle

    def write(self, cycle: int, command: float, out: DriveOutput, theta_ref_rad: float,
              omega_ref_rad_s: float, hold: bool = False) -> None:
        """RPDO1 for SYNC(cycle), sent now: the controlword of one Sequencer step and the
        target torque (command: motor torque, N*m) while enabled, 0 otherwise; the actuator's
        references for SYNC(cycle) as DbcDrive's write builds them."""
        if out.command is _NONE and self.cyclic and not self.deactivating:
            self.deactivate()
        if not out.enable and self.enabled:
            self.disable()
        last = self.deactivating
        port = self.port
        port.actuator_command(cycle, theta_ref_rad, omega_ref_rad_s,
                              out.actuator_follows and not hold and not last)
        if self._tpdo1_cycle >= self.active_cycle:
            controlword = self.sequencer.step(self.statusword)
        else:                                       # no statusword since NMT start yet
            controlword = c.CW_DISABLE_VOLTAGE
        raw = 0
        if controlword == _ENABLE_OPERATION and self.enabled and not last:
            if command - command == 0.0:            # finite
                scale = self.scale
                raw = scale.target_raw(command)     # counts its saturations
                rounding = abs(scale.rounding_nm)
                if rounding > self.max_rounding_nm:
                    self.max_rounding_nm = rounding
            else:
                self.not_finite += 1
        rpdo1 = self._rpdo1
        self._rpdo1_pack_into(rpdo1.data, 0, controlword, raw)
        port.transmit("RPDO1", rpdo1)

    def heartbeat(self, state: int) -> None:
        port = self.port
        port.heartbeat(state)
        port.transmit("master heartbeat", self._heartbeat)

    def estop(self, reason: int) -> None:
        self.port.estop(reason)

    # --- the drive's frames (ElsCanDrive.read's foreign handlers) ---------------------------

    def _on_tpdo1(self, msg: can.Message, m: Measurement, cycle: int) -> int:
        data = msg.data
        if len(data) != self._tpdo1_size:
            self.wrong_length += 1
            return 0
        self.statusword = self._tpdo1_unpack(data)[0]
        self._tpdo1_cycle = m.drive_cycle = cycle   # the answer to SYNC(cycle)
        self.received["TPDO1"] += 1
        return DRIVE_ANSWER_BIT

    def _on_tpdo2(self, msg: can.Message, m: Measurement, cycle: int) -> int:
        data = msg.data
        if len(data) != self._tpdo2_size:
            self.wrong_length += 1
            return 0
        torque_raw, velocity = self._tpdo2_unpack(data)
        if self.scale is not None:
            self.torque_actual_nm = torque_raw * self.scale.nm_per_raw
        m.omega_m_rad_s = velocity * RAD_S_PER_INCREMENT_S
        self.received["TPDO2"] += 1
        return 0

    def _on_emcy(self, msg: can.Message, m: Measurement, cycle: int) -> int:
        data = msg.data
        if len(data) != 8:
            self.wrong_length += 1
            return 0
        self.received["EMCY"] += 1
        code = data[0] | data[1] << 8
        if code:                                    # 0x0000: the drive's error reset
            if len(self.emcy_codes) < EMCY_CODES_KEPT:
                self.emcy_codes.append(code)
            if not self.faults & FAULT_EMCY:        # the first code is the cause
                self.faults |= FAULT_EMCY | code
                m.drive_cycle = cycle
        return 0

    def _on_heartbeat(self, msg: can.Message, m: Measurement, cycle: int) -> int:
        data = msg.data
        if len(data) < 1:
            self.wrong_length += 1
            return 0
        self.received["drive heartbeat"] += 1
        self._heartbeat_cycle = cycle
        state = data[0] & 0x7F
        self.nmt_state = state
        if self.cyclic:
            if state == NMT_OPERATIONAL:
                self._nmt_seen = True
            elif self._nmt_seen and not self.faults & FAULT_NMT_STATE:
                self.faults |= FAULT_NMT_STATE
                self.nmt_left_with = state
                m.drive_cycle = cycle
        return 0

    def _on_sdo(self, msg: can.Message, m: Measurement, cycle: int) -> int:
        # none expected after NMT start (the daemon sends none): counted, for the summary
        self.sdo_after_start["responses" if msg.arbitration_id < 0x600 else "requests"] += 1
        return 0

    # --- reports (outside the loop) ---------------------------------------------------------

    def fault_names(self, mask: int) -> str:
        parts = []
        if mask & FAULT_EMCY:
            parts.append(emcy_text(mask & EMCY_CODE_MASK))
        if mask & FAULT_STATE:
            parts.append("statusword shows Fault")
        if mask & FAULT_HEARTBEAT_LOST:
            parts.append(f"drive heartbeat lost (none for {self.config.heartbeat_timeout_s:g} s)")
        if mask & FAULT_NMT_STATE:
            parts.append(f"drive left NMT operational for"
                         f" {NMT_STATES.get(self.nmt_left_with, hex(self.nmt_left_with))}")
        if mask & FAULT_TPDO_MISSING:
            parts.append(f"TPDO1 missing for more than {self.tpdo_timeout_periods} periods")
        if mask & FAULT_LEFT_OPERATION:
            parts.append(f"statusword 0x{self.left_with:04X} left Operation enabled"
                         f" (or bit 12, follows target) while enabled")
        if mask & FAULT_REFUSED:
            parts.append(f"CiA 402 sequencer: {self.refusal}")
        return ", ".join(parts) or "none"

    def frame_counts(self) -> dict:
        counts = self.port.frame_counts()
        counts["received"].update({k: v for k, v in self.received.items() if v})
        counts["cia402"] = {
            "node_id": self.node_id,
            "sdo_startup": dict(self.sdo_startup),
            "sdo_after_nmt_start": dict(self.sdo_after_start),
            "wrong_length": self.wrong_length,
            "emcy_codes": [f"0x{code:04X}" for code in self.emcy_codes],
            "nmt_state": NMT_STATES.get(self.nmt_state, self.nmt_state),
            "statusword": f"0x{self.statusword:04X}",
            "torque": {"limit_nm": self.scale.limit_nm if self.scale else None,
                       "saturations": self.scale.saturations if self.scale else 0,
                       "max_rounding_nm": self.max_rounding_nm, "not_finite": self.not_finite},
        }
        return counts


class _Sdo:
    """The start-up's SDO requests, each failure one ConfigError line naming node and object."""

    def __init__(self, node: canopen.RemoteNode, where: str, timeout_s: float):
        self.node = node
        self.where = where
        self.timeout_s = timeout_s

    def _variable(self, index: int, sub: int | None):
        return self.node.sdo[index] if sub is None else self.node.sdo[index][sub]

    def read(self, index: int, sub: int | None, what: str) -> int:
        try:
            return self._variable(index, sub).raw
        except (SdoAbortedError, SdoCommunicationError, can.CanError) as exc:
            self._failed(index, sub, f"reading {what}", exc)

    def write(self, index: int, sub: int | None, value: int, what: str) -> None:
        try:
            self._variable(index, sub).raw = value
        except (SdoAbortedError, SdoCommunicationError, can.CanError) as exc:
            self._failed(index, sub, f"writing {what} = 0x{value:X}", exc)

    def refuse(self, index: int, sub: int | None, problem: str):
        raise ConfigError(f"{self.where}: {_object(index, sub)}: {problem}")

    def _failed(self, index: int, sub: int | None, doing: str, exc: Exception):
        if isinstance(exc, SdoAbortedError):
            why = f"SDO aborted: {exc}"             # "Code 0x06040041, Object cannot be ..."
        elif isinstance(exc, SdoCommunicationError):
            why = f"no SDO answer within {self.timeout_s:g} s"
        else:
            why = f"CAN send failed: {exc}"
        raise ConfigError(f"{self.where}: {_object(index, sub)}: {doing}: {why}") from None


def _object(index: int, sub: int | None) -> str:
    return f"0x{index:04X}" if sub is None else f"0x{index:04X} sub {sub}"


class _StartupNetwork(canopen.Network):
    """canopen's Network on the daemon's bus for the start-up: every frame it sends goes
    through `send` (sent, counted, in the CAN log)."""

    NOTIFIER_CYCLE = 0.05

    def __init__(self, bus: can.BusABC, send):
        super().__init__(bus)
        self._send = send

    def send_message(self, can_id: int, data: bytes, remote: bool = False) -> None:
        msg = can.Message(arbitration_id=can_id, is_extended_id=False, data=bytes(data),
                          is_remote_frame=remote, check=False)
        with self.send_lock:
            self._send(msg)
        self.check()


class _StartupListener(can.Listener):
    def __init__(self, drive: Cia402Drive):
        self.drive = drive

    def on_message_received(self, msg: can.Message) -> None:
        self.drive._startup_received(msg)

