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
from dataclasses import dataclass

import pytest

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

# The QEMU guest's Python is ~10x slower than the host's (docs/performance.md, "The development machine"): the daemon's
# own work per period is ~4 ms there and it stalls now and then for up to ~140 ms
# (tests/vm/README.md), so its loops run at 250 Hz of control time in slow motion x20 (one period
# every 80 ms of wall clock; realtime.time_scale: the drive's CYCLE-gap watchdog then trips only
# on a stall of more than 240 ms), the host's at the daemon's default 1 kHz in real time.
HOST_PERIOD_S = 0.001
VM_PERIOD_S = 0.004
VM_TIME_SCALE = 20.0


@dataclass(frozen=True)
class BusUnderTest:
    """A bus for cross-process tests: the open_bus() mapping, the control period to run, the
    slow motion (wall s per control s) to run it in, and the daemon's CPU latency request."""

    config: dict
    period_s: float
    time_scale: float = 1.0
    # No CPU latency request (realtime.cpu_latency_us) in these tests: on the development VM an
    # idle CPU that polls looks busy to the hypervisor (3 of 20 closed-loop runs with it ended
    # after a long host stall, 1 of 9 without; docs/performance.md), and in the TCG guest a
    # polling idle CPU is a host thread that spins. The demo's test checks that the daemon
    # holds its default request.
    cpu_latency_us: int | None = None

    @property
    def interface(self) -> str:
        return self.config["interface"]


@pytest.fixture(params=["unix", pytest.param("socketcan", marks=pytest.mark.socketcan)])
def bus_under_test(request, socketcan_channel) -> BusUnderTest:
    """The loopback unix bus (a private hub name per test) or, marked `socketcan`, vcan0."""
    if request.param == "unix":
        return BusUnderTest({"interface": "unix", "channel": f"@elsd-test-{uuid.uuid4().hex[:12]}"},
                            HOST_PERIOD_S)
    return vm_bus(socketcan_channel)


def vm_bus(channel: str) -> BusUnderTest:
    """vcan in the QEMU guest: 250 Hz in slow motion (above)."""
    return BusUnderTest({"interface": "socketcan", "channel": channel}, VM_PERIOD_S, VM_TIME_SCALE)
