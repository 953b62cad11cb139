"""Which CAN bus a process uses is configuration: open_bus({interface, channel, bitrate?}).

An interface is a name python-can's interface registry knows (can.interfaces.VALID_INTERFACES:
its own backends and those installed as `can.interface` entry points), opened by can.Bus, and
one of TRANSPORTS: the bench's CAN adapters and the local buses, e.g.

    socketcan  channel can0 / vcan0      the bench PC, a laptop with vcan, the QEMU guest
    unix       channel @els or a path    loopback-only hub (python -m elsd.bus.hub), hosts
                                         without kernel CAN; the default for host tests; our
                                         entry point (pyproject.toml: elsd.bus.unixbus)
    remote     channel ws://127.0.0.1:54701/   python-can-remote server bound to loopback
    virtual    channel any name          python-can's in-process bus (one process only)

python-can's interfaces that carry frames over an IP network (to a socketcand server, or onto
multicast groups) are not in TRANSPORTS: frames of a bench leave the machine only on its CAN
wire. A bitrate is passed on to the interface (the unix hub ignores it: it passes frames on as
fast as it gets them).
"""
from __future__ import annotations

from collections.abc import Mapping

import can
import can.interfaces

# The transports this project opens: the local buses, and python-can's backends for CAN adapters
# (USB, PCI, serial) on the bench PC.
LOCAL = frozenset({"socketcan", "unix", "virtual", "remote"})
ADAPTERS = frozenset({"canalystii", "cantact", "etas", "gs_usb", "iscan", "ixxat", "kvaser",
                      "neousys", "neovi", "nican", "nixnet", "pcan", "robotell", "seeedstudio",
                      "serial", "slcan", "systec", "usb2can", "vector"})
TRANSPORTS = LOCAL | ADAPTERS
INTERFACES = tuple(sorted(can.interfaces.VALID_INTERFACES & TRANSPORTS))
KEYS = ("interface", "channel", "bitrate", "receive_own_messages")


def interface_problem(interface: object) -> str | None:
    """None if `interface` may be opened, else what is wrong, listing the valid names."""
    if isinstance(interface, str) and interface in can.interfaces.VALID_INTERFACES - TRANSPORTS:
        return (f"{interface!r} is refused: not a CAN adapter or a local bus "
                f"(it carries frames over the IP network)")
    if interface not in INTERFACES:
        return f"must be one of {', '.join(INTERFACES)}, got {interface!r}"
    return None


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
    if interface_problem(interface) is not None:
        raise ValueError(f"{source}: interface = {interface!r}, allowed: {', '.join(INTERFACES)}")
    channel = config.get("channel")
    if not isinstance(channel, str) or not channel:
        raise ValueError(f"{source}: channel = {channel!r}, must be a non-empty string "
                         f"(e.g. can0, @els, ws://127.0.0.1:54701/)")
    options = {k: config[k] for k in ("bitrate", "receive_own_messages") if k in config}
    return can.Bus(interface=interface, channel=channel, can_filters=can_filters, **options)
