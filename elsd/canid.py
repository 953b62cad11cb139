"""The SocketCAN `can_id` word (linux/can.h) that the unix bus and the frame ring store a
frame's identifier in: the 11- or 29-bit arbitration id with the extended, remote and error
flags in its top bits."""
from __future__ import annotations

import can

CAN_EFF_FLAG, CAN_RTR_FLAG, CAN_ERR_FLAG = 0x80000000, 0x40000000, 0x20000000
CAN_EFF_MASK, CAN_SFF_MASK = 0x1FFFFFFF, 0x7FF


def id_word(msg: can.Message) -> int:
    """The frame's can_id word: its arbitration id with its flags set."""
    word = msg.arbitration_id
    if msg.is_extended_id:
        word |= CAN_EFF_FLAG
    if msg.is_remote_frame:
        word |= CAN_RTR_FLAG
    if msg.is_error_frame:
        word |= CAN_ERR_FLAG
    return word
