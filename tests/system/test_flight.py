"""Flight loads (issue 21, item 2): a flight is a scenario every command takes — `elsd
experiment flight`, `elsd tune --scenario`, campaigns, the daemon's start — by name
(`flight:NAME|FILE`, live loading from the measured position; `flight-command:...`, from the
position command), with one clear line for a flight file with a mistake."""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from elsd import daemon_cli
from elsd.cli import main
from elsd.flight.profile import LEAD_IN_S, load_flight, resolve_flight, shipped_flights
from elsd.gains import load_gain_file
from elsd.scenario import (
    FLIGHT_COMMAND_PREFIX, FLIGHT_PREFIX, SIG_LOAD_K, SIG_OMEGA_REF, SIG_T_REF, SIG_THETA_REF, get_scenario,
)
from elsd.schema import ConfigError
from elsd.sim.engine import SimSetup, simulate_fast
from plant_emulator.params import load_params
from tests.support.timing import lost_periods

P = load_params()
SHIPPED = ("climb-cruise-descent", "pull-up")


def test_the_shipped_flights_are_scenarios_of_both_loading_modes():
    assert set(SHIPPED) <= set(shipped_flights())
    for name in SHIPPED:
        live, command = get_scenario(FLIGHT_PREFIX + name), get_scenario(FLIGHT_COMMAND_PREFIX + name)
        assert live.name == FLIGHT_PREFIX + name and live.live_load and not command.live_load
        assert live.limits and live.loading_enabled and "flight" in live.tags
        assert live.duration_s == command.duration_s > 5.0
        sig_live, sig_cmd = live.signals(1e-3, P), command.signals(1e-3, P)
        # live: the stiffness row carries the elevator's c1 (restoring: < 0; 0 at t = 0, faded in
        # over the lead-in), command: zero
        k = sig_live[SIG_LOAD_K]
        assert k[0] == 0.0 and np.all(k[1:] < 0.0) and not np.any(sig_cmd[SIG_LOAD_K])
        # the run starts at rest at the actuator's zero, unloaded (the lead-in)
        assert sig_live[SIG_THETA_REF, 0] == sig_live[SIG_T_REF, 0] == sig_live[SIG_OMEGA_REF, 0] == 0.0
        assert live.duration_s == pytest.approx(LEAD_IN_S + load_flight(resolve_flight(name)).duration_s)


def test_a_flight_file_anywhere_is_a_scenario_and_a_bad_one_is_one_line(tmp_path):
    copy = tmp_path / "my-flight.yaml"
    shutil.copy(resolve_flight("pull-up"), copy)
    assert get_scenario(f"{FLIGHT_PREFIX}{copy}").duration_s == get_scenario("flight:pull-up").duration_s
    with pytest.raises(ConfigError) as err:
        get_scenario(f"{FLIGHT_PREFIX}{tmp_path / 'missing.yaml'}")
    assert "missing.yaml" in str(err.value) and "\n" not in str(err.value)
    with pytest.raises(KeyError, match="flight:NAME"):
        get_scenario("fligth:pull-up")


def test_ctl_makes_a_relative_flight_file_absolute_and_knows_the_prefixes(tmp_path, monkeypatch):
    assert daemon_cli.FLIGHT_PREFIXES == (FLIGHT_PREFIX, FLIGHT_COMMAND_PREFIX)
    (tmp_path / "f.yaml").write_text(resolve_flight("pull-up").read_text())
    monkeypatch.chdir(tmp_path)
    assert daemon_cli.flight_path_for_daemon("flight:f.yaml") == f"flight:{tmp_path / 'f.yaml'}"
    assert daemon_cli.flight_path_for_daemon("flight-command:f.yaml") == f"flight-command:{tmp_path / 'f.yaml'}"
    for unchanged in ("flight:pull-up", "rated-sine-1hz", "flight:absent.yaml"):
        assert daemon_cli.flight_path_for_daemon(unchanged) == unchanged


def test_experiment_flight_runs_the_shipped_files_over_both_flights_without_a_trip(tmp_path, capsys):
    out = tmp_path / "flight"
    assert main(["experiment", "flight", "--out", str(out)]) == 0
    results = json.loads((out / "results.json").read_text())
    assert sorted(results) == sorted(SHIPPED)
    for name in SHIPPED:
        r = results[name]
        for key in ("stsmc_gwo", "pid_gwo"):         # the shipped GWO files never trip
            assert "tripped" not in r[key], (name, key, r[key])
            # the hinge moment is followed: RMS error a few % of the largest load at most
            assert r[key]["rms_error_nm"] < 0.05 * r["live_vs_command_load"]["max_abs_load_nm"], (name, key, r[key])
        # the bench's load (measured position) is not the command's: the actuator lags its command
        assert r["live_vs_command_load"]["rms_difference_nm"] > 0.0
        assert (out / f"flight_{name}.png").stat().st_size > 20_000
        csv = np.genfromtxt(out / f"flight_{name}.csv", delimiter=",", names=True)
        assert csv.size == int(round(r["duration_s"] / 1e-3))
        for column in ("altitude_m", "tas_m_s", "alpha_deg", "delta_deg", "bench_H_delta_nm",
                       "torque_ref_stsmc_gwo_nm", "torque_stsmc_gwo_nm"):
            assert column in csv.dtype.names, column
    assert "Flight loads" in capsys.readouterr().out


def test_experiment_flight_refuses_a_bad_flight_file_before_any_output(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("t_s,altitude_m,tas_m_s,alpha_deg\n0,0,50,1\n1,0,fast,1\n")
    out = tmp_path / "out"
    assert main(["experiment", "flight", "--flight", str(bad), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "bad.csv" in err[0] and "line 3" in err[0], err
    assert not out.exists()
    assert main(["experiment", "compare", "--flight", "pull-up", "--out", str(out)]) == 2
    assert not out.exists()


def test_tune_takes_a_flight_and_the_gain_file_names_it(tmp_path):
    out = tmp_path / "pid_flight.yaml"
    assert main(["tune", "--controller", "pid", "--scenario", "flight:pull-up", "--agents", "4",
                 "--iterations", "2", "--seed", "1", "--quiet", "--out", str(out)]) == 0
    gf = load_gain_file(out)
    assert gf.scenario == "flight:pull-up" and np.isfinite(gf.cost_value)
    run = simulate_fast(SimSetup(get_scenario(gf.scenario), P), "pid", gf.gains)
    assert not run.tripped and run.cost == pytest.approx(gf.cost_value, rel=1e-9)


def test_tune_refuses_a_missing_flight_in_one_line(tmp_path):
    result = subprocess.run([sys.executable, "-m", "elsd.cli", "tune", "--controller", "pid",
                             "--scenario", f"flight:{tmp_path / 'nope.yaml'}", "--out", str(tmp_path / "g.yaml")],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 2
    assert "nope.yaml" in result.stderr.strip().splitlines()[-1], result.stderr


def test_a_campaign_runs_a_flight(tmp_path):
    spec = tmp_path / "flight.yaml"
    spec.write_text(yaml.safe_dump({
        "schema": "els-campaign/1", "controllers": [{"shipped": "stsmc_gwo"}],
        "scenarios": ["flight:pull-up", "flight-command:pull-up"], "delay_periods": [1],
        "plant": {"monte_carlo": {"samples": 2, "seed": 1,
                                  "parameters": {"K_s": {"distribution": "uniform", "low": 900.0, "high": 1100.0}}}}}))
    out = tmp_path / "out"
    assert main(["campaign", str(spec), "--out", str(out), "--quiet"]) == 0
    import pyarrow.parquet as pq

    table = pq.read_table(out / "runs.parquet").to_pydict()
    assert sorted(table["scenario"]) == ["flight-command:pull-up"] * 2 + ["flight:pull-up"] * 2
    assert not any(table["tripped"]) and all(np.isfinite(table["iae"])), table


# --- issue 21's target: a flight on both drives, in real time on the loopback bus -----------
DEMO_FLIGHT = "flight:pull-up"
TRACKING_SHARE = 0.05       # the report's RMS error against the largest load: a bench follows it


def flight_demo(out: Path, drive: str) -> dict:
    """`elsd demo --drive DRIVE --profile flight:pull-up` over the whole flight (its records),
    then `elsd report` on its folder: (the run folder, the report's result). A demo that a host stall ended on a
    timeout (exit 1; a fresh-clone CI run on 2026-12-24: 16 periods without a torque answer, the
    demo tolerates 15) is run again, up to HOST_STALL_ATTEMPTS times, then a skip with what each
    attempt met; any other failure fails."""
    from elsd.daemon.demo import python_module
    from tests.support.rig import HOST_STALL_ATTEMPTS, stall_ended

    duration = get_scenario(DEMO_FLIGHT).duration_s
    spoilt = []
    for attempt in range(HOST_STALL_ATTEMPTS):
        folder = out / f"attempt{attempt}"
        result = subprocess.run(python_module("elsd.cli", "demo", "--drive", drive, "--profile", DEMO_FLIGHT,
                                              "--duration", f"{duration:g}", "--out", str(folder)),
                                capture_output=True, text=True, timeout=300)
        if result.returncode == 0:
            break
        summary = json.loads((folder / "summary.json").read_text())
        assert result.returncode == 1 and stall_ended(summary), result.stdout[-2000:] + result.stderr[-2000:]
        spoilt.append(f"{summary['fault'].get('reason')} after {lost_periods(summary)} lost periods")
        print(f"\n{drive} attempt {attempt}: ended on a host stall ({spoilt[-1]}); again")
    else:
        pytest.skip(f"{drive}: every one of {HOST_STALL_ATTEMPTS} real-time flight demos ended on a host "
                    f"stall's timeout: {'; '.join(spoilt)}")
    report = subprocess.run(python_module("elsd.cli", "report", str(folder)), capture_output=True, text=True,
                            timeout=120)
    assert report.returncode == 0, report.stderr
    print(f"\n{drive}: {report.stdout.strip().splitlines()[0]}")
    return folder, json.loads((folder / "report.json").read_text())


@pytest.mark.slow
@pytest.mark.parametrize("drive", ("dbc", "cia402"))
def test_a_flight_runs_in_real_time_on_either_drive_with_records_and_the_report(tmp_path, drive):
    """The shipped pull-up, loaded from the measured position, played by `elsd demo` (hub,
    emulator and daemon in real time on the loopback bus) on the DBC drive and on the CiA 402
    drive: it completes, leaves its records (summary.json, can.log, telemetry.rrd), and `elsd
    report` reads them back into the tracking report, whose reference is the hinge moment the
    daemon computed on the encoder it received (elsd.commission.records) and which the measured
    torque follows within TRACKING_SHARE of the largest load."""
    out, report = flight_demo(tmp_path / drive, drive)
    summary = json.loads((out / "summary.json").read_text())
    run = summary["runs"][0]
    assert run["outcome"] == "completed" and summary["fault"] is None and run["profile"] == DEMO_FLIGHT
    for name in ("summary", "can_log", "rrd"):
        assert Path(summary["files"][name]).stat().st_size > 0, name
    assert report["kind"] == "tracking" and report["protocol"] == drive
    whole = report["whole_run"]
    assert whole["samples"] == round(get_scenario(DEMO_FLIGHT).duration_s / summary["period_s"])
    # a torque answer missing from the records is one the loop did not have in time either
    print(f"{drive}: {whole['missing_torque_samples']} torque samples missing, {lost_periods(summary)} "
          f"periods lost; IAE report {whole['iae_nm_s']:.4f}, daemon {run['iae_nm_s']:.4f} N*m*s")
    assert whole["missing_torque_samples"] <= lost_periods(summary)
    assert whole["max_abs_reference_nm"] > 20.0                 # the pull-up's load was played
    assert whole["rms_error_nm"] < TRACKING_SHARE * whole["max_abs_reference_nm"], whole
    # the report's IAE is the daemon's own (the same reference, the same samples) where the loop
    # stepped on nearly every sample: the daemon's integral leaves out the samples of the periods
    # a late clock skipped, the records' does not (1,759 periods lost on a CiA 402 demo here:
    # 1.545 against 1.412 N*m*s)
    if lost_periods(summary) <= 0.01 * whole["samples"]:
        assert whole["iae_nm_s"] == pytest.approx(run["iae_nm_s"], rel=0.02)
    for name in ("report.md", "tracking.png"):
        assert (out / name).stat().st_size > 0


@pytest.mark.slow
def test_a_first_flight_start_on_an_idle_daemon_runs_without_a_fault(tmp_path):
    """`elsd ctl start flight:...` on a running, idle daemon (the rig's period): the start reads the flight
    file and imports the atmosphere and the interpolant (ambiance, scipy: ~1 s of imports, in
    the control socket's thread, beside the loop) and the run then plays the flight; the loop is
    not starved into a fault by it."""
    import uuid

    from tests.support.buses import BusUnderTest
    from tests.support.rig import Rig

    from tests.support.rig import LOGIC_PERIOD_S

    bus = BusUnderTest({"interface": "unix", "channel": f"@elsd-flight-{uuid.uuid4().hex[:12]}"}, LOGIC_PERIOD_S)
    with Rig(tmp_path, bus) as rig:
        rig.start_daemon()
        reply = rig.ctl("start", profile=DEMO_FLIGHT, duration_s=3.0)
        assert reply["ok"], reply
        rig.wait_for(lambda: rig.state() in ("IDLE", "FAULT") and rig.ctl("status")["run"] is None,
                     60, "the end of the flight")
        status = rig.ctl("status")
        assert status["state"] == "IDLE", status
        rig.daemon.terminate()
        assert rig.wait_exit(60) == 0
        summary = rig.summary()
    assert summary["fault"] is None and summary["runs"][0]["outcome"] == "completed"
    assert summary["runs"][0]["profile"] == DEMO_FLIGHT
