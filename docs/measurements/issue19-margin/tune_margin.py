"""The short re-tunes of docs/measurements/issue19-margin.md: GWO on the README's robust set
(rated 1, 5, 10 Hz sines and the chirp x the nominal plant and its 7 single corners, risk worst,
IAE) with the K1 margin held on every rated scenario run 10 s (the margin command's test), the
leader screen on, with a torque-rate filter and a boundary layer given.

    PYTHONPATH=. python docs/measurements/issue19-margin/tune_margin.py CONTROLLER FILTER PHI MARGIN AGENTS ITERATIONS OUT
    e.g. stsmc none 0 2.7 20 20 stsmc.yaml   (PHI 0: no boundary layer)

`elsd tune` cannot do this yet: the tuner's gain file (elsd/tune/tuner.py _file) does not carry
the law options, and its sets hold the margin on the 4 s 1 Hz sine.
"""
import sys
import time
from dataclasses import replace

from elsd.control import ControlOptions
from elsd.gains import write_gain_file
from elsd.sim.margin import MIN_DURATION_S, RATED_SCENARIOS
from elsd.tune.robust import SCENARIO_SETS
from elsd.tune.tuner import tune_robust
from plant_emulator.params import load_params

controller, filt, phi, margin = sys.argv[1], sys.argv[2], float(sys.argv[3]), float(sys.argv[4])
agents, iterations, out = int(sys.argv[5]), int(sys.argv[6]), sys.argv[7]
scenario_set = replace(SCENARIO_SETS["robust"], k1_margin=margin, margin_scenario="rated-sine-10hz",
                       margin_duration_s=MIN_DURATION_S, margin_scenarios=RATED_SCENARIOS, screen=True)
law = (("boundary_layer_nm_s", phi),) if phi else ()
options = ControlOptions("motion", "eso", 50.0, filt, law_options=law)
t0 = time.time()
gf = tune_robust(load_params(None), controller, scenario_set, agents=agents, iterations=iterations, seed=1,
                 options=options).gain_file
gf = replace(gf, law_options=dict(law) or None,
             notes=gf.notes + f"; issue 19 MARGIN re-tune: filter {filt}, boundary layer {phi:g} N*m/s, K1 margin "
                              f"{margin:g} held on every rated scenario (10 s), {agents} agents x {iterations} "
                              f"iterations, {time.time() - t0:.0f} s")
write_gain_file(out, gf)
print(out, gf.gains, gf.cost_value, f"{time.time() - t0:.1f} s")
