"""The bus's rounding alone, through the loop: the compiled engine with the bus's steps
(`SimSetup.through_the_bus()`, what the daemon and the emulator reproduce to 1e-9) against the
unrounded reference engine, per gain file and rated scenario (motion + eso). docs/model.md §13,
"The bus's rounding, through kappa".

    python tests/bench/bench_bus_rounding.py
"""
from __future__ import annotations

import numpy as np

from elsd.control import ControlOptions
from elsd.gains import default_gain_path, load_gain_file
from elsd.scenario import get_scenario
from elsd.sim.engine import SimSetup, simulate_fast, simulate_reference
from plant_emulator.params import load_params


def main() -> None:
    params = load_params()
    for name, nominal in (("stsmc_gwo", True), ("stsmc_gwo", False), ("pid_gwo", False)):
        gf = load_gain_file(default_gain_path(name, nominal=nominal))
        for scenario in ("rated-sine-5hz", "rated-sine-10hz", "rated-chirp"):
            duration = 10.0 if scenario == "rated-chirp" else 3.0
            setup = SimSetup(get_scenario(scenario).with_(duration_s=duration), params,
                             options=ControlOptions("motion", "eso", 50.0))
            bus = simulate_fast(setup.through_the_bus(), gf.controller, gf.gains).torque
            plain = simulate_reference(setup, gf.controller, gf.gains).torque
            d = np.abs(bus - plain)
            print(f"{name} ({'nominal' if nominal else 'robust'}) {scenario}: max |T_bus - T| = "
                  f"{d.max() * 1e3:.3g} mN.m at {d.argmax() * setup.dt:.3f} s")


if __name__ == "__main__":
    main()
