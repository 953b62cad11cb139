"""Live loading (issue 21, item 3) over the bus: the daemon computes the torque reference each
period from the actuator's measured angle and speed (ACT_FB), the offline engine from its
plant's; on the lock-step emulator (tests/support/rig.py lock_step_run) both are one closed loop.
docs/model.md section 20.

The comparison (issue 21's target, 1 mN*m): the compiled engine (simulate_fast) with the bus's
steps on (SimSetup.through_the_bus(): T_S, THETA_A, OMEGA_A, THETA_A_REF, OMEGA_A_REF and the
drive's command unit rounded where the bus rounds them, elsd/sim/engine.py BusSteps) is the
daemon's run to the last bit: the daemon's live t_ref is the engine's on the encoder values it
received, from sample 0 (the approach leaves the plant at rest). The independent loop of
tests/support/through_the_bus.py (the codec's and cia402.TorqueScale's own arithmetic, no
BusSteps) is checked equal to the engine here too, so a wrong step in either shows. The engine
without the steps differs by what they do to the loop: the live load's own share is c1 x the
encoder's 10 urad step (0.9 mN*m at c1 = 180 N*m/rad) besides the U_d, T_S and theta_ref steps of a
command-loaded run, which the super-twisting law's sqrt|s| carries into another realisation of the
loop (tests/system/test_emulator.py, SENSOR_OFF's comment): measured on the DBC drive 1.60 mN*m
from 0.5 s on (5.40 mN*m before); a CiA 402 drive's target torque moves in the shipped EDS's
0.1 N*m of motor torque (0x6071 in 0.1 % of 0x6076 = 100 N*m): 77..100 mN*m at the shaft.
Printed; AGREEMENT_NM bounds the engine with the steps, UNROUNDED_NM the engine without.
"""
from __future__ import annotations

import json

import numpy as np
import pytest

from elsd.commission.records import load_run
from elsd.gains import load_gain_file
from elsd.scenario import SIG_LOAD_C, SIG_LOAD_K, SIG_OMEGA_REF, SIG_T_REF, SIG_THETA_REF, get_scenario
from elsd.sim.engine import SimSetup, simulate_fast
from plant_emulator.params import load_params
from tests.support.rig import DRIVES, SENSOR_OFF, lock_step_run
from tests.support.side_by_side import shared_run
from tests.support.through_the_bus import offline_through_the_bus

PROFILE = "live-varying-1hz"
DURATION_S = 2.0
PERIOD_S = 0.001            # the shipped gains' period (the rig's default gain files)
AGREEMENT_NM = 1e-3         # the target: lock-step and the offline engine to 1 mN*m
# ... the engine without the bus's steps, from STEADY_S on: 2.5 x the 100 mN*m measured on the
# CiA 402 drive (a quarter of a percent of the rated torque; a command-loaded T_ref would be
# N*m off), and their IAEs (measured: DBC 5e-5 .. 1e-7, CiA 402 0.5 .. 2.8 %)
UNROUNDED_NM = 0.25
IAE_REL = {"dbc": 0.01, "cia402": 0.05}
STEADY_S = 0.5              # elsd.daemon.loop.STEADY_FROM_S
LOOP_NM = 1e-9             # the engine with the steps against the independent loop (measured: 0)


def engines(setup: SimSetup, gain_file):
    """(the engine through the bus's steps, the engine without them), both compiled; the
    first checked against the independent loop (tests/support/through_the_bus.py)."""
    stepped = simulate_fast(setup.through_the_bus(), "stsmc", gain_file.gains)
    loop = offline_through_the_bus(setup, "stsmc", gain_file.gains)
    assert np.max(np.abs(stepped.torque - loop)) <= LOOP_NM
    return stepped, simulate_fast(setup, "stsmc", gain_file.gains)


@pytest.fixture(scope="module")
def live_runs() -> dict:
    """Both drives' runs of PROFILE, started together by the first test (tests/support/side_by_side.py)."""
    return {}


@pytest.mark.slow
def test_a_live_loaded_profile_runs_in_lock_step_with_the_offline_engine(tmp_path_factory, bus_under_test,
                                                                         drive_protocol, live_runs):
    if bus_under_test.time_scale != 1.0:
        pytest.skip("host only: lock-step in slow motion at 1 kHz")
    out, summary = shared_run(live_runs, DRIVES, lambda drive, bus: lock_step_run(
        tmp_path_factory.mktemp(f"live-{drive}"), bus, drive, PROFILE, DURATION_S, emulator=SENSOR_OFF,
        period_s=PERIOD_S), bus_under_test, drive_protocol)
    run = load_run(out)
    m = run.profile_samples
    gain_file = load_gain_file(summary["gain_file"])
    setup = SimSetup(get_scenario(PROFILE).with_(duration_s=DURATION_S), load_params(), PERIOD_S,
                     options=gain_file.options, command=gain_file.command_quantity)
    stepped, engine = engines(setup, gain_file)
    assert not stepped.tripped and not engine.tripped and m == stepped.t.size
    sig = stepped.sig
    assert np.ptp(sig[SIG_LOAD_K]) > 50.0 and np.ptp(sig[SIG_LOAD_C]) > 1.0 and np.ptp(sig[SIG_T_REF]) > 5.0
    exact = np.max(np.abs(run.torque[:m] - stepped.torque))
    unrounded = np.abs(run.torque[:m] - engine.torque)
    steady = round(STEADY_S / PERIOD_S)
    # the reference the daemon used: the profile's rows on the encoder it received
    t_ref = sig[SIG_T_REF] + sig[SIG_LOAD_K] * run.theta_a[:m] + sig[SIG_LOAD_C] * run.omega_a[:m]
    assert np.array_equal(run.t_ref[:m], t_ref)          # elsd.commission.records: the same
    assert np.max(np.abs(stepped.t_ref - t_ref)) <= AGREEMENT_NM       # the engine's, on its encoder
    e = np.abs(t_ref - run.torque[:m])
    iae = float(np.sum(0.5 * (e[1:] + e[:-1])) * PERIOD_S)
    s = summary["runs"][0]
    print(f"\n{drive_protocol}: max |T_bus - T_engine| through the bus's steps {exact * 1e3:.3g} mN*m; "
          f"without them {unrounded.max() * 1e3:.3f} mN*m, {unrounded[steady:].max() * 1e3:.3f} from "
          f"{STEADY_S:g} s; IAE {s['iae_nm_s']:.6f} (records {iae:.6f}), engine {stepped.cost:.6f} through "
          f"the steps, {engine.cost:.6f} without N*m*s")
    assert np.max(np.abs(stepped.torque)) > 50.0        # not a comparison between zeros
    assert exact <= AGREEMENT_NM
    assert s["iae_nm_s"] == pytest.approx(stepped.cost, rel=1e-6, abs=1e-9)
    assert unrounded[steady:].max() <= UNROUNDED_NM
    assert iae == pytest.approx(s["iae_nm_s"], rel=1e-6, abs=1e-9)
    assert s["iae_nm_s"] == pytest.approx(engine.cost, rel=IAE_REL[drive_protocol])
    # a command-loaded T_ref (c0 + c1 theta_ref + c2 omega_ref) is not what the daemon used
    command_mode = sig[SIG_T_REF] + sig[SIG_LOAD_K] * sig[SIG_THETA_REF] + sig[SIG_LOAD_C] * sig[SIG_OMEGA_REF]
    assert np.max(np.abs(command_mode - t_ref)) > 5.0
    assert json.loads((out / "summary.json").read_text())["runs"][0]["profile"] == PROFILE


FLIGHT = "flight:pull-up"
FLIGHT_S = 5.5              # the lead-in, the hold, the pull to -8 deg: the load past 20 N*m
# x10, not the rig's x5: in a fresh-clone CI run every one of six 6 s runs at x5 stepped on
# stale samples (1 to 181); at x10 here 1 of 2 did (4)
FLIGHT_TIME_SCALE = 10.0
FLIGHT_TORQUE_NM = 20.0     # the run reaches at least this (not a comparison between zeros)


@pytest.fixture(scope="module")
def flights() -> dict:
    """Both drives' flight runs, started together by the first test (tests/support/side_by_side.py:
    55 s of wall clock each at x10, paced by the slow motion, not the CPU)."""
    return {}


@pytest.mark.slow
def test_a_flight_runs_in_lock_step_with_the_offline_engine(tmp_path_factory, bus_under_test, drive_protocol,
                                                            flights):
    """Issue 21's target on a flight profile: the shipped pull-up, loaded from the measured
    position, on the lock-step emulator is the compiled engine through the bus's steps to 1 mN*m,
    on both drives; the daemon's t_ref is the flight's hinge moment on the encoder it received."""
    if bus_under_test.time_scale != 1.0:
        pytest.skip("host only: lock-step in slow motion at 1 kHz")
    out, summary = shared_run(flights, DRIVES, lambda drive, bus: lock_step_run(
        tmp_path_factory.mktemp(f"flight-{drive}"), bus, drive, FLIGHT, FLIGHT_S, emulator=SENSOR_OFF,
        period_s=PERIOD_S, time_scale=FLIGHT_TIME_SCALE), bus_under_test, drive_protocol)
    run = load_run(out)
    m = run.profile_samples
    gain_file = load_gain_file(summary["gain_file"])
    setup = SimSetup(get_scenario(FLIGHT).with_(duration_s=FLIGHT_S), load_params(), PERIOD_S,
                     options=gain_file.options, command=gain_file.command_quantity)
    stepped, engine = engines(setup, gain_file)
    assert not stepped.tripped and not engine.tripped and m == stepped.t.size
    sig = stepped.sig
    exact = np.max(np.abs(run.torque[:m] - stepped.torque))
    unrounded = np.max(np.abs(run.torque[:m] - engine.torque))
    t_ref = sig[SIG_T_REF] + sig[SIG_LOAD_K] * run.theta_a[:m] + sig[SIG_LOAD_C] * run.omega_a[:m]
    assert np.array_equal(run.t_ref[:m], t_ref)
    assert np.max(np.abs(stepped.t_ref - t_ref)) <= AGREEMENT_NM
    iae = summary["runs"][0]["iae_nm_s"]
    print(f"\n{drive_protocol} {FLIGHT}: max |T_bus - T_engine| through the bus's steps {exact * 1e3:.3g} "
          f"mN*m; without them {unrounded * 1e3:.3f} mN*m; IAE {iae:.6f}, engine {stepped.cost:.6f} through "
          f"the steps, {engine.cost:.6f} without N*m*s; max |T| {np.max(np.abs(run.torque[:m])):.2f} N*m")
    assert np.max(np.abs(run.torque[:m])) > FLIGHT_TORQUE_NM
    assert exact <= AGREEMENT_NM
    assert iae == pytest.approx(stepped.cost, rel=1e-6, abs=1e-9)
    assert unrounded <= UNROUNDED_NM
    assert summary["runs"][0]["profile"] == FLIGHT
