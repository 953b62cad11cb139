"""Per-period cost of the CiA 402 PDOs: our precomputed layouts against canopen's PdoMap objects.

    python tests/bench/bench_cia402.py [--batches 2000]

One period of the CST path is RPDO1 out (controlword, target torque) and TPDO1 (statusword)
and TPDO2 (torque actual, velocity) in; TPDO2 comes every 20th SYNC, but both are timed in
every period (the worst period). `layouts` packs and unpacks
them with the struct of elsd/protocol/cia402.py; `canopen` sets and reads the same variables
through canopen's PdoMap (`map[index].raw`, `map.data`, `map.on_message` as its receive
thread calls it), mapping read from the same EDS. The master's per-period logic (torque
scaling and one Sequencer step) is timed too. Median of batches of 100 calls, GC off.
"""
from __future__ import annotations

import argparse
import gc
import os
import platform
import statistics
import time

import canopen

from elsd.protocol import cia402 as c

NODE_ID = 5
BATCH = 100


def median_ns(call, batches: int) -> float:
    samples = []
    for _ in range(batches):
        t0 = time.perf_counter_ns()
        for _ in range(BATCH):
            call()
        samples.append((time.perf_counter_ns() - t0) / BATCH)
    return statistics.median(samples)


def ours():
    layouts = c.cst_layouts(c.default_od(NODE_ID), NODE_ID)
    rpdo, tpdo1, tpdo2 = layouts.rpdo1.codec, layouts.tpdo1.codec, layouts.tpdo2.codec
    in1, in2 = tpdo1.pack(0x1637), tpdo2.pack(-1234, 123456)

    def period():
        rpdo.pack(0x000F, 1234)
        tpdo1.unpack(in1)
        tpdo2.unpack(in2)
    return period


def theirs():
    node = canopen.RemoteNode(NODE_ID, c.default_eds_path())
    canopen.Network().add_node(node)
    node.rpdo.read(from_od=True)
    node.tpdo.read(from_od=True)
    rpdo, tpdo1, tpdo2 = node.rpdo[1], node.tpdo[1], node.tpdo[2]
    layouts = c.cst_layouts(c.default_od(NODE_ID), NODE_ID)
    in1 = layouts.tpdo1.codec.pack(0x1637)
    in2 = layouts.tpdo2.codec.pack(-1234, 123456)
    cw, torque = rpdo[c.CONTROLWORD], rpdo[c.TARGET_TORQUE]
    sw = tpdo1[c.STATUSWORD]
    ta, vel = tpdo2[c.TORQUE_ACTUAL], tpdo2[c.VELOCITY_ACTUAL]

    def period():
        cw.raw = 0x000F
        torque.raw = 1234
        bytes(rpdo.data)
        tpdo1.on_message(tpdo1.cob_id, in1, 0.0)
        sw.raw
        tpdo2.on_message(tpdo2.cob_id, in2, 0.0)
        (ta.raw, vel.raw)
    return period


def master_logic():
    seq, scale = c.Sequencer(10), c.TorqueScale(10000, 3000)
    seq.enable()
    statusword = c.DriveState.OPERATION_ENABLED.pattern | c.SW_REMOTE

    def period():
        seq.step(statusword)
        scale.target_raw(1.234)
    return period


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batches", type=int, default=2000)
    args = parser.parse_args()
    print(f"# bench_cia402 {time.strftime('%Y-%m-%d %H:%M:%S %Z')}, Linux {platform.release()},"
          f" Python {platform.python_version()}, canopen {canopen.__version__},"
          f" load {os.getloadavg()[0]:.2f}, {args.batches} x {BATCH} periods")
    gc.disable()
    for name, make in (("layouts (struct)", ours), ("canopen PdoMap", theirs),
                       ("sequencer + torque scale", master_logic)):
        print(f"{name:<26} {median_ns(make(), args.batches) / 1e3:7.2f} us per period")


if __name__ == "__main__":
    main()
