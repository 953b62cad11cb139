"""Today's files run bit for bit as before the feed-forward: run with PYTHONPATH at a checkout
of the code before it (`save OUT.npz`) and then at the code with it (`compare OUT.npz`): the
trace (torque, command, error, ...) of the gain files of GAINS (argument 3; default this
checkout's elsd/data/gains: the same files for both runs) on the rated 10 Hz sine and the rated
random, compared with numpy.array_equal. FILES are the names measured on the PID branch, before
the margin tunes became the shipped files (stsmc_gwo_margin then; give a folder that has them)."""
import sys
from pathlib import Path

import numpy as np

from elsd.gains import load_gain_file
from elsd.scenario import get_scenario
from elsd.sim.engine import SimSetup, simulate_fast, simulate_reference as simulate
from plant_emulator.params import load_params

FILES = ("pid_gwo", "pid_zn", "pid_gwo_kalman", "pid_gwo_kalman_x4", "stsmc_gwo", "stsmc_gwo_margin")
P = load_params()
GAINS = sys.argv[3] if len(sys.argv) > 3 else str(Path(__file__).resolve().parents[3] / "elsd" / "data" / "gains")
traces = {}
for name in FILES:
    gf = load_gain_file(f"{GAINS}/{name}.yaml")
    for sc in ("rated-sine-10hz", "rated-random"):
        setup = SimSetup(get_scenario(sc), P, gf.period_s, options=gf.options, command=gf.command_quantity)
        traces[f"{name}/{sc}/fast"] = simulate_fast(setup, gf.controller, gf.gains).trace
        traces[f"{name}/{sc}/reference"] = simulate(setup, gf.controller, gf.gains).trace
if sys.argv[1] == "save":
    np.savez(sys.argv[2], **traces)
else:
    old = np.load(sys.argv[2])
    same = {k: bool(np.array_equal(old[k], v)) for k, v in traces.items()}
    print(f"{sum(same.values())} of {len(same)} traces equal, {sum(v.size for v in traces.values())} values")
    for k, v in same.items():
        if not v:
            print("DIFFERS:", k)
