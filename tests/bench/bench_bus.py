"""Cross-process round trip, unix hub against python-can-remote: python tests/bench/bench_bus.py.

Process A sends a frame, process B answers it, A receives the answer; A times each round trip
with the GC off. Each transport's server runs as its own process on this machine (the unix hub
on an abstract socket, can_remote bound to 127.0.0.1), as they would beside the daemon and
the emulator. `--bus socketcan:vcan0` measures a kernel bus too where there is one.
"""
from __future__ import annotations

import argparse
import contextlib
import gc
import json
import os
import socket
import statistics
import subprocess
import sys
import time
from collections.abc import Iterator

import can

from elsd.bus import open_bus

PING_ID, PONG_ID, STOP_ID = 0x100, 0x101, 0x7FF
WARMUP = 500
SERVER_READY_TIMEOUT_S = 10.0


def echo(config: dict) -> None:
    """Process B: answer every PING until STOP."""
    gc.disable()
    with open_bus(config) as bus:
        print("ready", flush=True)
        while True:
            msg = bus.recv(timeout=10.0)
            if msg is None or msg.arbitration_id == STOP_ID:
                return
            if msg.arbitration_id == PING_ID:
                bus.send(can.Message(arbitration_id=PONG_ID, data=msg.data, is_extended_id=False))


def ping(bus: can.BusABC, frames: int) -> list[float]:
    """Process A: round-trip times in microseconds."""
    times = []
    gc.disable()
    try:
        for i in range(WARMUP + frames):
            payload = i.to_bytes(4, "little")
            t0 = time.perf_counter_ns()
            bus.send(can.Message(arbitration_id=PING_ID, data=payload, is_extended_id=False))
            while True:
                reply = bus.recv(timeout=1.0)
                if reply is None:
                    raise RuntimeError(f"no answer to frame {i} within 1 s")
                if reply.arbitration_id == PONG_ID and bytes(reply.data) == payload:
                    break
            if i >= WARMUP:
                times.append((time.perf_counter_ns() - t0) / 1e3)
    finally:
        gc.enable()
    return times


def _wait_line(process: subprocess.Popen, expected: str) -> None:
    line = process.stdout.readline()
    if not line.startswith(expected):
        raise RuntimeError(f"{process.args}: expected {expected!r}, got {line!r}")


def _free_loopback_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_tcp(port: int) -> None:
    deadline = time.monotonic() + SERVER_READY_TIMEOUT_S
    while time.monotonic() < deadline:
        with contextlib.suppress(OSError), socket.create_connection(("127.0.0.1", port), 0.2):
            return
        time.sleep(0.05)
    raise RuntimeError(f"can_remote did not listen on 127.0.0.1:{port}")


@contextlib.contextmanager
def _process(args: list[str], quiet: bool = False) -> Iterator[subprocess.Popen]:
    process = subprocess.Popen(args, stdout=subprocess.PIPE, text=True,
                               stderr=subprocess.DEVNULL if quiet else None)
    try:
        yield process
    finally:
        process.terminate()
        process.wait(timeout=5)


@contextlib.contextmanager
def server(transport: str) -> Iterator[dict]:
    """Start the transport's server, yield the bus configuration its clients use."""
    if transport == "unix":
        path = f"@elsd-bench-{os.getpid()}"
        with _process([sys.executable, "-m", "elsd.bus.hub", "--path", path]) as hub:
            _wait_line(hub, "ready")
            yield {"interface": "unix", "channel": path}
    elif transport == "remote":
        port = _free_loopback_port()
        with _process([sys.executable, "-m", "can_remote", "-i", "virtual", "-c", "0",
                       "-H", "127.0.0.1", "-p", str(port)], quiet=True):
            _wait_tcp(port)
            yield {"interface": "remote", "channel": f"ws://127.0.0.1:{port}/"}
    else:
        interface, _, channel = transport.partition(":")
        yield {"interface": interface, "channel": channel}


def measure(transport: str, frames: int) -> list[float]:
    echo_args = [sys.executable, __file__, "--echo"]
    with server(transport) as config, _process([*echo_args, json.dumps(config)]) as b:
        _wait_line(b, "ready")
        with open_bus(config) as bus:
            times = ping(bus, frames)
            bus.send(can.Message(arbitration_id=STOP_ID, is_extended_id=False))
        b.wait(timeout=5)
    return times


def summary(times: list[float]) -> str:
    ordered = sorted(times)
    def q(p):
        return ordered[min(len(ordered) - 1, int(p * len(ordered)))]
    return (f"p50 {statistics.median(ordered):7.1f}  p99 {q(0.99):7.1f}  p99.9 {q(0.999):7.1f}"
            f"  max {ordered[-1]:8.1f} us  (n={len(ordered)})")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=20000, help="round trips per transport")
    parser.add_argument("--bus", action="append",
                        help="unix, remote, or interface:channel (default: unix and remote)")
    parser.add_argument("--echo", metavar="CONFIG", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.echo:
        echo(json.loads(args.echo))
        return 0
    for transport in args.bus or ["unix", "remote"]:
        print(f"{transport:<10} {summary(measure(transport, args.frames))}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
