"""Test-wide hooks.

Tests marked ``socketcan`` need a real SocketCAN interface (default ``vcan0``, or
``ELS_SOCKETCAN_CHANNEL``). Where there is none they are skipped with the reason;
tests/vm/run_vcan_tests.sh runs them in a VM that has one and sets
``ELS_SOCKETCAN_REQUIRED=1``, which turns that skip into a failure.
"""

import functools
import os
import socket
import uuid

import pytest

from tests.support.buses import HOST_PERIOD_S, BusUnderTest, vm_bus

IFF_UP = 0x1


@functools.cache
def _socketcan_unavailable(channel: str) -> str | None:
    if not hasattr(socket, "AF_CAN"):
        return "this Python has no socket.AF_CAN"
    try:
        socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
    except OSError as exc:
        return f"the kernel has no SocketCAN (AF_CAN socket: {exc.strerror})"
    try:
        with open(f"/sys/class/net/{channel}/flags") as flags:
            up = int(flags.read(), 16) & IFF_UP
    except OSError:
        return (
            f"no CAN interface {channel!r} (set ELS_SOCKETCAN_CHANNEL, create it with "
            "`ip link add dev vcan0 type vcan`, or run tests/vm/run_vcan_tests.sh)"
        )
    if not up:
        return f"CAN interface {channel!r} is down (`ip link set {channel} up`)"
    return None


@pytest.fixture(scope="session")
def socketcan_channel() -> str:
    """Name of the SocketCAN interface the ``socketcan`` tests use."""
    return os.environ.get("ELS_SOCKETCAN_CHANNEL", "vcan0")


def pytest_runtest_setup(item: pytest.Item) -> None:
    if item.get_closest_marker("socketcan") is None:
        return
    reason = _socketcan_unavailable(os.environ.get("ELS_SOCKETCAN_CHANNEL", "vcan0"))
    if reason is None:
        return
    if os.environ.get("ELS_SOCKETCAN_REQUIRED") == "1":
        pytest.fail(f"SocketCAN is required here but unavailable: {reason}", pytrace=False)
    pytest.skip(f"SocketCAN unavailable: {reason}")


# --- the bus the daemon's integration tests run on ----------------------------------------------

@pytest.fixture(params=["unix", pytest.param("socketcan", marks=pytest.mark.socketcan)])
def bus_under_test(request, socketcan_channel) -> BusUnderTest:
    """The loopback unix bus (a private hub name per test) or, marked `socketcan`, vcan0."""
    if request.param == "unix":
        return BusUnderTest({"interface": "unix", "channel": f"@elsd-test-{uuid.uuid4().hex[:12]}"},
                            HOST_PERIOD_S)
    return vm_bus(socketcan_channel)


@pytest.fixture(params=["dbc", "cia402"])
def drive_protocol(request) -> str:
    """The loading drive's protocol in both processes (tests/support/rig.py DRIVES): our DBC
    drive, or a CANopen CiA 402 drive in cyclic synchronous torque."""
    return request.param
