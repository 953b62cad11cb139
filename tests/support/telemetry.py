"""Fake runs for the telemetry path: rows of the control loop's layout, pushed into a SampleRing
as the loop would."""
from __future__ import annotations

import time

import numpy as np

from elsd.daemon.loop import ROW_FIELDS
from elsd.telemetry import SampleRing

TORQUE = ROW_FIELDS.index("torque_nm")


def loop_row(k: int) -> np.ndarray:
    """Row k of a fake run: every channel distinct, cycle k, t_s = k ms."""
    row = k + np.arange(len(ROW_FIELDS)) / 100.0
    row[ROW_FIELDS.index("cycle")] = k
    row[ROW_FIELDS.index("t_s")] = k * 1e-3
    return row


def push_run(ring: SampleRing, samples: int, burst: int = 100) -> float:
    """Push rows 0..samples-1 in bursts (1 kHz-ish: the telemetry thread drains meanwhile);
    return the time spent inside push."""
    inside = 0.0
    rows = [loop_row(k) for k in range(samples)]
    for start in range(0, samples, burst):
        t0 = time.perf_counter()
        for row in rows[start:start + burst]:
            ring.push(row)
        inside += time.perf_counter() - t0
        time.sleep(0.01)
    return inside
