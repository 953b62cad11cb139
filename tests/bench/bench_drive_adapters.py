"""Per-period cost of the two drive adapters alone: DbcDrive (over ElsCanDrive) and Cia402Drive.

    python tests/bench/bench_drive_adapters.py [--periods 20000] [--repeats 3] [--bus unix]
    python tests/bench/bench_drive_adapters.py --sends      # also each send's cost, by frame

One period of each, as the loop calls it: begin_cycle (ACT_CMD and SYNC out), read (the
period's answers taken: TORQUE, ACT_FB and DRIVE_STATUS, or TORQUE, ACT_FB and TPDO1, plus
TPDO2 every 20th), write (the next command: the DBC SYNC prepared, or RPDO1 sent). The
answers are built once, before the timing, and sent from the bench's end of the bus before
the period; the time read spends waiting for them on an empty bus is left out, as the loop's
compute figure leaves it out: what remains is the adapter's own work, encoding, decoding,
sends and receives included. The frames the adapter sent are drained outside the timing. Bus:
`unix` (the loopback hub, a child process: the daemon's bus in the tests and the demo) or
`virtual` (python-can's in-process bus, whose send deep-copies every frame). Both drives run
enabled (the CiA 402 one in Operation enabled, torque commanded). Median over the periods of
each repeat, GC off; the repeats alternate the two adapters.
"""
from __future__ import annotations

import argparse
import contextlib
import gc
import os
import platform
import statistics
import time
import uuid

import can

from elsd.bus import open_bus
from elsd.daemon.drive import DbcDrive, ElsCanDrive, Measurement
from elsd.daemon.state import Command, DriveOutput, DRIVE_DISABLED, DRIVE_ENABLED
from elsd.protocol import Transmitter
from tests.support.fake_cia402 import cia402_answers, enabled_cia402_drive
from tests.support.cia402_master import unix_hub

CONTROL = DriveOutput(Command.CONTROL, True, True)
PERIOD_S = 1e-3


def answers_dbc(tx: Transmitter, k: int, enabled: bool) -> list[can.Message]:
    nibble = k & 0x0F
    return [tx.encode("TORQUE", {"COUNTER": nibble, "OVERRANGE": 0, "SENSOR_FAULT": 0, "T_S": 12.5}),
            tx.encode("DRIVE_STATUS", {"COUNTER": nibble, "STATE": DRIVE_ENABLED if enabled else
                                       DRIVE_DISABLED, "OMEGA_M": 3.0, **{f: 0 for f in (
                                           "FAULT_WATCHDOG", "FAULT_ESTOP", "FAULT_OVERCURRENT",
                                           "FAULT_OVERSPEED", "FAULT_BAD_CMD")}}),
            tx.encode("ACT_FB", {"COUNTER": nibble, "THETA_A": 0.25, "OMEGA_A": -1.0})]


def timed_send(send, times: dict[int, list[int]]):
    def timed(msg, timeout=None):
        t0 = time.monotonic_ns()
        send(msg, timeout)
        times.setdefault(msg.arbitration_id, []).append(time.monotonic_ns() - t0)
    return timed


PARTS = ("period", "begin_cycle", "read", "write")


def time_adapter(drive, bench: can.BusABC, answers, periods: int, first: int) -> dict[str, float]:
    """Median ns of begin_cycle + read + write (less read's wait) over `periods` periods, and
    of each of the three."""
    m = Measurement()
    samples = {part: [] for part in PARTS}
    monotonic_ns = time.monotonic_ns
    for k in range(first, first + periods):
        for msg in answers[k % len(answers)]:
            bench.send(msg)
        t0 = monotonic_ns()
        drive.begin_cycle(k)
        t1 = monotonic_ns()
        idle_ns = drive.read(m, k, t1 + 1_000_000_000)     # (a stalled hub: up to 1 s)
        t2 = monotonic_ns()
        drive.write(k + 1, 1.0, CONTROL, 0.0, 0.0)
        t3 = monotonic_ns()
        for part, ns in zip(PARTS, (t3 - t0 - idle_ns, t1 - t0, t2 - t1 - idle_ns, t3 - t2)):
            samples[part].append(ns)
        while bench.recv(0.0) is not None:     # what the adapter sent: drained, not timed
            pass
        if not m.answered(k):
            raise RuntimeError(f"period {k}: the answers were not taken")
    return {part: statistics.median(values) for part, values in samples.items()}


def open_end(config: dict) -> can.BusABC:
    return open_bus(dict(config), source="bench_drive_adapters")


def dbc_setup(config: dict):
    bus = open_end(config)
    drive = DbcDrive(ElsCanDrive(bus))
    drive.configure()
    drive.activate(0)
    drive.report = DRIVE_DISABLED
    drive.enable(0)
    tx = Transmitter()
    # the E2E counters must run on: one answer set per cycle nibble, built in cycle order
    answers = [answers_dbc(tx, k, True) for k in range(16 * 16)]
    return drive, bus, answers


def cia402_setup(config: dict):
    bus = open_end(config)
    drive = enabled_cia402_drive(bus, PERIOD_S)
    return drive, bus, cia402_answers(drive)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--periods", type=int, default=20000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--bus", choices=("unix", "virtual"), default="unix")
    parser.add_argument("--sends", action="store_true",
                        help="time every bus.send of the adapters too, by COB-ID (a timer around"
                             " each send, inside the period's figures)")
    args = parser.parse_args()
    print(f"# bench_drive_adapters {time.strftime('%Y-%m-%d %H:%M:%S %Z')}, Linux"
          f" {platform.release()}, Python {platform.python_version()},"
          f" load {os.getloadavg()[0]:.2f}, {args.bus} bus, {args.repeats} x {args.periods}"
          f" periods each")
    with contextlib.ExitStack() as stack:
        if args.bus == "unix":
            config = {"interface": "unix", "channel": stack.enter_context(unix_hub())}
        else:
            config = {"interface": "virtual", "channel": f"bench-adapters-{uuid.uuid4().hex}"}
        sends: dict[str, dict[int, list[int]]] = {"dbc": {}, "cia402": {}}
        results = run(config, args.repeats, args.periods, sends if args.sends else None)
    print("median us per period, each repeat:")
    for name, repeats in results.items():
        for part in PARTS:
            print(f"  {name:<7}{part + (':' if part != 'period' else ' (all three):'):<22}"
                  f"{' '.join(f'{r[part] / 1e3:6.1f}' for r in repeats)}")
    if args.sends:
        print("median us per send, all repeats:")
        for name, by_id in sends.items():
            print(f"  {name:<7}" + "  ".join(f"0x{cob:03X} {statistics.median(ns) / 1e3:.1f}"
                                            for cob, ns in sorted(by_id.items())))


def run(config: dict, repeats: int, periods: int,
        sends: dict | None = None) -> dict[str, list[dict[str, float]]]:
    gc.disable()
    results = {"dbc": [], "cia402": []}
    for repeat in range(repeats):
        order = ("dbc", "cia402") if repeat % 2 == 0 else ("cia402", "dbc")
        for name in order:
            bench = open_end(config)
            drive, bus, answers = (dbc_setup if name == "dbc" else cia402_setup)(config)
            if sends is not None:
                bus.send = timed_send(bus.send, sends[name])
            time.sleep(0.1)                     # both ends connected to the hub
            results[name].append(time_adapter(drive, bench, answers, periods, 0))
            bus.shutdown()
            bench.shutdown()
    gc.enable()
    return results


if __name__ == "__main__":
    main()
