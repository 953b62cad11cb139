"""The recorder process: rows and frames handed over through shared memory end up in the .rrd
and the candump log; a full ring drops and counts, never blocks."""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import time
from pathlib import Path

import can
import numpy as np

from elsd.daemon.loop import ROW_FIELDS
from elsd.daemon.recorder import Recorder


def make(tmp_path, rows=1000, frames=1000, rrd=True, can_log=True):
    return Recorder(ROW_FIELDS, rows, frames, rrd=tmp_path / "t.rrd" if rrd else None,
                    can_log=tmp_path / "can.log" if can_log else None, can_channel="vcan0",
                    recording_id="test", log_path=tmp_path / "recorder.log")


def row(cycle):
    r = np.zeros(len(ROW_FIELDS))
    r[ROW_FIELDS.index("cycle")] = cycle
    r[ROW_FIELDS.index("t_s")] = cycle * 1e-3
    return r


def test_rows_and_frames_reach_the_files(tmp_path):
    rec = make(tmp_path)
    for k in range(300):
        assert rec.ring.push(row(k))
    sent = can.Message(timestamp=1.5, arbitration_id=0x20, is_extended_id=False,
                       data=b"\x01\x02\x03", is_rx=False)
    got = can.Message(timestamp=1.6, arbitration_id=0x30, is_extended_id=False,
                      data=b"\x0a\x0b\x0c\x0d\x0e", is_rx=True)
    rec.canlog.record(sent)
    rec.canlog.record(got)
    rec.post_event("IDLE -> ARMED", cycle=3, t_s=0.003)
    rec.close()
    stats = rec.stats()
    assert stats["telemetry"]["samples_sent"] == 300 and stats["telemetry"]["events_sent"] == 1
    assert stats["can_log"]["frames_written"] == 2
    lines = (tmp_path / "can.log").read_text().splitlines()
    assert lines == ["(1.500000) vcan0 020#010203 T", "(1.600000) vcan0 030#0A0B0C0D0E R"]
    assert not rec.path.exists(), "the shared memory is removed"
    if shutil.which("rerun"):
        verified = subprocess.run(["rerun", "rrd", "verify", str(tmp_path / "t.rrd")],
                                  capture_output=True, text=True)
        assert verified.returncode == 0, verified.stderr


def test_a_full_ring_drops_and_counts_without_waiting(tmp_path):
    rec = make(tmp_path, rows=4, can_log=False)
    results = [rec.ring.push(row(k)) for k in range(5000)]
    rec.close()
    dropped = rec.stats()["dropped_at_daemon"]["rows"]
    assert dropped == results.count(False) and dropped > 0
    assert rec.stats()["telemetry"]["samples_sent"] == results.count(True)


def test_only_what_is_configured_is_recorded(tmp_path):
    rec = make(tmp_path, rrd=False)
    assert rec.ring is None and rec.canlog is not None
    rec.close()
    assert (tmp_path / "can.log").exists() and not (tmp_path / "t.rrd").exists()


def wait_dead(rec, timeout_s=30.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        dead = rec.check(cycle=7)
        if dead:
            return dead
        time.sleep(0.02)
    raise AssertionError("no recorder child died")


def test_a_killed_can_log_child_is_found_its_file_marked_and_the_loss_counted(tmp_path):
    rec = make(tmp_path)
    frames = [can.Message(timestamp=k, arbitration_id=0x20, data=b"\x01", is_rx=False) for k in range(500)]
    for msg in frames[:200]:
        rec.canlog.record(msg)
    deadline = time.monotonic() + 30
    while rec.stats()["can_log"]["frames_saved"] < 200 and time.monotonic() < deadline:
        time.sleep(0.02)
    os.kill(rec.writers["can_log"].process.pid, signal.SIGKILL)
    [dead] = wait_dead(rec)
    assert dead.kind == "can_log" and dead.death["reason"] == "killed by SIGKILL"
    assert dead.death["found_at_cycle"] == 7 and "found dead at cycle 7" in dead.describe()
    for msg in frames[200:]:
        rec.canlog.record(msg)                 # the loop goes on: into the ring, never waits
    for k in range(100):
        rec.ring.push(row(k))
    assert rec.close() == [], "a death is reported once"
    stats = rec.stats()
    log = stats["can_log"]
    assert not (tmp_path / "can.log").exists() and log["file"] == str(tmp_path / "can.truncated.log")
    assert log["truncated"] and (tmp_path / "can.truncated.log").read_text().count("\n") == 200
    assert (log["frames_offered"], log["frames_saved"], log["frames_lost"]) == (500, 200, 300)
    assert stats["telemetry"]["state"] == "closed" and stats["telemetry"]["rows_lost"] == 0
    assert rec.complete is False and rec.incomplete() == ["can_log"]
    assert rec.complete_files() == {"telemetry"}


def test_a_broken_rerun_costs_the_telemetry_and_not_the_can_log(tmp_path, monkeypatch):
    fake = tmp_path / "fake" / "rerun"
    fake.mkdir(parents=True)
    (fake / "__init__.py").write_text('raise ImportError("rerun broken on purpose")\n')
    tree = Path(__file__).resolve().parents[2]
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(fake.parent), str(tree)]))
    rec = make(tmp_path)
    for k in range(50):
        rec.ring.push(row(k))
    rec.canlog.record(can.Message(timestamp=1.0, arbitration_id=0x20, is_extended_id=False,
                               data=b"\x01", is_rx=False))
    [dead] = wait_dead(rec)
    assert dead.kind == "telemetry" and dead.death["reason"] == "ImportError: rerun broken on purpose"
    assert dead.truncated_file is None and not (tmp_path / "t.rrd").exists()
    assert "ImportError" in (tmp_path / "recorder.log").read_text(), "the traceback is kept"
    rec.close()
    stats = rec.stats()
    assert stats["telemetry"]["rows_lost"] == stats["telemetry"]["rows_offered"] == 50
    assert stats["can_log"]["state"] == "closed" and stats["can_log"]["frames_written"] == 1
    assert (tmp_path / "can.log").read_text() == "(1.000000) vcan0 020#01 T\n"
    assert rec.complete_files() == {"can_log"}


def test_complete_is_true_only_after_an_orderly_close_with_nothing_lost(tmp_path):
    rec = make(tmp_path)
    rec.ring.push(row(0))
    assert rec.complete is None, "still recording"
    rec.close()
    assert rec.complete is True and rec.incomplete() == []
