"""A DBC that decodes the CAN log of a CiA 402 run: els.dbc plus the CANopen frames of one drive.

    python -m elsd.protocol.cia402_dbc --node-id 5 [--eds FILE] -o run.dbc
    cantools decode run.dbc < can.log              # or: candump -L can0 | cantools decode run.dbc

CANopen frames are not in els.dbc: their identifiers depend on the drive's node id and their
PDO contents on the mapping the daemon writes. This builds them from the same layouts the
daemon packs (elsd/protocol/cia402.py `cst_layouts`, the EDS's object names and types): NMT,
SYNC (with its 0x1019 counter), EMCY, RPDO1, TPDO1, TPDO2, both heartbeats, and the two SDO
channels (command byte, index, sub-index, data: SDO is only allowed at start-up, so a decoded
SDO frame after the NMT start is a finding). Torques are scaled to N*m at the motor with the
EDS's 0x6076 default and velocity to rad/s with 65536 increments per motor turn (the emulated
drive's units; a vendor's EDS may use others: its 0x6076 is taken, the velocity unit is not).
"""
from __future__ import annotations

import argparse
import math
import sys

import cantools
import canopen
from cantools.database.can import Message, Signal
from cantools.database.conversion import BaseConversion

from elsd.protocol import cia402
from elsd.protocol.codec import default_protocol

MASTER_NODE_ID = 1
INCREMENTS_PER_TURN = 65536
NMT_STATES = {0: "BOOTUP", 4: "STOPPED", 5: "OPERATIONAL", 127: "PRE_OPERATIONAL"}
NMT_COMMANDS = {1: "START", 2: "STOP", 128: "ENTER_PRE_OPERATIONAL", 129: "RESET_NODE",
                130: "RESET_COMMUNICATION"}
_BITS = {"b": (8, True), "h": (16, True), "i": (32, True),
         "B": (8, False), "H": (16, False), "I": (32, False)}


def _signal(name: str, start: int, length: int, signed: bool = False, scale: float = 1.0,
            unit: str | None = None, choices: dict[int, str] | None = None) -> Signal:
    return Signal(name, start, length, is_signed=signed, unit=unit,
                  conversion=BaseConversion.factory(scale=scale, offset=0, choices=choices))


def _pdo(layout: cia402.PdoLayout, od, torque_nm_per_raw: float) -> Message:
    signals, start = [], 0
    for index, code in zip(layout.objects, layout.codec.format[1:]):
        length, signed = _BITS[code]
        name = od[index].name.upper().replace(" ", "_")
        scale, unit = 1.0, None
        if index in (cia402.TARGET_TORQUE, cia402.TORQUE_ACTUAL):
            scale, unit = torque_nm_per_raw, "N*m"
        elif index == cia402.VELOCITY_ACTUAL:
            scale, unit = 2.0 * math.pi / INCREMENTS_PER_TURN, "rad/s"
        signals.append(_signal(name, start, length, signed, scale, unit))
        start += length
    return Message(layout.cob_id, layout.name, layout.length, signals)


def cia402_database(node_id: int, od=None, master_node_id: int = MASTER_NODE_ID
                    ) -> cantools.database.can.Database:
    """els.dbc's messages and the CANopen frames of drive `node_id` (its EDS: `od`)."""
    od = cia402.default_od(node_id) if od is None else od
    layouts = cia402.cst_layouts(od, node_id)
    rated_mnm = od[cia402.MOTOR_RATED_TORQUE].default
    torque_scale = cia402.TorqueScale(rated_mnm, od[cia402.MAX_TORQUE].default).nm_per_raw
    db = cantools.database.load_string(default_protocol().database.as_dbc_string(), "dbc")
    db.messages.extend([
        Message(0x000, "NMT", 2, [_signal("COMMAND", 0, 8, choices=NMT_COMMANDS),
                                  _signal("NODE_ID", 8, 8)]),
        Message(cia402.SYNC_COB_ID, "CANOPEN_SYNC", 1, [_signal("COUNTER", 0, 8)]),
        Message(cia402.EMCY_BASE + node_id, "EMCY", 8, [
            _signal("ERROR_CODE", 0, 16), _signal("ERROR_REGISTER", 16, 8),
            _signal("MANUFACTURER", 24, 40)]),
        _pdo(layouts.rpdo1, od, torque_scale),
        _pdo(layouts.tpdo1, od, torque_scale),
        _pdo(layouts.tpdo2, od, torque_scale),
        Message(cia402.HEARTBEAT_BASE + node_id, "DRIVE_HEARTBEAT", 1,
                [_signal("NMT_STATE", 0, 8, choices=NMT_STATES)]),
        Message(cia402.HEARTBEAT_BASE + master_node_id, "MASTER_HEARTBEAT", 1,
                [_signal("NMT_STATE", 0, 8, choices=NMT_STATES)]),
        *(Message(base + node_id, name, 8, [
            _signal("COMMAND", 0, 8), _signal("INDEX", 8, 16), _signal("SUBINDEX", 24, 8),
            _signal("DATA", 32, 32)])
          for base, name in ((0x600, "SDO_REQUEST"), (0x580, "SDO_RESPONSE"))),
    ])
    db.refresh()
    return db


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m elsd.protocol.cia402_dbc",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--node-id", type=int, default=5, help="the drive's CANopen node id (5)")
    parser.add_argument("--eds", help="the drive's EDS/DCF (the shipped emulated drive's)")
    parser.add_argument("-o", "--output", help="write the DBC here (standard output)")
    args = parser.parse_args(argv)
    if not 1 <= args.node_id <= 127 or args.node_id == MASTER_NODE_ID:
        parser.error(f"--node-id must be 1..127 and not the master's {MASTER_NODE_ID},"
                     f" got {args.node_id}")
    try:
        od = canopen.import_od(args.eds, args.node_id) if args.eds else None
        text = cia402_database(args.node_id, od).as_dbc_string()
    except (OSError, ValueError, KeyError) as exc:
        print(f"cia402_dbc: {exc}", file=sys.stderr)
        return 2
    if args.output:
        with open(args.output, "w", encoding="ascii") as f:
            f.write(text)
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
