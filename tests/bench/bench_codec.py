"""Per-frame cost of the codec against plain cantools: python tests/bench/bench_codec.py.

Median of many timed batches (a batch of calls per clock read, so timer overhead and
resolution do not count), with the garbage collector off as in the control loop.
"""
from __future__ import annotations

import argparse
import gc
import statistics
import time

from elsd.protocol.codec import Receiver, Transmitter, default_protocol

BATCH = 100


def typical_signals(spec) -> dict[str, float]:
    """Three quarters up each signal's range: inside it, and wide enough to fill the bits."""
    def value(f):
        raw = f.raw_max - (f.raw_max - f.raw_min) // 4
        return raw if f.integral else raw * f.scale + f.offset
    return {f.name: value(f) for f in spec.fields}


def median_ns(call, arguments: list, batches: int) -> float:
    """Median cost of one call, cycling through `arguments` (one tuple per call)."""
    samples = []
    n = len(arguments)
    for b in range(batches):
        chunk = [arguments[(b * BATCH + i) % n] for i in range(BATCH)]
        t0 = time.perf_counter_ns()
        for args in chunk:
            call(*args)
        samples.append((time.perf_counter_ns() - t0) / BATCH)
    return statistics.median(samples)


def measure(batches: int) -> list[tuple[str, float, float, float, float]]:
    protocol = default_protocol()
    rows = []
    for spec in protocol.by_name.values():
        signals = typical_signals(spec)
        tx = Transmitter(protocol)
        if spec.has_counter:
            frames = [tx.encode(spec.name, signals) for _ in range(16)]
        else:   # SYNC: the counter is the cycle's low nibble
            frames = [tx.encode(spec.name, {**signals, "CYCLE": k}) for k in range(16)]
        rx = Receiver(protocol)
        # 16 consecutive counters in a ring: every decode sees a fresh counter.
        encode = median_ns(tx.encode, [(spec.name, signals)], batches)
        decode = median_ns(rx.decode, [(f,) for f in frames], batches)
        assert rx.counts.dropped() == 0, rx.counts
        full = {**signals, "CRC": 0, "COUNTER": 0} if spec.has_counter else {**signals, "CRC": 0}
        message = spec.message
        ct_encode = median_ns(message.encode, [(full,)], batches)
        ct_decode = median_ns(message.decode, [(bytes(frames[0].data),)], batches)
        rows.append((spec.name, encode, decode, ct_encode, ct_decode))
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batches", type=int, default=2000,
                        help=f"timed batches of {BATCH} calls per figure (default 2000)")
    args = parser.parse_args(argv)
    gc.disable()
    rows = measure(args.batches)
    print(f"{'frame':<20}{'encode us':>10}{'decode us':>10}{'cantools enc':>14}{'cantools dec':>14}")
    for name, enc, dec, ct_enc, ct_dec in rows:
        print(f"{name:<20}{enc / 1e3:>10.2f}{dec / 1e3:>10.2f}{ct_enc / 1e3:>14.2f}{ct_dec / 1e3:>14.2f}")
    by_name = {r[0]: r for r in rows}
    # One 1 kHz period of the daemon: encode ACT_CMD and SYNC, decode the three replies.
    period = (by_name["ACT_CMD"][1] + by_name["SYNC"][1] + by_name["TORQUE"][2]
              + by_name["DRIVE_STATUS"][2] + by_name["ACT_FB"][2])
    print(f"daemon codec work per period (2 encodes + 3 decodes): {period / 1e3:.1f} us")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
