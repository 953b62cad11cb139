"""An independent model of the receive rules of docs/protocol.md §3, built on cantools and a
bitwise CRC: the kind a receiver must count each frame as. The property tests check the
daemon's Receiver against it; the fuzz benchmark knows each frame's fate from it in advance."""
from __future__ import annotations

import can

from elsd.protocol import default_protocol

PROTOCOL = default_protocol()
DROP_KINDS = ("bad_frame_type", "unknown_id", "wrong_length", "bad_checksum", "repeated_counter",
              "out_of_range")


def crc8_bitwise(data: bytes) -> int:
    """CRC-8/SAE-J1850 bit by bit: independent of the codec's table."""
    crc = 0xFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def with_crc(frame_id: int, payload: bytes) -> bytes:
    """Bytes 1.. preceded by the CRC over the data ID (ID low byte, high byte) and the payload."""
    return bytes([crc8_bitwise(frame_id.to_bytes(2, "little") + payload)]) + payload


class ReceiveModel:
    """What docs/protocol.md §3 says a receiver does with a frame: the kind it counts it as."""

    def __init__(self):
        self.last_counter: dict[int, int] = {}

    def classify(self, msg: can.Message) -> tuple[str, bool]:
        """(kind, skipped): kind is 'accepted' or the drop counter; skipped: a counter jump."""
        if msg.is_remote_frame or msg.is_error_frame or msg.is_fd:
            return "bad_frame_type", False
        if msg.is_extended_id or msg.arbitration_id not in PROTOCOL.by_id:
            return "unknown_id", False
        message = PROTOCOL.by_id[msg.arbitration_id].message
        data = bytes(msg.data)
        if len(data) != message.length or msg.dlc != message.length:
            return "wrong_length", False
        if with_crc(msg.arbitration_id, data[1:]) != data:
            return "bad_checksum", False
        counter = data[1] & 0x0F
        last = self.last_counter.get(msg.arbitration_id)
        if counter == last:
            return "repeated_counter", False
        self.last_counter[msg.arbitration_id] = counter
        skipped = last is not None and (counter - last) % 16 != 1
        raw = message.decode(data, decode_choices=False, scaling=False)
        for signal in message.signals:
            value = raw[signal.name] * signal.scale + signal.offset
            tolerance = abs(signal.scale) * 1e-6
            if (signal.minimum is not None and value < signal.minimum - tolerance
                    or signal.maximum is not None and value > signal.maximum + tolerance):
                return "out_of_range", skipped
        return "accepted", skipped
