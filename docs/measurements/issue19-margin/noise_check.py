"""The rated scenarios run without sensor noise; `filter: none` differentiates the raw torque.
This runs each file on the nominal plant's rated scenarios with white sensor noise of the
emulator's 0.01 N.m and 4x that (the Kalman x4 files' sensor): IAE per scenario, the error's RMS
above 30 Hz, and the minimum K1 margin with that noise.

    PYTHONPATH=. python docs/measurements/issue19-margin/noise_check.py FILE...
"""
import sys
from dataclasses import replace

from elsd.gains import load_gain_file
from elsd.scenario import get_scenario
from elsd.sim.engine import SimSetup, simulate_fast
from elsd.sim.margin import OSC_HZ, RATED_SCENARIOS, high_passed_rms, min_margin, rated_setups
from plant_emulator.params import load_params

P = load_params(None)
for path in sys.argv[1:]:
    gf = load_gain_file(path)
    for noise in (0.0, 0.01, 0.04):
        base = SimSetup(get_scenario(RATED_SCENARIOS[0]), P, gf.period_s, options=gf.options, command=gf.command_quantity)
        setups = {k: replace(s, scenario=s.scenario.with_(torque_noise_nm=noise)) for k, s in rated_setups(base).items()}
        cells = []
        for name, s in setups.items():
            run = simulate_fast(s, gf.controller, gf.gains)
            hf = high_passed_rms(run.error[run.error.size // 2:], s.dt, OSC_HZ) if not run.tripped else float("nan")
            cells.append(f"{name[6:]} {'tripped' if run.tripped else f'{run.cost:.3g}'}/{hf:.2g}")
        m = min_margin(setups, gf.controller, gf.gains)
        print(f"{path.split('/')[-1]} noise {noise:g} N.m: IAE/hf-rms {', '.join(cells)}; margin {m.minimum:.3g}", flush=True)
