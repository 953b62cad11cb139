"""Compile every numba kernel into the on-disk cache, so that no process compiles at start-up.

    python -m elsd.precompile

The first `plant-emulator` or `elsd run` on a machine otherwise spends seconds (on the host) to
minutes (in the TCG test guest) compiling before it answers on the bus. Run this once after an
install or an update (deploy/install.sh does); tests/vm/run_vcan_tests.sh runs it on the host
with `NUMBA_CPU_NAME=generic` into a cache the guest then loads, since the guest's emulated CPU
differs from the host's and numba keys its cache on the CPU it compiles for.
"""
from __future__ import annotations

import argparse
import sys
import time

import numba


def compile_all() -> float:
    """Call each kernel once with the argument types production uses; return the seconds taken."""
    start = time.perf_counter()
    from elsd.control import CONTROLLERS, Controller
    from elsd.gains import default_gain_path, load_gain_file
    from elsd.sim.engine import SimSetup, simulate_batch, simulate_fast
    from elsd.scenario import DEFAULT_TUNING_SCENARIO, get_scenario
    from plant_emulator.model import Plant
    from plant_emulator.params import load_params

    params = load_params()
    plant = Plant(params)
    plant.advance(0.0, 0.0, 0.0, 0.0, 1e-3)
    _ = plant.torque
    setup = SimSetup(get_scenario(DEFAULT_TUNING_SCENARIO).with_(duration_s=0.01), params)
    for name, spec in CONTROLLERS.items():
        gains = load_gain_file(default_gain_path(spec.default_gain_file)).gains
        ctrl = Controller(name, gains, params.loading_model(), params.command_limit(), 1e-3)
        ctrl.step(0.0, 0.0, 0.0, 0.0)
        simulate_fast(setup, name, gains)
        simulate_batch(setup, name, [spec.gain_values(gains)])
    simulate_fast(setup, None)
    return time.perf_counter() - start


def main(argv: list[str] | None = None) -> int:
    argparse.ArgumentParser(prog="python -m elsd.precompile", description=__doc__,
                            formatter_class=argparse.RawDescriptionHelpFormatter).parse_args(argv)
    seconds = compile_all()
    print(f"numba kernels compiled or loaded in {seconds:.1f} s; cache {numba.config.CACHE_DIR}"
          f" (CPU {numba.config.CPU_NAME or 'host'})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
