"""Which CAN bus a process uses is configuration: open_bus({interface, channel, bitrate?}).

    socketcan  channel can0 / vcan0      the bench PC, a laptop with vcan, the QEMU guest
    unix       channel @els or a path    loopback-only hub (python -m elsd.bus.hub), hosts
                                         without kernel CAN; the default for host tests
    remote     channel ws://127.0.0.1:54701/   python-can-remote server bound to loopback
    virtual    channel any name          python-can's in-process bus (one process only)
"""
from __future__ import annotations

from collections.abc import Mapping

import can

from elsd.bus.unixbus import UnixSocketBus

INTERFACES = ("socketcan", "unix", "remote", "virtual")
KEYS = ("interface", "channel", "bitrate", "receive_own_messages")


def open_bus(config: Mapping[str, object], source: str = "bus configuration",
             can_filters: can.typechecking.CanFilters | None = None) -> can.BusABC:
    """Open the bus `config` names; errors name `source`, the field and what it allows.
    can_filters: python-can's acceptance filters (in the kernel on socketcan, in the client on
    the others)."""
    unknown = sorted(set(config) - set(KEYS))
    if unknown:
        raise ValueError(f"{source}: unknown field(s) {', '.join(unknown)}; allowed: "
                         f"{', '.join(KEYS)}")
    interface = config.get("interface")
    if interface not in INTERFACES:
        raise ValueError(f"{source}: interface = {interface!r}, allowed: {', '.join(INTERFACES)}")
    channel = config.get("channel")
    if not isinstance(channel, str) or not channel:
        raise ValueError(f"{source}: channel = {channel!r}, must be a non-empty string "
                         f"(e.g. can0, @els, ws://127.0.0.1:54701/)")
    options = {k: config[k] for k in ("bitrate", "receive_own_messages") if k in config}
    if interface == "unix":
        # No bitrate on a socket: the hub passes frames on as fast as it gets them.
        options.pop("bitrate", None)
        return UnixSocketBus(channel, can_filters=can_filters, **options)
    return can.Bus(interface=interface, channel=channel, can_filters=can_filters, **options)
