"""`elsd identify` refuses a bench's bad records with one line and exit 2: a missing folder, a
faulted run, a run without excitation, runs of two drive protocols (the bench of
tests/support/commission.py; the identification's targets are asserted by the whole
commissioning loop, tests/system/test_commissioning.py)."""
from __future__ import annotations

import json
import subprocess

import pytest

from tests.support.commission import bench_params, bench_run, elsd
from tests.support.side_by_side import outcome, private_hub, together

@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    return bench_params(tmp_path_factory.mktemp("bench") / "bench_params.yaml")


def identify_cli(*args) -> subprocess.CompletedProcess:
    return elsd("identify", *args)


@pytest.mark.slow
def test_identify_refuses_bad_runs_with_one_line(tmp_path, bus_under_test, bench):
    if bus_under_test.time_scale != 1.0:
        pytest.skip("host only: lock-step in slow motion")
    # the three runs below, side by side, each on a hub of its own (tests/support/side_by_side.py):
    # 20 ms of the chirp (no excitation), 2 s of it on each drive
    runs = together({name: (lambda name=name, duration=duration, drive=drive: bench_run(
        tmp_path / name, private_hub(bus_under_test, name), bench, "ident-chirp", duration, drive=drive))
        for name, duration, drive in (("quiet", 0.02, "dbc"), ("dbc", 2.0, "dbc"), ("cia", 2.0, "cia402"))})
    out = tmp_path / "p.yaml"
    done = identify_cli(tmp_path / "missing", "--out", out)
    assert done.returncode == 2 and "no such run folder" in done.stderr
    assert done.stderr.count("\n") == 1, done.stderr
    # a faulted run: its summary says so
    faulted = tmp_path / "faulted"
    faulted.mkdir()
    (faulted / "summary.json").write_text(json.dumps({
        "schema": "elsd-summary/1", "period_s": 0.004, "drive": {"protocol": "dbc"},
        "fault": {"kind": "OVERTORQUE", "reason": "|T| 151 N.m > 150 N.m"},
        "runs": [{"profile": "ident-chirp", "outcome": "fault", "start_cycle": 5, "end_cycle": 900}]}))
    done = identify_cli(faulted, "--out", out)
    assert done.returncode == 2 and "outcome is 'fault'" in done.stderr and "OVERTORQUE" in done.stderr
    assert done.stderr.count("\n") == 1, done.stderr
    # a run without excitation: 20 ms of the chirp
    quiet = outcome(runs["quiet"])
    done = identify_cli(quiet, "--out", out)
    assert done.returncode == 2 and "no excitation" in done.stderr, done.stderr
    assert done.stderr.count("\n") == 1, done.stderr
    # a DBC run with a CiA 402 one
    dbc, cia = outcome(runs["dbc"]), outcome(runs["cia"])
    done = identify_cli(dbc, cia, "--out", out)
    assert done.returncode == 2 and "identify the runs of one drive together" in done.stderr, done.stderr
    assert done.stderr.count("\n") == 1, done.stderr
    assert not out.exists()
