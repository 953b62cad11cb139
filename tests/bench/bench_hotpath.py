"""The floor of the daemon's bus work: ElsCanDrive.read and .sync in a tight loop, one process.

    python tests/bench/bench_hotpath.py [--periods 20000]

Per simulated period: the three answers to SYNC(k) (TORQUE, DRIVE_STATUS, ACT_FB) are queued on
a SOCK_SEQPACKET pair in the unix bus's record format, then timed: `read` (recv through
python-can, E2E check and decode, the CAN-log ring, the Measurement), then `sync` (ACT_CMD and
SYNC, both encoded beforehand as the loop does, sent). The peer never sleeps and nothing else
runs, so this is the code's own cost with warm caches; the same stages inside the running
daemon (docs/performance.md) cost what the machine adds on top: a wake-up after each sleep,
the other CPU's processes, interrupts.
"""
from __future__ import annotations

import argparse
import os
import platform
import socket
import time

import can

from elsd.bus.unixbus import RECORD, UnixSocketBus
from elsd.daemon.drive import ElsCanDrive, Measurement
from elsd.protocol import Transmitter
from elsd.rings import FrameRing

ANSWERS = (
    ("TORQUE", {"T_S": 10.0, "SENSOR_FAULT": 0, "OVERRANGE": 0}),
    ("DRIVE_STATUS", {"STATE": 1, "FAULT_WATCHDOG": 0, "FAULT_ESTOP": 0, "FAULT_OVERCURRENT": 0,
                      "FAULT_OVERSPEED": 0, "FAULT_BAD_CMD": 0, "OMEGA_M": 1.0}),
    ("ACT_FB", {"THETA_A": 0.1, "OMEGA_A": 0.2}),
)


class PairBus(UnixSocketBus):
    """The unix bus's client on one end of a socket pair instead of a hub's socket."""

    def __init__(self, sock: socket.socket):
        self._attach(sock, "socket pair", receive_own_messages=False)
        can.BusABC.__init__(self, "socket pair")


def percentiles(ns: list[int]) -> str:
    ns = sorted(ns)
    n = len(ns)
    return (f"p50 {ns[n // 2] / 1e3:5.1f}  p90 {ns[n * 9 // 10] / 1e3:5.1f}  "
            f"p99 {ns[n * 99 // 100] / 1e3:5.1f} us")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--periods", type=int, default=20000)
    args = parser.parse_args()
    print(f"# bench_hotpath {time.strftime('%Y-%m-%d %H:%M:%S %Z')}, Linux {platform.release()}, "
          f"Python {platform.python_version()}, load {os.getloadavg()[0]:.2f}, {args.periods} periods")
    nodes, daemon_end = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    nodes.setblocking(False)
    bus = PairBus(daemon_end)
    ring = FrameRing(1 << 16)      # the CAN-log ring's code, in a private buffer
    drive = ElsCanDrive(bus, recorder=ring.record, spin=True)
    tx = Transmitter()
    m = Measurement()
    read_ns, sync_ns = [], []
    for k in range(args.periods):
        ring.drain()                                          # the child's part
        for name, signals in ANSWERS:
            msg = tx.encode(name, signals | {"COUNTER": k & 0x0F})
            nodes.send(RECORD.pack(msg.arbitration_id, msg.dlc, 0, 0, 0, bytes(msg.data), 0.0))
        t0 = time.perf_counter_ns()
        idle = drive.read(m, k, 0)
        read_ns.append(time.perf_counter_ns() - t0 - idle)
        if not m.answered(k):
            raise SystemExit(f"period {k}: the answers were not all taken")
        drive.actuator_command(k + 1, 0.1, 0.0, True)
        drive.prepare_sync(k + 1, 1.0, True, False)
        t0 = time.perf_counter_ns()
        drive.sync(k + 1, 1.0, True, False)
        sync_ns.append(time.perf_counter_ns() - t0)
        while True:                               # the nodes take ACT_CMD and SYNC
            try:
                nodes.recv(64)
            except BlockingIOError:
                break
    bus.shutdown()
    nodes.close()
    print(f"read, 3 answers:   {percentiles(read_ns)}")
    print(f"sync, ACT_CMD+SYNC: {percentiles(sync_ns)}")


if __name__ == "__main__":
    main()
