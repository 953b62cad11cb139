"""The control loop's own work per RUNNING period, through the drive adapter, one process.

    python tests/bench/bench_loop_step.py [--periods 5000] [--repeats 10]

`ControlLoop.step` against an in-process DBC bench that answers every SYNC at once (no bus, no
codec: the loop, the supervisor, drive_output's sequencer, the adapter's lifecycle and the
controller kernel only), on a flat profile. Prints the median, min and max of the per-step
time over the repeats, and the memory tracemalloc sees the steps keep (the hot path allocates
nothing it need not). Compare two trees by running it with each on PYTHONPATH.
"""
from __future__ import annotations

import argparse
import statistics
import time
import tracemalloc

from elsd.control import Controller
from elsd.daemon.loop import ControlLoop, Profile, Request, RunRecord
from elsd.daemon.state import DRIVE_DISABLED, DRIVE_ENABLED, Limits, State
from elsd.gains import default_gain_path, load_gain_file
from elsd.rt import LoopStats
from plant_emulator.params import load_params


class InstantBench:
    """A DBC bench that answers at once: no torque, an ideal actuator, a drive that enables only
    while the HEARTBEAT says RUNNING."""

    def __init__(self):
        self.theta, self.answered, self.enabled, self.state = 0.0, -1, False, 0

    def sync(self, cycle, u_d_v, enable, reset):
        self.answered = cycle
        self.enabled = enable and (self.enabled or self.state == State.RUNNING)

    def prepare_sync(self, cycle, u_d_v, enable, reset):
        pass

    def actuator_command(self, cycle, theta_ref_rad, omega_ref_rad_s, enable):
        if enable:
            self.theta = theta_ref_rad

    def heartbeat(self, state):
        self.state = state

    def estop(self, reason):
        pass

    def read(self, m, cycle, wait_until_ns):
        if self.answered == cycle:
            m.torque_nm, m.torque_cycle = 0.0, cycle
            m.drive_state, m.drive_cycle = (DRIVE_ENABLED if self.enabled else DRIVE_DISABLED), cycle
            m.theta_a_rad, m.omega_a_rad_s, m.act_cycle = self.theta, 0.0, cycle
        return 0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--periods", type=int, default=5000)
    ap.add_argument("--repeats", type=int, default=10)
    args = ap.parse_args()
    params = load_params()
    ctrl = Controller("stsmc", load_gain_file(default_gain_path("stsmc_gwo")).gains,
                      params.loading_model(), params.U_d_max, 1e-3)
    loop = ControlLoop(InstantBench(), ctrl, Limits(150.0, params.U_d_max, 3), 1e-3, 0.01, 0.5,
                       "gains.yaml", params.N)
    flat = [0.0] * (2000 + args.periods * (args.repeats + 1))
    loop.commands.append(Request("start", RunRecord(Profile("flat", flat, flat, flat, flat, flat),
                                                    LoopStats(1e-3), LoopStats(1e-3), [])))
    k = 1
    while k < 2000:                              # ARMED, then warm
        loop.step(k, 0)
        k += 1
    assert loop.state is State.RUNNING
    per_step = []
    for _ in range(args.repeats):
        start = time.perf_counter_ns()
        for _ in range(args.periods):
            loop.step(k, 0)
            k += 1
        per_step.append((time.perf_counter_ns() - start) / args.periods / 1e3)
    tracemalloc.start()
    before, _ = tracemalloc.get_traced_memory()
    for _ in range(args.periods):
        loop.step(k, 0)
        k += 1
    after, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert loop.state is State.RUNNING
    print(f"step: median {statistics.median(per_step):.2f} us, min {min(per_step):.2f}, "
          f"max {max(per_step):.2f} ({args.repeats} x {args.periods} RUNNING periods); "
          f"kept {after - before} B, peak {peak - before} B over {args.periods} periods")


if __name__ == "__main__":
    main()
