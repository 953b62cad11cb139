"""Runs of one daemon compared: the first run starts at rest, the next ones with the shaft twist
the ARMED approach left (docs/operations.md, "Comparing runs").

    python tests/bench/bench_second_run.py                   # 3 runs of 2 s at 1 kHz
    python tests/bench/bench_second_run.py --runs 4 --period 0.004 --seconds 3

One `elsd run` (no autostart) against the real-time `plant-emulator` on the loopback bus, as
the integration tests start them, with their tolerance of host stalls (the drive's CYCLE-gap
limit 15, the daemon's torque timeout 20 periods); `elsd ctl start` after each run has ended. Prints per run:
|e| at sample 0, the whole-run IAE and max |e|, and the steady ones (from STEADY_FROM_S on),
all from summary.json. A run that a stall of the host ends in FAULT is printed as such.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import uuid
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from tests.support.buses import BusUnderTest  # noqa: E402
from tests.support.rig import EMULATOR_WATCHDOG_S, PROFILE, Rig  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--seconds", type=float, default=2.0)
    parser.add_argument("--period", type=float, default=0.001)
    args = parser.parse_args()
    bus = BusUnderTest({"interface": "unix", "channel": f"@elsd-bench-{uuid.uuid4().hex[:8]}"},
                       args.period)
    with tempfile.TemporaryDirectory() as tmp, \
            Rig(Path(tmp), bus, args.period,
                emulator={"drive": {"watchdog_timeout_s": EMULATOR_WATCHDOG_S, "max_cycle_gap": 15}},
                daemon={"supervisor": {"torque_timeout_periods": 20}}) as rig:
        rig.start_daemon()
        for _ in range(args.runs):
            if not rig.ctl("start", profile=PROFILE, duration_s=args.seconds)["ok"]:
                break
            rig.wait_for(lambda: rig.state() in ("IDLE", "FAULT") and rig.ctl("status")["run"] is None,
                         args.seconds + 30, "the end of the run")
            if rig.state() == "FAULT":
                break
        rig.daemon.terminate()
        rig.wait_exit(30)
        summary = rig.summary()
    print(f"{PROFILE}, {args.seconds:g} s runs at {1 / args.period:g} Hz, one daemon")
    print("run  outcome    |e|(0) N*m  IAE N*m*s  max|e| N*m  steady from  IAE N*m*s  max|e| N*m")
    for k, run in enumerate(summary["runs"], 1):
        steady = run["steady"] or {"from_s": float("nan"), "iae_nm_s": float("nan"),
                                   "max_abs_error_nm": float("nan")}
        print(f"{k:>3}  {run['outcome']:<9}  {run['initial_abs_error_nm']:>10.3g}  "
              f"{run['iae_nm_s']:>9.4g}  {run['max_abs_error_nm']:>10.4g}  {steady['from_s']:>9g} s"
              f"  {steady['iae_nm_s']:>9.4g}  {steady['max_abs_error_nm']:>10.4g}")
    if summary["fault"]:
        print(f"FAULT: {summary['fault']['reason']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
