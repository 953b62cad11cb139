"""What a frame to another process costs the sender: a peer asleep in recv vs one that polls.

    python tests/bench/bench_wakeup.py [--rounds 3000]

Two processes on a SOCK_SEQPACKET socket pair (the unix bus's socket type), the sender on the
last CPU, the echoing peer on the first, one 24-byte record per 1 ms period, sent after a
sleep-then-spin wait as the daemon's loop does. Reported: the send() call and the round trip.
On a virtual machine, waking a peer that sleeps on another CPU is an inter-processor interrupt
the hypervisor delivers; the sender pays for it inside send(). This is why the daemon sends
ACT_CMD and SYNC back to back (one wake-up per period) and can poll for the answers instead of
sleeping (realtime.answer_wait: spin) — docs/performance.md.
"""
from __future__ import annotations

import argparse
import os
import socket
import time

RECORD = b"x" * 24


def peer(sock: socket.socket, cpu: int, poll: bool) -> None:
    os.sched_setaffinity(0, {cpu})
    sock.setblocking(not poll)
    while True:
        try:
            data = sock.recv(64)
        except BlockingIOError:
            continue
        if not data:
            return
        sock.send(data)


def run(rounds: int, poll: bool) -> tuple[list[int], list[int]]:
    cpus = sorted(os.sched_getaffinity(0))
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    pid = os.fork()
    if pid == 0:
        a.close()
        peer(b, cpus[0], poll)
        os._exit(0)
    b.close()
    os.sched_setaffinity(0, {cpus[-1]})
    sends, trips = [], []
    for _ in range(rounds):
        deadline = time.monotonic_ns() + 1_000_000
        while time.monotonic_ns() < deadline - 150_000:
            time.sleep(0.0001)
        while time.monotonic_ns() < deadline:
            pass
        t0 = time.perf_counter_ns()
        a.send(RECORD)
        t1 = time.perf_counter_ns()
        a.recv(64)
        t2 = time.perf_counter_ns()
        sends.append(t1 - t0)
        trips.append(t2 - t0)
    a.close()
    os.waitpid(pid, 0)
    return sorted(sends), sorted(trips)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3000)
    args = parser.parse_args()
    if len(os.sched_getaffinity(0)) < 2:
        print("needs two CPUs")
        return 1
    print(f"# bench_wakeup {time.strftime('%Y-%m-%d %H:%M:%S %Z')}, load {os.getloadavg()[0]:.2f}, "
          f"{args.rounds} rounds each, sender on the last CPU, peer on the first")
    for poll in (False, True, False, True):
        sends, trips = run(args.rounds, poll)
        n = len(sends)
        print(f"peer {'polls ' if poll else 'sleeps'}: send p50 {sends[n // 2] / 1e3:6.1f} us, "
              f"p99 {sends[int(n * 0.99)] / 1e3:6.1f} us; round trip p50 {trips[n // 2] / 1e3:6.1f} us, "
              f"p99 {trips[int(n * 0.99)] / 1e3:6.1f} us")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
