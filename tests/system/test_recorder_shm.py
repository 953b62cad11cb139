"""The recorder's shared memory segment (multiprocessing.shared_memory): who removes it and when.
The daemon removes it at close; after a SIGKILLed daemon its last recorder child does; no
resource tracker process is started, and none removes the segment while the daemon still
uses it or warns about it (elsd/daemon/recorder.py, `open_segment`)."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import can
import numpy as np

from elsd.daemon.loop import ROW_FIELDS
from elsd.daemon.recorder import Recorder

TREE = Path(__file__).resolve().parents[2]
DAEMON = """
import json, sys, time
from pathlib import Path
import numpy as np
from elsd.daemon.loop import ROW_FIELDS
from elsd.daemon.recorder import Recorder
out = Path(sys.argv[1])
rec = Recorder(ROW_FIELDS, 1000, 1000, rrd=out / "t.rrd", can_log=out / "can.log",
               can_channel="vcan0", recording_id="shm", log_path=out / "recorder.log")
assert rec.wait_ready(60) == []
ring = rec.ring
for k in range(100):
    ring.push(np.full(len(ROW_FIELDS), float(k)))
print(json.dumps({"shm": str(rec.path), "children": [w.process.pid for w in rec.writers.values()]}),
      flush=True)
{end}
"""


def own_children() -> list[int]:
    pid = os.getpid()
    return [int(c) for t in os.listdir(f"/proc/{pid}/task")
            for c in Path(f"/proc/{pid}/task/{t}/children").read_text().split()]


def run_daemon(tmp_path: Path, end: str) -> subprocess.Popen:
    code = textwrap.dedent(DAEMON).replace("{end}", end)
    return subprocess.Popen([sys.executable, "-c", code, str(tmp_path)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ, PYTHONPATH=str(TREE)))


def wait_gone(pids: list[int], timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while any(Path(f"/proc/{p}").exists() for p in pids) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not any(Path(f"/proc/{p}").exists() for p in pids), "the recorder children exited"


def test_after_a_sigkilled_daemon_its_children_finish_the_files_and_remove_the_segment(tmp_path):
    daemon = run_daemon(tmp_path, "time.sleep(600)")
    started = json.loads(daemon.stdout.readline())
    shm = Path(started["shm"])
    assert shm.exists()
    daemon.send_signal(signal.SIGKILL)
    daemon.wait()
    wait_gone(started["children"])
    assert not shm.exists(), "the last child removed the segment"
    assert (tmp_path / "can.log").exists() and (tmp_path / "t.rrd").exists()
    log = (tmp_path / "recorder.log").read_text()
    for noise in ("resource_tracker", "leaked", "Exception ignored", "Traceback"):
        assert noise not in log and noise not in daemon.stderr.read()


def test_an_orderly_close_removes_the_segment_and_the_daemon_exits_without_warnings(tmp_path):
    # the loop still holds the row ring when the recorder closes (as in the daemon)
    daemon = run_daemon(tmp_path, "rec.close(); ring.push(np.zeros(len(ROW_FIELDS))); "
                                  "print(json.dumps(rec.stats()['telemetry']))")
    out, err = daemon.communicate(timeout=120)
    started, stats = (json.loads(line) for line in out.splitlines())
    assert daemon.returncode == 0, err
    assert not Path(started["shm"]).exists()
    assert stats["state"] == "closed" and stats["rows_saved"] == stats["rows_offered"] == 100
    for noise in ("resource_tracker", "leaked", "Exception ignored", "BufferError"):
        assert noise not in err and noise not in (tmp_path / "recorder.log").read_text()


def test_no_resource_tracker_runs_and_a_dead_child_leaves_the_segment_to_the_daemon(tmp_path):
    before = set(own_children())            # other tests' processes may still be about
    rec = Recorder(ROW_FIELDS, 100, 100, rrd=None, can_log=tmp_path / "can.log", can_channel="vcan0",
                   recording_id="shm", log_path=tmp_path / "recorder.log")
    try:
        assert rec.wait_ready(60) == []
        child = rec.writers["can_log"].process.pid
        assert sorted(set(own_children()) - before) == [child], "the recorder child and no resource tracker"
        rec.canlog.record(can.Message(timestamp=1.0, arbitration_id=0x20, data=b"\x01", is_rx=False))
        os.kill(child, signal.SIGKILL)
        rec.writers["can_log"].process.wait()
        assert rec.path.exists(), "a child's exit does not remove the daemon's segment"
        rec.canlog.record(can.Message(timestamp=2.0, arbitration_id=0x20, data=b"\x02", is_rx=False))
    finally:
        rec.close()
    assert not rec.path.exists()
    assert rec.stats()["can_log"]["frames_offered"] == 2


def test_the_rings_in_the_segment_are_the_ones_the_child_reads(tmp_path):
    """A row pushed by the daemon's side is what the telemetry child's ring drains: one ring,
    seen by both processes (the child's view built as recorder.telemetry_main builds it)."""
    rec = Recorder(ROW_FIELDS, 16, 16, rrd=None, can_log=tmp_path / "can.log", can_channel="vcan0",
                   recording_id="shm", log_path=tmp_path / "recorder.log")
    try:
        rec._rows.push(np.arange(len(ROW_FIELDS), dtype=float))
        code = ("import sys; from elsd.daemon import recorder as r; from elsd.daemon.loop import ROW_FIELDS; "
                "from types import SimpleNamespace as N; "
                "seg, h, rows, frames = r._attach(N(shm=sys.argv[1], channels=','.join(ROW_FIELDS), "
                "rows=int(sys.argv[2]), frames=int(sys.argv[3]))); "
                "print(rows.drain().tolist()); rows.detach(); frames.detach(); h.release(); seg.close()")
        out = subprocess.run([sys.executable, "-c", code, rec.path.name,
                              str(rec.layout.row_capacity), str(rec.layout.frame_capacity)], capture_output=True, text=True,
                             env=dict(os.environ, PYTHONPATH=str(TREE)), check=True)
        assert json.loads(out.stdout) == [list(map(float, range(len(ROW_FIELDS))))]
        assert rec._rows.consumed == 1, "the child's drain is seen by the daemon's side"
        assert "resource_tracker" not in out.stderr
    finally:
        rec.close()
