"""The docs stand on their own (issue 9, §6): they cite no file outside the repository, and the
recipes of docs/operations.md for a run's records work as written."""
from __future__ import annotations

import re
from pathlib import Path

from elsd import telemetry
from elsd.daemon.loop import ROW_FIELDS
from elsd.telemetry import SampleRing, Telemetry
from tests.support.telemetry import TORQUE, loop_row, push_run

ROOT = Path(__file__).resolve().parents[2]
OPERATIONS = ROOT / "docs" / "operations.md"


def project_files():
    """The repository's text: its top-level files and its source, test, doc and deploy folders
    (not a virtual environment or run folders a user keeps in the checkout)."""
    yield from (p for p in ROOT.iterdir() if p.is_file())
    for folder in ("elsd", "plant_emulator", "tests", "docs", "deploy", ".ci"):
        yield from (p for p in (ROOT / folder).rglob("*")
                    if p.is_file() and p.suffix in (".md", ".py", ".sh", ".yaml", ".txt", ""))


def test_no_file_cites_the_workspace_machine_notes():
    citing = [str(p.relative_to(ROOT)) for p in project_files()
              if p != Path(__file__).resolve() and "ENVIRONMENT.md" in p.read_text(errors="replace")]
    assert citing == [], "the machine facts belong in docs/performance.md"


def test_operations_shows_how_to_replay_and_convert_a_can_log():
    text = OPERATIONS.read_text()
    assert "canplayer -I can.log vcan0=unix0" in text
    assert "log2asc -I can.log unix0" in text


def test_the_rrd_reader_of_operations_reads_a_real_recording(tmp_path):
    """The Python block of docs/operations.md, run as written on a recording the daemon's
    Telemetry wrote: it returns every torque sample in cycle order."""
    blocks = re.findall(r"```python\n(.*?)```", OPERATIONS.read_text(), re.S)
    (code,) = [b for b in blocks if "RrdReader" in b]
    ring = SampleRing(ROW_FIELDS, 512)
    with Telemetry(ring, tmp_path / "telemetry.rrd", recording_id="docs",
                   file_batch_s=telemetry.DRAIN_PERIOD_S):
        push_run(ring, 600, burst=50)
    namespace: dict = {}
    exec(compile(code.replace('"telemetry.rrd"', repr(str(tmp_path / "telemetry.rrd"))),
                 str(OPERATIONS), "exec"), namespace)
    assert namespace["torque"] == [(k, loop_row(k)[TORQUE]) for k in range(600)]
