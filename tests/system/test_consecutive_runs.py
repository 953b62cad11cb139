"""Ten runs in one daemon against the lock-step emulator on the loopback bus (issue 20): every
run starts with the shaft unloaded, the tenth as the first.

Until issue 20 the ARMED approach moved the actuator to the profile's start with the loading
drive disabled: it dragged the motor through its friction (N F_c ~ 95 N.m at the output), and
every run after the first started with that twist as its error (~100 N.m at sample 0 at 1 kHz,
whole-run IAE 10-14 times the first run's: docs/operations.md). The approach is now RUNNING's
first phase, the drive enabled and the controller on T_ref = 0 (elsd/daemon/approach.py).
"""
from __future__ import annotations

import pytest

from tests.support.buses import fresh_bus
from tests.support.rig import (DRIVES, EMULATOR_WATCHDOG_S, HOST_STALL_ATTEMPTS, LOGIC_PERIOD_S, PROFILE,
                               SENSOR_OFF, Rig, stall_ended)
from tests.support.side_by_side import shared_run
from tests.support.timing import skip_if_the_machine_cannot_hold_real_time

RUNS = 10
SECONDS = 1.5
MAX_STALE = 0


def ten_runs(tmp_path, bus, drive: str) -> dict:
    """The summary of one daemon that ran PROFILE RUNS times on `drive`, each run ending IDLE.
    A run that a stall of the host ended (stall_ended: a timeout, an approach starved of fresh
    samples, a drive not enabled because the nodes did not keep pace; the FAULT is latched, so
    the daemon's later runs cannot follow) is the end of that daemon, and a fresh one on a
    fresh hub runs the ten again, up to HOST_STALL_ATTEMPTS times; any other fault fails at
    once. When every attempt was spoilt so, a skip with the figures if the machine cannot hold
    real time now, else a failure."""
    spoilt = []
    for attempt in range(HOST_STALL_ATTEMPTS):
        folder = tmp_path / f"attempt{attempt}"
        folder.mkdir()
        with Rig(folder, fresh_bus(bus, attempt), LOGIC_PERIOD_S,
                 # each run gets another stretch of the sensor's noise: SENSOR_OFF says what that does
                 emulator={"mode": "lock-step", **SENSOR_OFF,
                           "drive": {"watchdog_timeout_s": EMULATOR_WATCHDOG_S, "max_cycle_gap": 15}},
                 daemon={"supervisor": {"torque_timeout_periods": 20}}, drive=drive) as rig:
            rig.start_daemon()
            for k in range(RUNS):
                reply = rig.ctl("start", profile=PROFILE, duration_s=SECONDS)
                assert reply["ok"], reply
                rig.wait_for(lambda: rig.state() in ("IDLE", "FAULT") and rig.ctl("status")["run"] is None,
                             SECONDS * bus.time_scale + 60, f"the end of run {k + 1}")
                if rig.state() != "IDLE":
                    break
            rig.daemon.terminate()
            status = rig.wait_exit(60)
            summary = rig.summary()
        fault = summary["fault"]
        if fault is None:
            assert status == 0, status
            return summary
        assert stall_ended(summary), f"run {len(summary['runs'])} of {RUNS}: {fault}"
        spoilt.append(f"run {len(summary['runs'])} ended on {fault['kind']} ({fault['reason']})")
        print(f"\n{drive} attempt {attempt}: {spoilt[-1]}, a stall of the host; again")
    skip_if_the_machine_cannot_hold_real_time(LOGIC_PERIOD_S, spoilt)
    pytest.fail(f"{drive}: a fault ended a run in each of {HOST_STALL_ATTEMPTS} attempts: {'; '.join(spoilt)}")


@pytest.fixture(scope="module")
def daemons() -> dict:
    """Both drives' daemons, started together by the first test on the unix bus
    (tests/support/side_by_side.py: ~20 s each, paced by the 4 ms period, not the CPU)."""
    return {}


@pytest.mark.slow
def test_ten_runs_of_one_daemon_start_unloaded_and_their_iae_agree(tmp_path_factory, bus_under_test,
                                                                    drive_protocol, daemons):
    summary = shared_run(daemons, DRIVES, lambda drive, bus: ten_runs(
        tmp_path_factory.mktemp(f"ten-runs-{drive}"), bus, drive), bus_under_test, drive_protocol)
    runs = summary["runs"]
    assert len(runs) == RUNS and all(r["outcome"] == "completed" for r in runs)
    report = [(r["initial_abs_error_nm"], r["iae_nm_s"], r["loop"]["answers_missing"]) for r in runs]
    for run in runs:
        assert run["samples"] == round(SECONDS / LOGIC_PERIOD_S)
        assert run["initial_abs_error_nm"] <= 5.0, report
    # A run whose controller stepped on stale samples (an answer past the window: the host
    # stalled the emulator or the daemon) is another closed loop, whatever its start: with more
    # than MAX_STALE of them its IAE is not compared. Seen with ~8 other jobs on the 2 cores:
    # up to 15 stale periods in a run, +24 % IAE with 5 of them; in a fresh-clone CI run (load
    # ~3) one stale sample took a run to +10.3 % of the first (3.980 against 3.609 N*m*s) while
    # the runs without one were within 4.5 % (3.665..3.772): only those are compared.
    compared = [r for r in runs if r["loop"]["answers_missing"] <= MAX_STALE]
    if len(compared) < 3:
        pytest.skip(f"the machine cannot hold real time: {RUNS - len(compared)} of {RUNS} runs "
                    f"stepped on more than {MAX_STALE} stale samples ({report})")
    for run in compared:
        assert run["iae_nm_s"] == pytest.approx(compared[0]["iae_nm_s"], rel=0.10), report
    assert all(r["approach_cycle"] < r["start_cycle"] for r in runs)
