"""The margin tunes' gain files in the daemon (issue 19: "the daemon runs the shipped files
unchanged"): the shipped `stsmc_gwo.yaml` and `pid_gwo.yaml` (filter none: the torque rate by the
backward difference; the PID with its reference feed-forward) unchanged on the DBC drive, in
lock-step, against the offline engine of the same file. The emulator's sensor is off
(tests/support/rig.py SENSOR_OFF)."""
from __future__ import annotations

import pytest

from elsd.gains import default_gain_path, load_gain_file
from elsd.scenario import get_scenario
from elsd.sim.engine import SimSetup, simulate_fast
from plant_emulator.params import load_params
from tests.support.rig import SENSOR_OFF, lock_step_run

PROFILE = "rated-sine-5hz"
DURATION_S = 1.5
IAE_REL = 0.01          # the bus's steps (the Kalman file's: 0.13 %)
LAW_OPTIONS = {"stsmc": (), "pid": (("reference_feedforward", 1.0),)}


@pytest.mark.slow
@pytest.mark.parametrize("controller", ["stsmc", "pid"])
@pytest.mark.parametrize("bus_under_test", ["unix"], indirect=True)
def test_the_daemon_runs_the_margin_file_as_the_engine_does(tmp_path, bus_under_test, controller):
    gain_path = default_gain_path(f"{controller}_gwo")
    gain_file = load_gain_file(gain_path, expect_controller=controller)
    assert gain_file.options.filter == "none" and gain_file.robust.k1_margin == 3.0
    assert gain_file.options.law_options == LAW_OPTIONS[controller]
    out, summary = lock_step_run(tmp_path, bus_under_test, "dbc", PROFILE, DURATION_S, emulator=SENSOR_OFF,
                                 daemon={"controller": {"type": controller, "gain_file": str(gain_path)}},
                                 period_s=0.001)
    assert summary["gain_file"] == str(gain_path)
    setup = SimSetup(get_scenario(PROFILE).with_(duration_s=DURATION_S), load_params(), 0.001,
                     options=gain_file.options, command=gain_file.command_quantity)
    engine = simulate_fast(setup, controller, gain_file.gains)
    daemon_iae = summary["runs"][0]["iae_nm_s"]
    print(f"\n{controller} margin file, IAE daemon {daemon_iae:.5f}, engine {engine.cost:.5f} N*m*s")
    assert not engine.tripped and summary["runs"][0]["outcome"] == "completed"
    assert daemon_iae == pytest.approx(engine.cost, rel=IAE_REL)
