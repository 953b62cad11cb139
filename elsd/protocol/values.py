"""The protocol's named values, read from elsd/data/els.dbc at import: both processes take them here.

Every enum (a signal's VAL_ table), fault-flag name, node, e-stop frame, frame period and cycle
width the daemon or the emulator uses comes from the DBC; neither process types a code by hand,
so after a DBC edit the two cannot silently disagree. A name the code relies on that the DBC
lacks fails at import with a ProtocolError naming the DBC, the message, the signal, the missing
name and what the table has. tests/system/test_protocol_values.py compares every value with the DBC as
cantools reads it.
"""
from __future__ import annotations

import enum

from elsd.protocol.codec import Protocol, ProtocolError, default_protocol


def value_table(protocol: Protocol, message: str, signal: str, required: tuple[str, ...],
                name: str) -> type[enum.IntEnum]:
    """The VAL_ table of message.signal as an IntEnum called `name` (picklable, from this
    module); every name in `required` (the ones the code uses) must be in it."""
    return protocol.enum(message, signal, required, name, __name__)


def flag_signals(protocol: Protocol, message: str, prefix: str,
                 required: tuple[str, ...]) -> tuple[str, ...]:
    """The 1-bit signals of `message` whose name starts with `prefix`, in bit order."""
    signals = protocol.database.get_message_by_name(message).signals
    flags = tuple(s.name for s in sorted(signals, key=lambda s: s.start)
                  if s.name.startswith(prefix) and s.length == 1)
    missing = [n for n in required if n not in flags]
    if missing:
        raise ProtocolError(f"{protocol.source}: {message} lacks the flag(s) {', '.join(missing)} "
                            f"(has {', '.join(flags) or 'none'})")
    return flags


def cycle_time_s(protocol: Protocol, message: str) -> float:
    """The message's GenMsgCycleTime, s (for the frames repeated on a clock: HEARTBEAT, ESTOP_*)."""
    cycle_ms = protocol.database.get_message_by_name(message).cycle_time
    if not cycle_ms:
        raise ProtocolError(f"{protocol.source}: {message} has no GenMsgCycleTime")
    return cycle_ms / 1e3


def estop_frames(protocol: Protocol, nodes: type[enum.IntEnum]) -> dict[str, str]:
    """Sending node -> its ESTOP frame: the messages that carry SOURCE_NODE and REASON, one per
    node, the SOURCE_NODE range pinned to the sender's id (the CAN ID's cross-check)."""
    frames = {}
    for m in protocol.database.messages:
        names = {s.name for s in m.signals}
        if not {"SOURCE_NODE", "REASON"} <= names:
            continue
        source = m.get_signal_by_name("SOURCE_NODE")
        (sender,) = m.senders
        node_id = nodes.__members__.get(sender)
        if node_id is None or not source.minimum == source.maximum == node_id:
            raise ProtocolError(f"{protocol.source}: {m.name}.SOURCE_NODE must be pinned to its "
                                f"sender {sender}'s id in SOURCE_NODE's VAL_ table")
        frames[sender] = m.name
    missing = [n.name for n in nodes if n.name not in frames]
    if missing:
        raise ProtocolError(f"{protocol.source}: no ESTOP frame sent by {', '.join(missing)}")
    return frames


_DBC = default_protocol()

# HEARTBEAT.STATE: the daemon's state machine (elsd/daemon/state.py)
State = value_table(_DBC, "HEARTBEAT", "STATE", ("IDLE", "ARMED", "RUNNING", "STOPPING", "FAULT"), "State")
# DRIVE_STATUS.STATE: the loading drive's state
DriveState = value_table(_DBC, "DRIVE_STATUS", "STATE", ("DISABLED", "ENABLED", "FAULT"), "DriveState")
# SYNC.DRIVE_MODE
DriveMode = value_table(_DBC, "SYNC", "DRIVE_MODE", ("VOLTAGE", "FAULT_RESET"), "DriveMode")
# ESTOP_*.REASON: the codes the daemon sends for its faults (elsd/daemon/state.py Fault)
EstopReason = value_table(_DBC, "ESTOP_ELSD", "REASON",
                          ("OPERATOR", "WATCHDOG", "OVERTORQUE", "OVERCURRENT", "SENSOR_FAULT",
                           "PROTOCOL", "INTERNAL"), "EstopReason")
# ESTOP_*.SOURCE_NODE: every node's id
Node = value_table(_DBC, "ESTOP_ELSD", "SOURCE_NODE", ("ELSD", "LOAD_DRIVE", "TORQUE_SENSOR", "ACTUATOR"),
                   "Node")
DAEMON_NODE = "ELSD"
BENCH_NODES = frozenset(n.name for n in _DBC.database.nodes) - {DAEMON_NODE}
ESTOP_FRAME = estop_frames(_DBC, Node)                  # node -> its ESTOP frame
# DRIVE_STATUS's fault flags in bit order: the daemon's drive-fault mask has bit i for flag i.
# FAULT_BAD_CMD only flags a refused SYNC; the others latch and disable the drive.
DRIVE_FAULT_FLAGS = flag_signals(_DBC, "DRIVE_STATUS", "FAULT_",
                                 ("FAULT_WATCHDOG", "FAULT_ESTOP", "FAULT_OVERCURRENT",
                                  "FAULT_OVERSPEED", "FAULT_BAD_CMD"))
HEARTBEAT_PERIOD_S = cycle_time_s(_DBC, "HEARTBEAT")
ESTOP_REPEAT_S = cycle_time_s(_DBC, "ESTOP_ELSD")
CYCLE_MODULUS = 1 << _DBC.database.get_message_by_name("SYNC").get_signal_by_name("CYCLE").length
