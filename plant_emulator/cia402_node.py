"""The emulated CiA 402 drive on a CANopen network: canopen's LocalNode around a Cia402Drive.

LocalNode gives the SDO server (the EDS's objects; the drive's live values through a read
callback, the parameters it acts on through a write callback), the NMT slave with its heartbeat
producer (0x1017) and the EMCY producer. The PDOs are ours, packed with the layouts of
elsd/protocol/cia402.py: LocalNode keeps TPDO data apart from what SDO reads (canopen issues
#558, #328) and applies an RPDO on arrival rather than at the SYNC (#400), which a drive in a
synchronous mode must not do. SYNC, RPDO1 and the master's heartbeat are taken in
canopen's receive thread; one lock keeps them and `supervise` (the emulator's clock) from
interleaving (#284: canopen's callbacks run unlocked).

PDOs flow only in NMT OPERATIONAL. The mapping is fixed: writing 0x16xx/0x1Axx with the
mapping the drive already has is accepted, anything else is aborted with SDO abort code
0x06040041 (object cannot be mapped), as a drive with a static map answers.
"""
from __future__ import annotations

import threading
import time
from collections.abc import Callable

import canopen
from canopen.sdo import SdoAbortedError

from elsd.protocol import cia402 as c
from plant_emulator.cia402_drive import Cia402Drive

ABORT_CANNOT_MAP = 0x06040041
ABORT_VALUE_RANGE = 0x06090030


class Cia402Node:
    def __init__(self, network: canopen.Network, node_id: int, drive: Cia402Drive, *,
                 master_node_id: int = 1, clock: Callable[[], float] = time.monotonic):
        self.drive = drive
        self.network = network
        self.clock = clock
        self.torque_actual_nm = 0.0     # the current loop's torque, set by the plant
        self.position_inc = 0
        self.velocity_inc_s = 0
        self._lock = threading.Lock()
        od = canopen.import_od(c.default_eds_path(), node_id)
        self.layouts = c.cst_layouts(od, node_id)
        self._mapping = {0x1600: self.layouts.rpdo1, 0x1A00: self.layouts.tpdo1,
                         0x1A01: self.layouts.tpdo2}
        self.node = canopen.LocalNode(node_id, od)
        self.node.add_read_callback(self._read)
        self.node.add_write_callback(self._write)
        network.add_node(self.node)
        network.subscribe(c.SYNC_COB_ID, self._on_sync)
        network.subscribe(self.layouts.rpdo1.cob_id, self._on_rpdo)
        network.subscribe(c.HEARTBEAT_BASE + master_node_id, self._on_heartbeat)
        self.master_node_id = master_node_id

    @property
    def operational(self) -> bool:
        return self.node.nmt.state == "OPERATIONAL"

    # --- bus callbacks (canopen's receive thread) -------------------------------------------
    def _on_sync(self, can_id: int, data: bytearray, timestamp: float) -> None:
        with self._lock:
            self.drive.sync(self.clock())
            self._send_emcy()
            if not self.operational:
                return
            drive = self.drive
            tpdo1 = self.layouts.tpdo1.codec.pack(drive.statusword, self._torque_actual_raw(),
                                                  drive.mode_display)
            tpdo2 = self.layouts.tpdo2.codec.pack(self.position_inc, self.velocity_inc_s)
        self.network.send_message(self.layouts.tpdo1.cob_id, tpdo1)
        self.network.send_message(self.layouts.tpdo2.cob_id, tpdo2)

    def _on_rpdo(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if not self.operational or len(data) != self.layouts.rpdo1.length:
            return
        controlword, torque = self.layouts.rpdo1.codec.unpack(data)
        with self._lock:
            self.drive.receive_rpdo(controlword, torque, self.clock())

    def _on_heartbeat(self, can_id: int, data: bytearray, timestamp: float) -> None:
        with self._lock:
            self.drive.receive_heartbeat(self.clock())

    # --- the emulator's clock ---------------------------------------------------------------
    def supervise(self, speed_rad_s: float) -> None:
        with self._lock:
            self.drive.supervise(self.clock(), speed_rad_s)
            self._send_emcy()

    def _torque_actual_raw(self) -> int:
        raw = round(self.torque_actual_nm / self.drive.scale.nm_per_raw)
        return max(-0x8000, min(0x7FFF, raw))

    def _send_emcy(self) -> None:
        while self.drive.emcy:
            emcy = self.drive.emcy.popleft()
            self.node.emcy.send(emcy.code, emcy.register, emcy.manufacturer)

    # --- SDO --------------------------------------------------------------------------------
    def _read(self, index: int, subindex: int, od) -> int | None:
        drive = self.drive
        live = {c.STATUSWORD: lambda: drive.statusword,
                c.MODES_DISPLAY: lambda: drive.mode_display,
                c.ERROR_CODE: lambda: drive.error_code,
                c.ERROR_REGISTER: lambda: drive.error_register,
                c.CONTROLWORD: lambda: drive.controlword,
                c.TORQUE_ACTUAL: self._torque_actual_raw,
                c.POSITION_ACTUAL: lambda: self.position_inc,
                c.VELOCITY_ACTUAL: lambda: self.velocity_inc_s}
        if index in live:
            with self._lock:
                return live[index]()
        return None

    def _write(self, index: int, subindex: int, od, data: bytes) -> None:
        value = od.decode_raw(data)
        drive = self.drive
        with self._lock:
            if index in self._mapping and subindex >= 1:
                entries = self._mapping[index].mapping_entries
                if value != (entries[subindex - 1] if subindex <= len(entries) else 0):
                    raise SdoAbortedError(ABORT_CANNOT_MAP)
            elif index in self._mapping and value not in (0, len(self._mapping[index].objects)):
                raise SdoAbortedError(ABORT_CANNOT_MAP)
            elif index == c.MODES_OF_OPERATION:
                drive.mode = value
            elif index == c.CYCLE_PERIOD:
                drive.cycle_period_s = value * 1e-6
            elif index == c.SYNC_WINDOW:
                drive.sync_window_s = value * 1e-6
            elif index == c.CONSUMER_HEARTBEAT and subindex == 1:
                producer, time_ms = value >> 16 & 0x7F, value & 0xFFFF
                if time_ms and producer != self.master_node_id:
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

