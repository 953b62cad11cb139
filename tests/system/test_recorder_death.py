"""A recorder child that dies during `elsd run` (a real SIGKILL of the real child, a real broken
rerun package on the child's PYTHONPATH): the loop runs on and stays safe, the death is in
elsd.log and summary.json with what was lost, counted, only complete files are listed, and the
exit status says the records are incomplete (docs/operations.md, "Exit status")."""
from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import time
import uuid
import warnings
from pathlib import Path

import pytest
import rerun as rr

from elsd.daemon.demo import python_module
from elsd.daemon.service import EXIT_OK, EXIT_RECORDS_INCOMPLETE
from elsd.telemetry import DRAIN_PERIOD_S, FILE_BATCH_S
from tests.support.buses import HOST_PERIOD_S, BusUnderTest
from tests.support.rig import (EMULATOR_WATCHDOG_S, HOST_STALL_ATTEMPTS, LOGIC_PERIOD_S, PROFILE, Rig,
                               stall_ended)
from tests.support.timing import skip_if_the_machine_cannot_hold_real_time

DURATION_S = 3.0
KILL_AFTER_S = 1.5
TREE = Path(__file__).resolve().parents[2]


def unix_bus() -> BusUnderTest:
    return BusUnderTest({"interface": "unix", "channel": f"@elsd-test-{uuid.uuid4().hex[:12]}"},
                        HOST_PERIOD_S)


def broken_rerun(tmp_path: Path) -> str:
    """A PYTHONPATH whose first entry is a `rerun` package that raises ImportError."""
    package = tmp_path / "fake" / "rerun"
    package.mkdir(parents=True)
    (package / "__init__.py").write_text('raise ImportError("rerun broken on purpose")\n')
    return os.pathsep.join([str(package.parent), str(TREE), os.environ.get("PYTHONPATH", "")])


def recorder_pid(rig: Rig, kind: str) -> int:
    rig.wait_for(lambda: (rig.out / "summary.json").exists(), 10, "the first summary")
    return rig.summary()["recordings"][kind]["pid"]


def rrd_rows(path: Path) -> int:
    """Rows of one channel in an .rrd, truncated or not (rerun warns of the missing footer)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return sum(chunk.num_rows for chunk in rr.chunk.RrdReader(path).stream()
                   if chunk.entity_path == "/loop/torque_nm")


def complete_lines(path: Path) -> int:
    return path.read_bytes().count(b"\n")


def frames_recorded(summary: dict) -> int:
    """Every frame the daemon sent or took from the bus: what it hands to the CAN log."""
    f = summary["frames"]
    return sum(f["sent"].values()) + sum(f["received"].values()) + f["dropped_total"]


def killed_mid_run(tmp_path: Path, kind: str, config: dict | None = None) -> tuple[int, dict, list, float]:
    """An autostarted run whose `kind` recorder is SIGKILLed KILL_AFTER_S into RUNNING (after
    the telemetry's first 1 s batch is in its file): the exit status, summary.json, the SYNCs a
    sniffer saw, and the kill's wall-clock time. A run that a stall of the host ended on a
    timeout is run again (tests/system/test_integration.py, closed_loop_run, says why); when
    every attempt was, a skip with the figures if the machine cannot hold real time."""
    spoilt = []
    for attempt in range(HOST_STALL_ATTEMPTS):
        folder = tmp_path / f"attempt{attempt}"
        folder.mkdir()
        with Rig(folder, unix_bus(), daemon={"supervisor": {"torque_timeout_periods": 20},
                                             **(config or {})}) as rig:
            rig.start_daemon("--autostart", "--profile", PROFILE, "--duration", str(DURATION_S))
            rig.wait_state("RUNNING")
            pid = recorder_pid(rig, kind)
            time.sleep(KILL_AFTER_S)
            killed_at = time.time()
            alive = rig.summary()["recordings"][kind]["state"] == "running"
            if alive:
                os.kill(pid, signal.SIGKILL)
            status = rig.wait_exit(DURATION_S + 60)
            summary, syncs = rig.summary(), rig.sniffer.records("SYNC")
        if not stall_ended(summary):
            assert alive, "the run ended before the kill"
            return status, summary, syncs, killed_at
        spoilt.append(f"ended on a host stall ({summary['fault']['reason']})")
        print(f"\nattempt {attempt}: the run {spoilt[-1]}, a stall of the host here; again")
    skip_if_the_machine_cannot_hold_real_time(LOGIC_PERIOD_S, spoilt)
    raise AssertionError(f"every attempt ended on a host stall: {summary['fault']}")


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["telemetry", "can_log"])
def test_a_recorder_killed_mid_run_is_reported_and_the_run_goes_on(tmp_path, kind):
    status, summary, syncs, killed_at = killed_mid_run(tmp_path, kind)
    other = {"telemetry": "can_log", "can_log": "telemetry"}[kind]
    record, kept = summary["recordings"][kind], summary["recordings"][other]
    # the loop ran on, safely: the run completed, SYNCs kept coming after the kill, the last
    # one disables the drive at zero command
    run = summary["runs"][0]
    assert status == EXIT_RECORDS_INCOMPLETE, summary["recordings"]
    assert run["outcome"] == "completed" and summary["state"] == "IDLE"
    assert run["samples"] == round(DURATION_S / LOGIC_PERIOD_S)
    after = [s for s in syncs if s.timestamp > killed_at]
    assert after[0].signals["CYCLE"] < run["end_cycle"] - 100, "the kill came mid-run"
    assert after[-1].signals["CYCLE"] >= run["end_cycle"], "SYNCs to the run's end and beyond"
    gaps = [b.signals["CYCLE"] - a.signals["CYCLE"] for a, b in zip(after, after[1:])]
    if max(gaps) > 15:      # a stall of the loop: the recorder's death, or a loaded machine
        skip_if_the_machine_cannot_hold_real_time(LOGIC_PERIOD_S, [f"the loop skipped {max(gaps) - 1} periods"])
    assert max(gaps) <= 15, "no stall of the loop after the recorder's death"
    assert after[-1].signals["DRIVE_ENABLE"] == 0 and after[-1].signals["U_D"] == 0.0
    # the death is an event, with what was lost
    assert summary["recordings"]["complete"] is False
    assert record["state"] == "died" and record["death"]["reason"] == "killed by SIGKILL"
    assert record["death"]["exit_status"] == -signal.SIGKILL
    log = (Path(summary["files"]["log"])).read_text()
    assert f"RECORDS INCOMPLETE: {'telemetry' if kind == 'telemetry' else 'CAN log'} recorder" in log
    assert "exit status 3: records incomplete" in log
    # only complete files are listed; what the dead child left is marked truncated
    file_key = {"telemetry": "rrd", "can_log": "can_log"}
    assert file_key[kind] not in summary["files"]
    assert Path(summary["files"][file_key[other]]).exists()
    truncated = Path(record["file"])
    assert record["truncated"] and truncated.exists() and ".truncated." in truncated.name
    assert not (truncated.parent / {"telemetry": "telemetry.rrd", "can_log": "can.log"}[kind]).exists()
    # counted honestly: everything offered that the file is not known to hold is lost; the
    # file holds at least what is counted as saved, at most one more write of the child
    unit = "rows" if kind == "telemetry" else "frames"
    offered, saved, lost = (record[f"{unit}_{n}"] for n in ("offered", "saved", "lost"))
    assert lost == offered - saved and lost > 0 and saved > 0
    if kind == "telemetry":
        in_file = rrd_rows(truncated)
        # one write holds what was drained since the last: FILE_BATCH_S of rows and up to one
        # drain period more (the write goes at the first drain FILE_BATCH_S after the last one;
        # seen in a fresh-clone CI run: 253 rows, 209 saved, 462 in the file)
        rows_per_batch = math.ceil((FILE_BATCH_S + DRAIN_PERIOD_S) / LOGIC_PERIOD_S)
        assert saved <= in_file <= saved + rows_per_batch, (saved, in_file)
    else:
        assert offered == frames_recorded(summary)
        in_file = complete_lines(truncated)
        assert saved <= in_file <= saved + 200, (saved, in_file)   # one 0.1 s write at 250 Hz
    # the record that lived on is complete
    assert kept["state"] == "closed" and kept[f"{'rows' if other == 'telemetry' else 'frames'}_lost"] == 0


@pytest.mark.slow
def test_optional_telemetry_lost_mid_run_exits_0_and_still_says_so(tmp_path):
    status, summary, _, _ = killed_mid_run(tmp_path, "telemetry", {"telemetry": {"optional": True}})
    assert status == EXIT_OK
    assert summary["recordings"]["complete"] is False and summary["recordings"]["telemetry_optional"]
    assert summary["recordings"]["telemetry"]["state"] == "died" and "rrd" not in summary["files"]


@pytest.mark.slow
def test_demo_with_a_broken_rerun_keeps_the_can_log_and_says_the_telemetry_is_lost(tmp_path):
    env = dict(os.environ, PYTHONPATH=broken_rerun(tmp_path))
    for attempt in range(HOST_STALL_ATTEMPTS):       # a stall of the host may end the demo's run
        out = tmp_path / f"demo{attempt}"
        result = subprocess.run(python_module("elsd.cli", "demo", "--duration", "1", "--out", str(out)),
                                capture_output=True, text=True, timeout=180, env=env)
        summary = json.loads((out / "summary.json").read_text())
        if not stall_ended(summary):
            break
    assert summary["runs"][0]["outcome"] == "completed", result.stdout[-2000:]
    assert result.returncode == EXIT_RECORDS_INCOMPLETE, result.stdout[-2000:]
    record = summary["recordings"]["telemetry"]
    assert record["state"] == "died" and "ImportError: rerun broken on purpose" in record["death"]["reason"]
    assert record["rows_saved"] == 0 and record["rows_lost"] == record["rows_offered"] > 0
    assert not (out / "telemetry.rrd").exists() and "rrd" not in summary["files"]
    # the CAN log does not depend on rerun: complete, every frame in it
    can_log = summary["recordings"]["can_log"]
    assert can_log["state"] == "closed" and can_log["frames_lost"] == 0
    assert complete_lines(Path(summary["files"]["can_log"])) == frames_recorded(summary)
    # the demo prints the truth
    assert "rrd:" not in result.stdout and "RECORDS INCOMPLETE" in result.stdout
    assert "telemetry: recorder died: ImportError: rerun broken on purpose" in result.stdout


def test_the_can_log_child_imports_nothing_of_rerun():
    """What the CAN log's recorder child imports (recorder.can_log_main) holds no rerun module."""
    code = ("import sys; from elsd.daemon import recorder; from elsd import canlog; "
            "print(sorted(m for m in sys.modules if m.split('.')[0] == 'rerun'))")
    out = subprocess.run([os.sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


@pytest.mark.slow
def test_with_both_recorders_dead_a_fault_still_zeroes_the_command_and_exit_1_wins(tmp_path):
    """The supervisor does not depend on the recorders: with both killed, killing the emulator
    still faults the daemon (no valid TORQUE) and ramps the command to zero; the exit status is
    the fault's, and the records say what they lost."""
    # a stall of the host before the emulator's kill must not end the run: the tolerances of
    # closed_loop_run (tests/system/test_integration.py)
    with Rig(tmp_path, unix_bus(),
             emulator={"drive": {"watchdog_timeout_s": EMULATOR_WATCHDOG_S, "max_cycle_gap": 15}},
             daemon={"supervisor": {"torque_timeout_periods": 20}}) as rig:
        rig.start_daemon("--autostart", "--profile", PROFILE, "--duration", "30")
        rig.wait_state("RUNNING")
        pids = [recorder_pid(rig, kind) for kind in ("telemetry", "can_log")]
        for pid in pids:
            os.kill(pid, signal.SIGKILL)
        rig.wait_for(lambda: all(rig.summary()["recordings"][k]["state"] == "died"
                                 for k in ("telemetry", "can_log")), 5, "both deaths found")
        time.sleep(0.3)
        rig.bench.emulator.kill()
        rig.bench.emulator.wait()
        status = rig.wait_exit(20)
        summary, syncs = rig.summary(), rig.sniffer.records("SYNC")
    assert status == 1 and summary["fault"]["kind"] == "TORQUE_TIMEOUT"
    assert summary["recordings"]["complete"] is False
    assert "rrd" not in summary["files"] and "can_log" not in summary["files"]
    fault = next(t for t in summary["transitions"] if t["to"] == "FAULT")
    ramp = [s for s in syncs if s.signals["CYCLE"] > fault["cycle"]]
    magnitudes = [abs(s.signals["U_D"]) for s in ramp]
    assert magnitudes == sorted(magnitudes, reverse=True), "the command only decreases"
    assert ramp[-1].signals["U_D"] == 0.0 and ramp[-1].signals["DRIVE_ENABLE"] == 0
