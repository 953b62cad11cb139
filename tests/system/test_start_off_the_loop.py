"""A start's profile is built off the loop (issue 20): a start refused during a run (the state
checked first, the duration bounded: elsd/daemon/profile.py) costs the loop nothing.

Until then the control socket's thread sampled the whole profile before the loop refused the
start: a `start --duration 3000` sent during a run held the GIL for seconds and starved the loop.
Real processes on a private loopback bus, the emulator in lock-step.
"""
from __future__ import annotations

import time
import uuid

import pytest

from elsd.daemon.control_socket import request as ctl_request
from tests.support.buses import HOST_PERIOD_S, BusUnderTest
from tests.support.rig import LOGIC_PERIOD_S, PROFILE, Rig

RUN_S = 3.0
REFUSED = ({"duration_s": 3000.0}, {"duration_s": 3600.0}, {"duration_s": 1e9}, {"profile": "rated-random",
                                                                                 "duration_s": 3600.0})
ANSWER_MAX_S = 1.0        # a refusal samples nothing: answered at once, even on the loaded machine
EXTRA_MISSES = 5          # deadline misses the run with the requests may have beyond the other's


@pytest.fixture
def bus():
    return BusUnderTest({"interface": "unix", "channel": f"@elsd-start-{uuid.uuid4().hex[:12]}"},
                        HOST_PERIOD_S)


def one_run(rig: Rig, during=None) -> None:
    assert rig.ctl("start", profile=PROFILE, duration_s=RUN_S)["ok"]
    rig.wait_state("RUNNING")
    if during:
        during()
    rig.wait_for(lambda: rig.ctl("status").get("run") is None, RUN_S + 30, "the end of the run")


def test_a_refused_start_during_a_run_leaves_the_loop_unharmed(tmp_path, bus):
    answers = []

    def refused_starts():
        time.sleep(0.3)
        for fields in REFUSED:
            began = time.monotonic()
            reply = ctl_request(rig.socket, {"cmd": "start", "profile": PROFILE, **fields}, timeout_s=5.0)
            answers.append((fields, reply, time.monotonic() - began))

    with Rig(tmp_path, bus, LOGIC_PERIOD_S, emulator={"mode": "lock-step"}) as rig:
        rig.start_daemon()
        one_run(rig)                        # the norm: a run of this machine, now
        one_run(rig, refused_starts)
        assert rig.state() == "IDLE", rig.fault()
        rig.daemon.terminate()
        assert rig.wait_exit(30) == 0
        summary = rig.summary()
    for fields, reply, took in answers:
        assert not reply["ok"] and reply["error"].startswith("start refused in state RUNNING"), (fields, reply)
        assert took < ANSWER_MAX_S, f"{fields} answered in {took:.2f} s"
    assert summary["fault"] is None
    runs = summary["runs"]
    assert [r["outcome"] for r in runs] == ["completed", "completed"]
    norm, with_requests = (r["loop"]["deadline_misses"] for r in runs)
    assert with_requests <= norm + EXTRA_MISSES, (norm, with_requests)
