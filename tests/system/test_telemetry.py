"""SampleRing (the loop's side of telemetry) and Telemetry (ring -> rerun .rrd and viewer)."""

import contextlib
import logging
import os
import shutil
import signal
import socket
import subprocess
import threading
import time
import tracemalloc
from collections import Counter

import numpy as np
import pytest
import rerun as rr

from elsd import telemetry
from elsd.daemon.loop import ROW_FIELDS
from elsd.telemetry import LOOP_VIEWS, SampleRing, Telemetry
from tests.support.telemetry import TORQUE, loop_row, push_run

CHANNELS = ("a", "b", "c")


def rerun_cli(*args, **kwargs) -> subprocess.Popen | subprocess.CompletedProcess:
    """Run the `rerun` CLI. CI=1: its usage-analytics pipeline is off on CI (re_analytics),
    so it posts nothing to rerun's servers; this workplace allows test traffic to loopback
    only."""
    if shutil.which("rerun") is None:
        pytest.skip("the `rerun` CLI (rerun-sdk) is not on PATH")
    env = dict(os.environ, CI="1")
    if kwargs.pop("background", False):
        # its own session: `rerun` is a Python launcher whose child is the viewer binary, and
        # the caller ends both by signalling the group (stop_background)
        return subprocess.Popen(["rerun", *args], env=env, stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL, start_new_session=True)
    return subprocess.run(["rerun", *args], env=env, capture_output=True, text=True,
                          check=False, **kwargs)


def stop_background(proc: subprocess.Popen) -> None:
    """End a `rerun_cli(..., background=True)` and the viewer binary it started."""
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGTERM)
    proc.wait(10)


def recorded_rows(path) -> Counter:
    rows = Counter()
    for chunk in rr.chunk.RrdReader(path).stream():
        rows[chunk.entity_path] += chunk.num_rows
    return rows


def recorded_values(path, entity: str) -> list[float]:
    values = []
    for chunk in rr.chunk.RrdReader(path).stream():
        if chunk.entity_path == entity:
            batch = chunk.to_record_batch()
            values += [v[0] for v in batch.column("Scalars:scalars").to_pylist()]
    return values


def expected_rows(samples: int, events: int = 0) -> dict:
    loop = {f"/loop/{name}": samples for name in ROW_FIELDS if name not in ("cycle", "t_s")}
    return loop | ({"/events": events} if events else {})


def assert_complete_recording(path, samples: int, events: int = 0) -> None:
    result = rerun_cli("rrd", "verify", str(path))
    assert result.returncode == 0, result.stdout + result.stderr
    rows = recorded_rows(path)
    del rows["/__properties"]
    assert rows == expected_rows(samples, events)
    rr.chunk.RrdReader(path).store()        # needs the footer, written by close()


def free_port() -> socket.socket:
    """A bound, not listening, loopback socket: connecting to its port is refused."""
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    return sock


# --- SampleRing ---------------------------------------------------------------------------

def test_drain_returns_the_pushed_rows_in_order_then_nothing():
    ring = SampleRing(CHANNELS, 8)
    for k in range(5):
        assert ring.push((k, 10 * k, 100 * k))
    rows = ring.drain()
    assert rows.tolist() == [[k, 10 * k, 100 * k] for k in range(5)]
    assert ring.drain().shape == (0, 3)


def test_drain_joins_rows_that_wrap_around_the_end():
    ring = SampleRing(CHANNELS, 8)
    for k in range(5):
        ring.push((k, 0, 0))
    ring.drain()
    for k in range(5, 12):              # slots 5, 6, 7, 0, 1, 2, 3
        ring.push((k, 0, 0))
    rows = ring.drain()
    assert rows[:, 0].tolist() == list(range(5, 12))
    assert rows.flags.c_contiguous


def test_a_full_ring_drops_new_rows_counts_them_and_drains_all_it_holds():
    ring = SampleRing(CHANNELS, 4)
    ring.push((-1, 0, 0))
    ring.drain()                        # so that the full ring starts mid-array
    accepted = [ring.push((k, 0, 0)) for k in range(6)]
    assert accepted == [True] * 4 + [False] * 2
    assert ring.dropped == 2
    assert ring.drain()[:, 0].tolist() == [0, 1, 2, 3]
    assert ring.push((9, 0, 0))         # room again


def test_drain_returns_a_copy_that_later_pushes_do_not_touch():
    ring = SampleRing(CHANNELS, 2)
    ring.push((1, 1, 1))
    rows = ring.drain()
    ring.push((2, 2, 2))
    ring.push((3, 3, 3))
    assert rows.tolist() == [[1, 1, 1]]
    rows[0, 0] = 99
    assert ring.drain()[:, 0].tolist() == [2, 3]


def test_push_copies_the_row_so_the_loop_can_reuse_its_array():
    ring = SampleRing(CHANNELS, 4)
    row = np.zeros(3)
    for k in range(3):
        row[:] = k
        ring.push(row)
    assert ring.drain()[:, 0].tolist() == [0, 1, 2]


def test_push_of_a_row_of_the_wrong_width_raises_and_publishes_nothing():
    ring = SampleRing(CHANNELS, 4)
    with pytest.raises(ValueError):
        ring.push((1.0, 2.0))
    assert ring.published == 0


def test_push_keeps_no_memory():
    ring = SampleRing(ROW_FIELDS, 1024)
    row = loop_row(1)
    ring.push(row)
    tracemalloc.start()
    base, _ = tracemalloc.get_traced_memory()
    for _ in range(10_000):
        if not ring.push(row):
            ring.drain()
    current, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert current - base < 1024          # drain's copies are freed; push retains nothing
    assert peak - base < 128 * 1024       # the largest transient is one drain of 1024 rows


def test_concurrent_push_and_drain_lose_tear_and_repeat_no_row():
    ring = SampleRing(CHANNELS, 64)
    pushed = 200_000
    received = []

    def consume():
        while not done.is_set():
            received.append(ring.drain())
        received.append(ring.drain())           # what was pushed before done was set

    done = threading.Event()
    consumer = threading.Thread(target=consume)
    consumer.start()
    accepted = 0
    for k in range(pushed):
        accepted += ring.push((k, 2.0 * k, -k))
    done.set()
    consumer.join()
    rows = np.concatenate(received)
    assert accepted + ring.dropped == pushed and len(rows) == accepted
    assert np.all(np.diff(rows[:, 0]) > 0)                      # in order, no repeats
    assert np.array_equal(rows[:, 1], 2.0 * rows[:, 0])         # no torn row
    assert np.array_equal(rows[:, 2], -rows[:, 0])


def test_newest_is_the_last_pushed_row_or_none():
    ring = SampleRing(CHANNELS, 4)
    assert ring.newest() is None
    ring.push((1, 2, 3))
    ring.push((4, 5, 6))
    ring.drain()
    assert ring.newest().tolist() == [4, 5, 6]


# --- Telemetry ------------------------------------------------------------------------------

def test_the_loop_row_has_every_channel_the_blueprint_plots():
    plotted = {channel for _, channels in LOOP_VIEWS for channel in channels}
    assert plotted | {"cycle", "t_s"} <= set(ROW_FIELDS)


def test_a_ring_without_a_plotted_channel_is_rejected(tmp_path):
    with pytest.raises(ValueError, match="no channel .*torque_nm"):
        Telemetry(SampleRing(tuple(f for f in ROW_FIELDS if f != "torque_nm"), 16),
                  tmp_path / "t.rrd", recording_id="r")


def test_spawn_and_connect_together_are_rejected(tmp_path):
    with pytest.raises(ValueError, match="exclusive"):
        Telemetry(SampleRing(ROW_FIELDS, 16), tmp_path / "t.rrd", recording_id="r",
                  spawn=True, connect="rerun+http://127.0.0.1:9876/proxy")


def test_recording_passes_rrd_verify_and_holds_every_sample(tmp_path):
    ring = SampleRing(ROW_FIELDS, 512)      # smaller than the run: the ring wraps
    with Telemetry(ring, tmp_path / "t.rrd", recording_id="run-1",
                   file_batch_s=telemetry.DRAIN_PERIOD_S) as tel:
        push_run(ring, 2000, burst=25)      # ~2.5 kHz: ~125 rows per drain
    assert_complete_recording(tmp_path / "t.rrd", 2000)
    assert recorded_values(tmp_path / "t.rrd", "/loop/torque_nm") == [
        loop_row(k)[TORQUE] for k in range(2000)]
    stats = tel.stats()
    assert (stats["samples_sent"], stats["samples_dropped"], stats["send_errors"]) == (2000, 0, 0)
    assert stats["batches_sent"] >= 10     # drained as it ran, not only at close


def test_the_file_takes_the_drained_rows_in_batches_of_file_batch_s(tmp_path):
    """A recording stream's memory grows per chunk written (rerun-io/rerun#12623): the file
    gets one batch per file_batch_s, not one per 50 ms drain, and still every sample."""
    ring = SampleRing(ROW_FIELDS, 512)
    with Telemetry(ring, tmp_path / "t.rrd", recording_id="run-1", file_batch_s=0.4) as tel:
        tel.post_event("IDLE -> ARMED: start", cycle=0, t_s=0.0)
        push_run(ring, 2000, burst=25)      # ~0.9 s: ~18 drains
    assert_complete_recording(tmp_path / "t.rrd", 2000, events=1)
    assert recorded_values(tmp_path / "t.rrd", "/loop/torque_nm") == [
        loop_row(k)[TORQUE] for k in range(2000)]
    assert 2 <= tel.batches_sent <= 4, tel.batches_sent


def test_recording_has_both_timelines_and_a_blueprint(tmp_path):
    ring = SampleRing(ROW_FIELDS, 64)
    with Telemetry(ring, tmp_path / "t.rrd", recording_id="run-1"):
        push_run(ring, 10)
    reader = rr.chunk.RrdReader(tmp_path / "t.rrd")
    [recording] = reader.recordings()
    assert (recording.application_id, recording.recording_id) == ("elsd", "run-1")
    assert len(reader.blueprints()) == 1
    chunk = next(c for c in reader.stream() if c.entity_path == "/loop/torque_nm")
    assert set(chunk.timeline_names) == {"cycle", "time"}
    batch = chunk.to_record_batch()
    assert batch.column("cycle").to_pylist() == list(range(10))
    assert [t.total_seconds() for t in batch.column("time").to_pylist()] == pytest.approx(
        [k * 1e-3 for k in range(10)])


def test_events_are_logged_at_their_stamp_or_at_the_newest_sample(tmp_path):
    ring = SampleRing(ROW_FIELDS, 64)
    with Telemetry(ring, tmp_path / "t.rrd", recording_id="run-1") as tel:
        tel.post_event("IDLE -> ARMED: start", cycle=3, t_s=0.003)
        push_run(ring, 10)
        tel.post_event("RUNNING -> FAULT: overtorque", "ERROR")
    assert_complete_recording(tmp_path / "t.rrd", 10, events=2)
    texts, cycles, levels = [], [], []
    for chunk in rr.chunk.RrdReader(tmp_path / "t.rrd").stream():
        if chunk.entity_path == "/events":
            batch = chunk.to_record_batch()
            texts += [v[0] for v in batch.column("TextLog:text").to_pylist()]
            levels += [v[0] for v in batch.column("TextLog:level").to_pylist()]
            cycles += batch.column("cycle").to_pylist()
    assert texts == ["IDLE -> ARMED: start", "RUNNING -> FAULT: overtorque"]
    assert levels == ["INFO", "ERROR"]
    assert cycles == [3, 9]
    assert tel.events_sent == 2


def test_a_failing_send_is_counted_and_draining_goes_on(tmp_path, monkeypatch):
    send = telemetry._send
    failures = iter([True])

    def send_failing_once(stream, batch, entities):
        if next(failures, False):
            raise ValueError("injected")
        send(stream, batch, entities)

    monkeypatch.setattr(telemetry, "_send", send_failing_once)
    ring = SampleRing(ROW_FIELDS, 64)
    with Telemetry(ring, tmp_path / "t.rrd", recording_id="run-1",
                   file_batch_s=telemetry.DRAIN_PERIOD_S) as tel:
        ring.push(loop_row(0))
        time.sleep(3 * telemetry.DRAIN_PERIOD_S)    # the first batch fails
        push_run(ring, 10)
    assert tel.send_errors == 1
    rows = recorded_rows(tmp_path / "t.rrd")
    assert rows["/loop/torque_nm"] == 10


def test_close_is_idempotent(tmp_path):
    ring = SampleRing(ROW_FIELDS, 64)
    tel = Telemetry(ring, tmp_path / "t.rrd", recording_id="run-1")
    ring.push(loop_row(0))
    tel.close()
    tel.close()
    assert_complete_recording(tmp_path / "t.rrd", 1)


PUSH_NEVER_WAITS_S = 1.0


def pushed_past_a_viewer(tmp_path, caplog, viewer: socket.socket) -> tuple[Telemetry, SampleRing]:
    """10,000 rows pushed in bursts of 500 with the telemetry streaming to the viewer at
    `viewer`'s port, then closed: the pushes never waited for it, the close only its bound."""
    url = f"rerun+http://127.0.0.1:{viewer.getsockname()[1]}/proxy"
    ring = SampleRing(ROW_FIELDS, 16384)
    tel = Telemetry(ring, tmp_path / "t.rrd", recording_id="run-1", connect=url)
    inside_push = push_run(ring, 10_000, burst=500)
    start = time.perf_counter()
    with caplog.at_level(logging.WARNING, logger="elsd.telemetry"):
        tel.close()
    closing = time.perf_counter() - start
    # a push that waited for the viewer would take its timeouts (seconds) or forever; ~3 ms is
    # usual, and 1 s leaves room for a stall of the host (tests/bench/bench_telemetry.py times push)
    assert inside_push < PUSH_NEVER_WAITS_S, f"10,000 pushes took {inside_push * 1e3:.1f} ms"
    assert closing < telemetry.VIEWER_CLOSE_WAIT_S + 1.0
    return tel, ring


def test_unreachable_viewer_stalls_neither_push_nor_the_rrd(tmp_path, caplog):
    refused = free_port()
    _, ring = pushed_past_a_viewer(tmp_path, caplog, refused)
    refused.close()
    assert ring.dropped == 0
    assert_complete_recording(tmp_path / "t.rrd", 10_000)


def test_viewer_that_accepts_but_never_answers_stalls_neither_push_nor_the_rrd(tmp_path, caplog):
    black_hole = free_port()
    black_hole.listen(16)               # the kernel completes the handshake; nobody answers
    tel, _ = pushed_past_a_viewer(tmp_path, caplog, black_hole)
    assert tel.stats()["viewer"]["abandoned"]
    assert "abandoned" in caplog.text
    assert_complete_recording(tmp_path / "t.rrd", 10_000)
    black_hole.close()                  # lets the abandoned viewer thread finish


@pytest.mark.filterwarnings("ignore:RRD file has no footer")   # the viewer's file, read live
def test_a_listening_viewer_receives_every_sample(tmp_path):
    port_holder = free_port()
    port = port_holder.getsockname()[1]
    port_holder.close()
    viewer = rerun_cli("--bind", "127.0.0.1", "--port", str(port),
                       "--save", str(tmp_path / "viewer.rrd"), background=True)
    try:
        deadline = time.monotonic() + 20.0
        while socket.socket().connect_ex(("127.0.0.1", port)) != 0:
            assert time.monotonic() < deadline, "the rerun viewer did not start listening"
            time.sleep(0.1)
        ring = SampleRing(ROW_FIELDS, 4096)
        with Telemetry(ring, tmp_path / "t.rrd", recording_id="run-1",
                       connect=f"rerun+http://127.0.0.1:{port}/proxy") as tel:
            push_run(ring, 2000)
            tel.post_event("done")
        assert not tel.stats()["viewer"]["abandoned"]
        deadline = time.monotonic() + 10.0
        while True:                     # the viewer writes what it receives as it arrives
            try:
                rows = recorded_rows(tmp_path / "viewer.rrd")
            except Exception:           # caught mid-write
                rows = Counter()
            if rows.get("/loop/torque_nm") == 2000 or time.monotonic() > deadline:
                break
            time.sleep(0.2)
    finally:
        stop_background(viewer)
    del rows["/__properties"]
    assert rows == expected_rows(2000, events=1)
    assert_complete_recording(tmp_path / "t.rrd", 2000, events=1)


def test_spawn_without_a_rerun_binary_warns_and_still_records(tmp_path, monkeypatch, caplog):
    ring = SampleRing(ROW_FIELDS, 64)
    with monkeypatch.context() as patch, caplog.at_level(logging.WARNING, logger="elsd.telemetry"):
        patch.setenv("PATH", str(tmp_path))
        with Telemetry(ring, tmp_path / "t.rrd", recording_id="run-1", spawn=True) as tel:
            push_run(ring, 10)
    assert "no `rerun` binary" in caplog.text
    assert "viewer" not in tel.stats()
    assert_complete_recording(tmp_path / "t.rrd", 10)
