"""The shipped Kalman-filter gain file in the daemon (issue 21, item 4: "the daemon runs both
from the shipped files"): `stsmc_gwo_kalman.yaml` unchanged on the DBC drive, converted to motor
torque (elsd.gains.for_command, as `elsd demo --drive cia402` converts) on the CiA 402 drive, in
lock-step, against the offline engine of the same file. The emulator's sensor is off (each run
meets another stretch of its noise: tests/support/rig.py SENSOR_OFF); the filter keeps the
file's noise parameters (the default sensor's), as a bench's would."""
from __future__ import annotations

import subprocess
import sys

import pytest

from elsd.control import C_KAL, N_KALMAN_COEF, ControlOptions, Controller

from elsd.gains import for_command, kalman_gain_path, load_gain_file, write_gain_file
from elsd.scenario import get_scenario
from elsd.sim.engine import SimSetup, simulate_fast
from plant_emulator.params import DRIVE_COMMANDS, load_params
from tests.support.rig import DRIVES, SENSOR_OFF, lock_step_run
from tests.support.side_by_side import shared_run

PROFILE = "rated-sine-1hz"
DURATION_S = 1.5
IAE_REL = {"dbc": 0.01, "cia402": 0.05}     # the bus's steps (measured: 0.13 %, 0.07 %)


def kalman_run(tmp_path, bus, drive: str):
    """(the gain file the daemon ran, its run folder, its summary): the shipped Kalman file, on a
    CiA 402 drive converted to motor torque, in one lock-step run of PROFILE."""
    shipped = load_gain_file(kalman_gain_path("stsmc_gwo"))
    gain_path = kalman_gain_path("stsmc_gwo")
    if drive == "cia402":
        gain_path = tmp_path / "stsmc_gwo_kalman_motor_torque.yaml"
        write_gain_file(gain_path, for_command(shipped, DRIVE_COMMANDS["cia402"], load_params().K_d))
    return (gain_path, *lock_step_run(tmp_path, bus, drive, PROFILE, DURATION_S, emulator=SENSOR_OFF,
                                      daemon={"controller": {"gain_file": str(gain_path)}}, period_s=0.001))


@pytest.fixture(scope="module")
def kalman_runs() -> dict:
    """Both drives' runs, started together by the first test (tests/support/side_by_side.py)."""
    return {}


@pytest.mark.slow
def test_the_daemon_runs_the_shipped_kalman_file_as_the_engine_does(tmp_path_factory, bus_under_test,
                                                                     drive_protocol, kalman_runs):
    if bus_under_test.time_scale != 1.0:
        pytest.skip("host only: lock-step in slow motion at 1 kHz")
    params = load_params()
    shipped = load_gain_file(kalman_gain_path("stsmc_gwo"))
    assert shipped.options.filter == "kalman"
    gain_path, out, summary = shared_run(
        kalman_runs, DRIVES, lambda drive, bus: kalman_run(tmp_path_factory.mktemp(f"kalman-{drive}"), bus, drive),
        bus_under_test, drive_protocol)
    assert summary["gain_file"] == str(gain_path)
    gain_file = load_gain_file(gain_path)
    assert gain_file.options.filter == "kalman"
    setup = SimSetup(get_scenario(PROFILE).with_(duration_s=DURATION_S), params, 0.001,
                     options=gain_file.options, command=gain_file.command_quantity)
    engine = simulate_fast(setup, "stsmc", gain_file.gains)
    daemon_iae = summary["runs"][0]["iae_nm_s"]
    print(f"\n{drive_protocol}: kalman file, IAE daemon {daemon_iae:.5f}, engine {engine.cost:.5f} N*m*s")
    assert not engine.tripped and summary["runs"][0]["outcome"] == "completed"
    assert daemon_iae == pytest.approx(engine.cost, rel=IAE_REL[drive_protocol])


def test_a_controller_without_the_kalman_filter_solves_no_riccati():
    """The Kalman gain (a Riccati solve, scipy.linalg) is computed for the files that run the
    filter only: an svf controller's build imports no scipy.linalg and leaves its block zero."""
    code = ("import sys; from elsd.control import Controller, C_KAL, N_KALMAN_COEF; "
            "from plant_emulator.params import load_params; "
            "c = Controller('stsmc', {'q': 300.0, 'Y1': 0.007, 'Y2': 18.0}, load_params().loading_model(), 150.0, 1e-3); "
            "assert not c.coef[C_KAL:C_KAL + N_KALMAN_COEF].any(); "
            "assert 'scipy.linalg' not in sys.modules, 'scipy.linalg imported'")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    kalman = Controller("stsmc", {"q": 300.0, "Y1": 0.007, "Y2": 18.0}, load_params().loading_model(),
                        150.0, 1e-3, options=ControlOptions(filter="kalman"))
    assert kalman.coef[C_KAL:C_KAL + N_KALMAN_COEF].any()
