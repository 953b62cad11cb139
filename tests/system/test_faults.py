"""Process and bus faults with the daemon, the real-time plant emulator and the hub as separate
processes on the unix bus, at 250 Hz (timing is not the subject: the shared VM stalls a 1 kHz
loop): the state each fault leads to, the periods until the drive is disabled at zero command
(from the daemon's CAN log), and that the run's records hold everything up to the fault.

Bounds come from the design, not from measurements: the daemon faults once the torque has been
missing for more than supervisor.torque_timeout_periods (3) periods, then ramps the command to
zero over ramp_down_s (0.02 s = 5 periods here) and sends one SYNC with enable = 0; the
emulator's drive zeroes its output when no valid SYNC arrived for watchdog_timeout_s (0.05 s
here, 10 ms shipped). Each test prints its figures (pytest -s), docs/reliability.md lists them.

A host stall of more than 3 periods (16 ms; measured here: up to 118 ms) trips the drive's
CYCLE-gap watchdog, whatever the test does. When that ends a run before its fault is injected,
the attempt proves nothing and is run again (retried, at most 3 attempts); a stall after
the injection cannot change what the assertions check.
"""
from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest

from elsd.daemon.demo import stop_process
from elsd.daemon.loop import UNLOAD_MAX_S
from elsd.protocol import Transmitter
from plant_emulator.params import load_params
from tests.support.buses import HOST_PERIOD_S, BusUnderTest
from tests.support.rig import LOGIC_PERIOD_S, PROFILE, RAMP_S, Rig, can_log, daemon_syncs
from tests.support.timing import skip_if_the_machine_cannot_hold_real_time

TORQUE_TIMEOUT_PERIODS = 3                          # the shipped supervisor.torque_timeout_periods
RAMP_PERIODS = round(RAMP_S / LOGIC_PERIOD_S)       # 5
# FAULT at the first period whose torque is older than the timeout (+1), and the SYNC of the
# fault's own period may already be out (+1).
DETECT_PERIODS_MAX = TORQUE_TIMEOUT_PERIODS + 2
# the ramp's periods, then the disabling SYNC (+1)
ZERO_PERIODS_MAX = RAMP_PERIODS + 1
FLOOD_ID = 0x005                # not in els.dbc; on a real bus it would win arbitration over ACT_CMD
RECORDER_EXIT_S = 30.0
U_D_MAX = load_params().command_limit()      # the motor's current limit, 17.5 V


@pytest.fixture
def bus():
    """The loopback unix bus, a private hub per test (these faults are processes on the host)."""
    return BusUnderTest({"interface": "unix", "channel": f"@elsd-fault-{uuid.uuid4().hex[:12]}"},
                        HOST_PERIOD_S)


# --- the run's records ----------------------------------------------------------------------

def rrd_verified(path: Path) -> bool:
    result = subprocess.run(["rerun", "rrd", "verify", str(path)], capture_output=True, text=True, timeout=60)
    return result.returncode == 0


def fault_transition(summary: dict) -> dict:
    return next(t for t in summary["transitions"] if t["to"] == "FAULT")


def periods_to_zero(syncs: list[dict], fault_cycle: int) -> int:
    """Periods from the fault's cycle to the SYNC that disables the drive at U_d = 0."""
    disable = next(s for s in syncs if s["CYCLE"] > fault_cycle and s["DRIVE_ENABLE"] == 0)
    assert disable["U_D"] == 0.0
    return disable["CYCLE"] - fault_cycle


def assert_safe_stop_recorded(rig: Rig, summary: dict, kind: str) -> dict:
    """Daemon-side checks shared by the faults the daemon itself detects; the figures."""
    assert summary["final"] and summary["state"] == "FAULT" and summary["fault"]["kind"] == kind
    fault = fault_transition(summary)
    log = can_log(Path(summary["files"]["can_log"]))
    syncs = daemon_syncs(log)
    zero = periods_to_zero(syncs, fault["cycle"])
    assert zero <= ZERO_PERIODS_MAX, (zero, fault)
    after = [s for s in syncs if s["CYCLE"] > fault["cycle"]]
    magnitudes = [abs(s["U_D"]) for s in after]
    assert magnitudes == sorted(magnitudes, reverse=True), "the ramp only decreases |U_d|"
    assert syncs[-1]["DRIVE_ENABLE"] == 0 and syncs[-1]["U_D"] == 0.0, "the log ends with the disable"
    sent = summary["frames"]["sent"]
    assert len(syncs) == sent["SYNC"], "every SYNC the daemon sent is in its CAN log"
    sniffed = [r.signals["CYCLE"] for r in rig.sniffer.records("SYNC")]
    assert set(sniffed) <= {s["CYCLE"] for s in syncs}, "the log holds every SYNC seen on the bus"
    assert summary["recordings"]["can_log"]["frames_dropped"] == 0
    assert summary["recordings"]["telemetry"]["samples_dropped"] == 0
    assert rrd_verified(Path(summary["files"]["rrd"]))
    return {"fault": kind, "reason": fault["reason"], "fault_cycle": fault["cycle"],
            "periods_to_zero": zero, "syncs_after_fault": len(after)}


def report(name: str, figures: dict) -> None:
    print(f"\nFAULT {name}: {json.dumps(figures, sort_keys=True)}")


class StalledBeforeTheFault(Exception):
    """The host stalled the loop for more than 3 periods before the fault was injected: the
    drive's CYCLE-gap watchdog ended the run first, so this attempt says nothing about the fault."""


def running_cycle(rig: Rig) -> int:
    """The daemon's cycle just before a fault is injected; StalledBeforeTheFault if it no
    longer runs."""
    status = rig.ctl("status")
    if status.get("state") != "RUNNING":
        raise StalledBeforeTheFault(status)
    return status["cycle"]


def check_not_preempted(summary: dict, injected_cycle: int) -> None:
    fault = fault_transition(summary)
    if fault["cycle"] < injected_cycle:
        raise StalledBeforeTheFault(fault)


def frozen_until_the_daemon_faults(rig: Rig, process) -> dict:
    """Stop `process` (SIGSTOP) mid-run; the daemon must exit 1 while it is stopped; the process
    resumed (SIGCONT), the daemon's summary (StalledBeforeTheFault if the run ended before)."""
    cycle = running_cycle(rig)
    process.send_signal(signal.SIGSTOP)
    try:
        assert rig.wait_exit(20) == 1
    finally:
        process.send_signal(signal.SIGCONT)
    summary = rig.summary()
    check_not_preempted(summary, cycle)
    return summary


ATTEMPTS = 3


def retried(scenario):
    """The test that runs `scenario(folder, bus)` in a fresh folder; again (in a fresh folder,
    on a fresh bus) if a host stall ended the run before the fault was injected; when every
    attempt stalled, a skip with the figures if the machine cannot hold real time."""
    def test(tmp_path: Path, bus) -> None:
        spoilt = []
        for attempt in range(ATTEMPTS):
            folder = tmp_path / f"attempt{attempt}"
            folder.mkdir()
            try:
                scenario(folder, BusUnderTest({**bus.config, "channel": f"{bus.config['channel']}-{attempt}"},
                                              bus.period_s))
                return
            except StalledBeforeTheFault as exc:
                spoilt.append(f"the loop stalled before the fault ({exc})")
                print(f"\nattempt {attempt}: {spoilt[-1]}; again")
        skip_if_the_machine_cannot_hold_real_time(LOGIC_PERIOD_S * bus.time_scale, spoilt)
        pytest.fail(f"the host stalled the loop before the fault in all {ATTEMPTS} attempts")
    test.__name__, test.__qualname__, test.__doc__ = scenario.__name__, scenario.__qualname__, scenario.__doc__
    return test


# --- the plant emulator fails ----------------------------------------------------------------

@retried
def test_emulator_killed_faults_the_daemon_on_the_torque_timeout_and_zeroes_the_command(tmp_path, bus):
    with Rig(tmp_path, bus) as rig:
        rig.start_running()
        cycle = running_cycle(rig)
        rig.bench.emulator.send_signal(signal.SIGKILL)
        rig.bench.emulator.wait()
        assert rig.wait_exit(20) == 1
        summary = rig.summary()
        check_not_preempted(summary, cycle)
        figures = assert_safe_stop_recorded(rig, summary, "TORQUE_TIMEOUT")
    missing = int(fault_transition(summary)["reason"].split("periods_without_torque = ")[1].split(",")[0])
    assert missing <= DETECT_PERIODS_MAX
    report("emulator SIGKILL", figures | {"periods_without_torque": missing})


@retried
def test_emulator_frozen_then_resumed_faults_the_daemon_and_leaves_the_drive_off(tmp_path, bus):
    with Rig(tmp_path, bus) as rig:
        rig.start_running()
        emulator = rig.bench.emulator
        summary = frozen_until_the_daemon_faults(rig, emulator)
        figures = assert_safe_stop_recorded(rig, summary, "TORQUE_TIMEOUT")
        # resumed, the emulator works off what it missed (hub-stamped, so in bus time the
        # ramp and the disable arrived on time) and still answers a SYNC
        time.sleep(0.5)
        tx = Transmitter()
        rig.send(tx.encode("SYNC", {"CYCLE": 40000, "DRIVE_MODE": 0, "DRIVE_ENABLE": 0, "U_D": 0.0}))
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and not any(
                r.counter == 40000 % 16 and r.timestamp > time.time() - 2 for r in rig.sniffer.records("DRIVE_STATUS")[-1:]):
            time.sleep(0.05)
        status = rig.sniffer.records("DRIVE_STATUS")[-1].signals
        stop_process(emulator)
        emu = json.loads(rig.bench.emulator_summary.read_text())
    assert status["STATE"] != 1, "the drive is not enabled after the resume"
    assert emu["drive"]["final_state"] in ("DISABLED", "FAULT")
    report("emulator SIGSTOP/SIGCONT", figures | {"emulator_after_resume": emu["drive"]["final_state"],
                                                  "emulator_trips": emu["drive"]["trips"]})


# --- the daemon fails ------------------------------------------------------------------------

def recorder_pid(daemon_pid: int) -> int | None:
    try:
        children = Path(f"/proc/{daemon_pid}/task/{daemon_pid}/children").read_text().split()
    except OSError:
        return None
    return int(children[0]) if children else None


def wait_gone(pid: int | None, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while pid is not None and Path(f"/proc/{pid}").exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert pid is None or not Path(f"/proc/{pid}").exists(), "the recorder child finished"


@retried
def test_daemon_killed_the_emulators_watchdog_zeroes_the_drive_and_the_recordings_survive(tmp_path, bus):
    with Rig(tmp_path, bus) as rig:
        rig.start_running()
        recorder = recorder_pid(rig.daemon.pid)
        running_cycle(rig)
        rig.daemon.send_signal(signal.SIGKILL)
        rig.daemon.wait()
        killed_at = time.time()
        time.sleep(4 * rig.emulator_fields["drive"]["watchdog_timeout_s"])
        rig.send(Transmitter().encode("SYNC", {"CYCLE": 0, "DRIVE_MODE": 0, "DRIVE_ENABLE": 0, "U_D": 0.0}))
        deadline = time.monotonic() + 5.0
        status = None
        while status is None and time.monotonic() < deadline:
            for r in rig.sniffer.records("DRIVE_STATUS")[-1:]:
                if r.counter == 0 and r.timestamp > killed_at:
                    status = r.signals
            time.sleep(0.02)
        wait_gone(recorder, RECORDER_EXIT_S)
        stop_process(rig.bench.emulator)
        emu = json.loads(rig.bench.emulator_summary.read_text())
        sniffed = [r.signals["CYCLE"] for r in rig.sniffer.records("SYNC") if r.timestamp < killed_at]
        out = rig.out
    assert status is not None and status["STATE"] == 2 and status["FAULT_WATCHDOG"] == 1
    assert emu["drive"]["trips"]["fault_watchdog"] == 1 and emu["drive"]["final_state"] == "FAULT"
    # The recorder child saw its stdin close, drained both rings and finalized the files.
    syncs = daemon_syncs(can_log(out / "can.log"))
    assert [s["CYCLE"] for s in syncs] == sniffed, "the CAN log holds every SYNC up to the kill"
    assert syncs[-1]["DRIVE_ENABLE"] == 1, "killed while driving: the log's last SYNC still enables"
    assert rrd_verified(out / "telemetry.rrd")
    assert "-> RUNNING" in (out / "elsd.log").read_text()
    report("daemon SIGKILL", {"state": "drive FAULT (FAULT_WATCHDOG)", "zero_after_s":
                              rig.emulator_fields["drive"]["watchdog_timeout_s"],
                              "syncs_in_can_log": len(syncs), "summary_json": (out / "summary.json").exists()})


def test_a_daemon_killed_mid_run_leaves_a_summary_of_the_run_so_far(tmp_path, bus):
    with Rig(tmp_path, bus) as rig:
        rig.start_running()
        time.sleep(0.5)
        rig.daemon.send_signal(signal.SIGKILL)
        rig.daemon.wait()
        out = rig.out
    summary = json.loads((out / "summary.json").read_text())
    assert summary["runs"] and summary["runs"][0]["samples"] > 0


# --- the bus fails ---------------------------------------------------------------------------

@retried
def test_bus_silent_hub_frozen_both_sides_stop_the_drive(tmp_path, bus):
    with Rig(tmp_path, bus) as rig:
        rig.start_running()
        summary = frozen_until_the_daemon_faults(rig, rig.bench.hub)
        time.sleep(0.3)
        stop_process(rig.bench.emulator)
        emu = json.loads(rig.bench.emulator_summary.read_text())
        # the sniffer saw nothing while the hub was stopped: compare with the log, not it
        fault = fault_transition(summary)
        syncs = daemon_syncs(can_log(Path(summary["files"]["can_log"])))
        zero = periods_to_zero(syncs, fault["cycle"])
    assert summary["state"] == "FAULT" and summary["fault"]["kind"] == "TORQUE_TIMEOUT"
    assert zero <= ZERO_PERIODS_MAX
    assert syncs[-1]["DRIVE_ENABLE"] == 0 and len(syncs) == summary["frames"]["sent"]["SYNC"]
    assert rrd_verified(Path(summary["files"]["rrd"]))
    # The drive heard nothing for longer than its watchdog, so it zeroed its output by itself,
    # whatever the late frames said afterwards.
    assert emu["drive"]["trips"]["fault_watchdog"] == 1 and emu["drive"]["final_state"] == "FAULT"
    report("hub SIGSTOP (bus silent)", {"fault": "TORQUE_TIMEOUT", "reason": fault["reason"],
                                        "periods_to_zero_daemon": zero, "emulator": "FAULT_WATCHDOG",
                                        "emulator_zero_after_s": rig.emulator_fields["drive"]["watchdog_timeout_s"]})


@retried
def test_bus_gone_hub_killed_faults_the_daemon_and_the_emulator_exits(tmp_path, bus):
    with Rig(tmp_path, bus) as rig:
        rig.start_running()
        rig.sniffer.close()                 # a client of the hub too: it would die with it
        rig.sniffer = None
        cycle = running_cycle(rig)
        rig.bench.hub.send_signal(signal.SIGKILL)
        rig.bench.hub.wait()
        assert rig.wait_exit(20) == 1
        emulator_status = rig.bench.emulator.wait(20)
        summary = rig.summary()
        check_not_preempted(summary, cycle)
    assert summary["final"] and summary["state"] == "FAULT"
    fault = fault_transition(summary)
    assert summary["fault"]["kind"] in ("BUS_ERROR", "TORQUE_TIMEOUT"), summary["fault"]
    syncs = daemon_syncs(can_log(Path(summary["files"]["can_log"])))
    assert rrd_verified(Path(summary["files"]["rrd"]))
    assert emulator_status == 1, "the emulator reports the lost bus and exits 1"
    report("hub SIGKILL (bus gone)", {"fault": summary["fault"]["kind"], "reason": fault["reason"],
                                      "send_failures": summary["frames"]["send_failures"],
                                      "syncs_logged_after_fault": sum(s["CYCLE"] > fault["cycle"] for s in syncs),
                                      "emulator_exit": emulator_status})


FLOODER = """
import sys, time, can
from elsd.bus import open_bus
bus = open_bus({"interface": "unix", "channel": sys.argv[1]})
msg = can.Message(arbitration_id=int(sys.argv[2]), is_extended_id=False, data=bytes(8))
end, n = time.monotonic() + float(sys.argv[3]), 0
while time.monotonic() < end:
    try:
        bus.send(msg)
        n += 1
    except can.CanError:
        pass
bus.shutdown()
print(n)
"""


def test_bus_flooded_on_a_foreign_id_every_flood_frame_is_counted_and_the_command_stays_safe(tmp_path, bus):
    flood_s = 1.0
    with Rig(tmp_path, bus) as rig:
        rig.start_running(duration_s=4.0)
        result = subprocess.run([sys.executable, "-c", FLOODER, bus.config["channel"], str(FLOOD_ID),
                                 str(flood_s)], capture_output=True, text=True, timeout=60)
        flooded = int(result.stdout.strip())
        status = rig.wait_exit(30)
        summary = rig.summary()
        stop_process(rig.bench.emulator)
        emu = json.loads(rig.bench.emulator_summary.read_text())
    hub_log = (tmp_path / "bench" / "hub.log").read_text()
    frames = summary["frames"]
    log = can_log(Path(summary["files"]["can_log"]))
    unknown_in_log = sum(1 for d, r in log if d != "T" and r is None)
    # every frame the daemon took is in its log; the flood frames among them are unknown_id
    assert frames["dropped"]["unknown_id"] == unknown_in_log
    assert sum(v for k, v in frames["dropped"].items() if k != "unknown_id") == 0
    if "dropped" not in hub_log or "dropped 0," in hub_log:
        assert frames["dropped"]["unknown_id"] == flooded, "no frame lost on the way: each counted"
    for s in daemon_syncs(log):
        assert math.isfinite(s["U_D"]) and abs(s["U_D"]) <= U_D_MAX
    run = summary["runs"][0]
    if status == 0:
        assert run["outcome"] == "completed"
        zero = None
    else:
        # the flood delays the answers (TORQUE_TIMEOUT, the daemon's watch) or, queued ahead of
        # the daemon's SYNCs in the emulator's 512-frame hub queue, the SYNCs (the drive's own
        # watchdog: DRIVE_FAULT FAULT_WATCHDOG); either way the loop ends on a timeout
        fault = summary["fault"]
        assert fault["kind"] == "TORQUE_TIMEOUT" or (
            fault["kind"] == "DRIVE_FAULT" and "FAULT_WATCHDOG" in fault["reason"]), fault
        zero = periods_to_zero(daemon_syncs(log), fault_transition(summary)["cycle"])
        assert zero <= ZERO_PERIODS_MAX
    report("bus flood", {"flood_frames": flooded, "flood_rate_per_s": round(flooded / flood_s),
                         "outcome": run["outcome"], "fault": summary["fault"], "periods_to_zero": zero,
                         "daemon_unknown_id": frames["dropped"]["unknown_id"],
                         "emulator_unknown_id": emu["frames"]["dropped_by_kind"]["unknown_id"],
                         "answers_missing": run["loop"]["answers_missing"],
                         "hub_drops": [line for line in hub_log.splitlines() if "dropped" in line]})


# --- re-arming after a stop mid-profile --------------------------------------------------------

# ARMED used to step the actuator's reference to the profile's start with the loading drive
# disabled: the motor's friction held the shaft twist and the new run faulted on OVERTORQUE.
def test_a_start_after_a_stop_at_the_crest_of_the_profile_runs_without_overtorque(tmp_path, bus):
    with Rig(tmp_path, bus) as rig:
        rig.start_daemon()
        assert rig.ctl("start", profile=PROFILE, duration_s=30)["ok"]
        rig.wait_state("RUNNING")

        def at_crest():
            fb = rig.sniffer.records("ACT_FB")[-1:]
            return bool(fb) and fb[0].signals["THETA_A"] > 0.45
        rig.wait_for(at_crest, 5.0, "the actuator at the crest of the sine")
        assert rig.ctl("stop")["ok"]
        rig.wait_state("IDLE")
        assert rig.ctl("start", profile=PROFILE, duration_s=30)["ok"]
        rig.wait_state("RUNNING", 10.0)          # the actuator first moves back at 0.25 rad/s
        time.sleep(1.0)
        status = rig.ctl("status")
    assert status["state"] == "RUNNING", status


# --- the torque after an over-torque or an overspeed fault ------------------------------------
#
# The response to a fault detected on the sample of SYNC(k) rides on SYNC(k + 1): the samples at
# SYNC(k + 1) and SYNC(k + 2) still carry the motion the commands sent before the fault gave the
# shaft (IN_FLIGHT). They may rise past the torque at detection by what its rate before the
# fault carries over those two periods, and 10 % for a change of that rate in between (the
# emulator's drive trips on its own between two samples); every later sample stays at or below it.

PROBE_S = 0.6          # > one period of the motor-on-shaft ring (2.43 Hz: 0.41 s), drive disabled
IN_FLIGHT = 2


def params_file(path: Path, **values) -> Path:
    """The shipped els-params/1 file with `values` (name: value) changed."""
    import yaml
    from plant_emulator.params import DEFAULT_PATH
    doc = yaml.safe_load(DEFAULT_PATH.read_text())
    for group in doc.values():
        if isinstance(group, dict):
            for name in values.keys() & group.keys():
                group[name]["value"] = values[name]
    path.write_text(yaml.safe_dump(doc))
    return path


def daemon_response_over(rig: Rig, timeout_s: float = 5.0) -> int:
    """The cycle of the daemon's last SYNC once its response to the fault is over: that SYNC
    disables the drive and no SYNC follows it for 10 periods. A probe SYNC sent before would
    cut into the response (it ends an UNLOAD's torque loop, and its jump in CYCLE trips the
    drive's gap watchdog), so the probe waits for this."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        syncs = rig.sniffer.records("SYNC")
        if syncs and syncs[-1].signals["DRIVE_ENABLE"] == 0:
            quiet_since = len(syncs)
            time.sleep(10 * rig.period_s)
            if len(rig.sniffer.records("SYNC")) == quiet_since:
                return syncs[-1].signals["CYCLE"]
        else:
            time.sleep(rig.period_s)
    raise AssertionError(f"the daemon's SYNCs did not end with a disable in {timeout_s:g} s")


def torque_around_the_fault(rig: Rig, probe_s: float, kind: str) -> tuple[list[float], list[float], dict]:
    """|T| on the bus up to the sample the daemon faulted on, and every |T| after it: the
    daemon's own SYNCs up to the disable, then probe SYNCs (DRIVE_ENABLE = 0) from this process
    for probe_s, so the torque sensor keeps answering while the shaft settles.
    StalledBeforeTheFault if a host stall (the drive's CYCLE-gap watchdog) faulted the run first."""
    tx = Transmitter()
    cycle = daemon_response_over(rig) + 1
    deadline = time.monotonic() + probe_s
    while time.monotonic() < deadline:
        rig.send(tx.encode("SYNC", {"CYCLE": cycle, "DRIVE_MODE": 0, "DRIVE_ENABLE": 0, "U_D": 0.0}))
        cycle += 1
        time.sleep(rig.period_s)
    time.sleep(0.1)
    stop_process(rig.daemon)
    summary = rig.summary()
    if "FAULT_WATCHDOG" in summary["fault"]["reason"]:
        raise StalledBeforeTheFault(summary["fault"])
    assert summary["fault"]["kind"] == kind, summary["fault"]
    fault_cycle = fault_transition(summary)["cycle"]
    # bus order: the torque the daemon decided on is the last one before SYNC(fault_cycle + 1)
    before, after, seen = [], [], False
    for r in rig.sniffer.records():
        if r.name == "SYNC" and r.signals["CYCLE"] == fault_cycle + 1:
            seen = True
        elif r.name == "TORQUE":
            (after if seen else before).append(abs(r.signals["T_S"]))
    assert seen and len(before) >= 2 and len(after) > 20, (seen, len(before), len(after))
    return before, after, summary


def assert_bounded_by_the_torque_at_detection(name: str, before: list[float], after: list[float]) -> None:
    at_detection, rate = before[-1], max(0.0, before[-1] - before[-2])
    report(name, {"at_detection_nm": at_detection, "rise_per_period_nm": rate,
                  "in_flight_nm": after[:IN_FLIGHT], "max_after_in_flight_nm": max(after[IN_FLIGHT:]),
                  "samples_after": len(after)})
    assert max(after[:IN_FLIGHT]) <= 1.1 * at_detection + IN_FLIGHT * rate, (at_detection, rate, after[:IN_FLIGHT])
    assert max(after[IN_FLIGHT:]) <= at_detection, (at_detection, after)


@retried
def test_after_an_overtorque_fault_the_torque_never_exceeds_its_value_at_detection(tmp_path, bus):
    # the daemon's torque limit at 60 N.m (T_rated 40 N.m x 1.5), the rated sine asks for 100
    daemon_params = params_file(tmp_path / "daemon_params.yaml", T_rated=40.0)
    with Rig(tmp_path, bus) as rig:
        rig.start_daemon("--autostart", "--profile", PROFILE, "--duration", "30",
                         config={"plant_params": str(daemon_params),
                                 # the shipped gains, tuned on the emulator's plant
                                 "controller": {**rig.daemon_fields.get("controller", {}),
                                                "allow_other_plant": True}})
        rig.wait_state("FAULT", 15.0)
        latched = rig.ctl("status")     # what `elsd ctl status` tells the operator, the values included
        before, after, summary = torque_around_the_fault(rig, PROBE_S, "OVERTORQUE")
    assert latched["fault_reason"] == summary["fault"]["reason"] and "limit_nm = 60" in latched["fault_reason"]
    assert fault_transition(summary)["from"] == "RUNNING" and before[-1] > 60.0
    assert_bounded_by_the_torque_at_detection("over-torque, |T| after", before, after)


@retried
def test_after_an_overspeed_fault_the_torque_never_exceeds_its_value_at_detection(tmp_path, bus):
    # the emulator's drive trips at 1.2 x 50 = 60 rad/s; the rated sine needs ~110 at the motor
    emulator_params = params_file(tmp_path / "emulator_params.yaml", speed_max=50.0)
    with Rig(tmp_path, bus, emulator={"plant": {"params": str(emulator_params)}}) as rig:
        rig.start_daemon("--autostart", "--profile", PROFILE, "--duration", "30")
        rig.wait_state("FAULT", 15.0)
        before, after, summary = torque_around_the_fault(rig, PROBE_S, "DRIVE_FAULT")
        stop_process(rig.bench.emulator)
        emu = json.loads(rig.bench.emulator_summary.read_text())
    assert "FAULT_OVERSPEED" in summary["fault"]["reason"], summary["fault"]
    assert emu["drive"]["trips"]["fault_overspeed"] == 1
    assert_bounded_by_the_torque_at_detection("overspeed, |T| after", before, after)


# --- the loading motor beyond its continuous rating (issue 19) --------------------------------

@retried
def test_a_motor_beyond_its_continuous_rating_faults_the_daemon_on_its_i2t(tmp_path, bus):
    """The daemon's I2t monitor of the motor torque it commands (K_d U_d): with a motor rated
    5 N.m of a 0.5 s thermal time constant (the daemon's parameter file: ratings outside the
    digest, so the shipped gains run unchanged) the rated 1 Hz sine (about 12 N.m RMS of motor
    torque) faults MOTOR_OVERLOAD; the torque comes off under control, the drive ends disabled at
    U_d = 0, the reason with its figures in the summary."""
    daemon_params = params_file(tmp_path / "daemon_params.yaml", T_m_nominal=5.0, thermal_tau_s=0.5)
    with Rig(tmp_path, bus) as rig:
        rig.start_daemon("--autostart", "--profile", PROFILE, "--duration", "30",
                         config={"plant_params": str(daemon_params)})
        rig.wait_state("FAULT", 15.0)
        before, after, summary = torque_around_the_fault(rig, PROBE_S, "MOTOR_OVERLOAD")
    fault = fault_transition(summary)
    assert fault["from"] == "RUNNING"
    assert "beyond its continuous rating (I2t)" in summary["fault"]["reason"]
    assert "motor_torque_rms_nm" in summary["fault"]["reason"] and "limit_nm = 5" in summary["fault"]["reason"]
    assert summary["drive"]["motor_torque_rms_limit_nm"] == 5.0 and summary["drive"]["thermal_tau_s"] == 0.5
    syncs = daemon_syncs(can_log(Path(summary["files"]["can_log"])))
    assert syncs[-1]["DRIVE_ENABLE"] == 0 and syncs[-1]["U_D"] == 0.0, "the log ends with the disable"
    # the I2t state of the commands the SYNCs carried passes (5 N.m / K_d)^2 at the fault's cycle
    a = -math.expm1(-LOGIC_PERIOD_S / 0.5)
    s, first = 0.0, None
    for sync in syncs:
        s += a * ((sync["U_D"] if sync["DRIVE_ENABLE"] else 0.0) ** 2 - s)
        if first is None and s > (5.0 / load_params().K_d) ** 2:
            first = sync["CYCLE"]
    assert first is not None and abs(first - fault["cycle"]) <= 1, (first, fault["cycle"])
    # unloaded under control (Response.UNLOAD): the drive enabled while the controller brings the
    # torque to zero, then one disabling SYNC at U_d = 0, within UNLOAD_MAX_S
    response = [s for s in syncs if s["CYCLE"] > fault["cycle"]]
    assert all(s["DRIVE_ENABLE"] == 1 for s in response[:-1]) and response[-1]["U_D"] == 0.0
    assert len(response) <= round(UNLOAD_MAX_S / LOGIC_PERIOD_S) + 2, len(response)
    report("MOTOR_OVERLOAD", {"fault_cycle": fault["cycle"], "i2t_from_the_can_log": first,
                              "periods_to_disable": len(response), "at_detection_nm": before[-1],
                              "max_after_nm": max(after), "last_nm": after[-1],
                              "reason": summary["fault"]["reason"]})
