"""SocketCAN plumbing: python-can and can-utils share a real (virtual) CAN interface.

Proves the path the daemon's integration tests rely on. Runs where the interface
exists, e.g. inside tests/vm/run_vcan_tests.sh; candump logs are kept in
``ELS_TEST_ARTIFACTS`` when it is set.
"""

import os
import queue
import shutil
import subprocess
import threading
import time
from pathlib import Path

import can
import pytest

pytestmark = pytest.mark.socketcan

# Generous: Python in the TCG guest runs about 10x slower than on the host.
RECV_TIMEOUT_S = 5.0
CANDUMP_READY_TIMEOUT_S = 20.0
MARKER_ID = 0x7F0  # sent until candump shows it, so we know candump is listening


def _tool(name: str) -> str:
    path = shutil.which(name)
    if path is None:
        pytest.skip(f"{name} not found (apt-get install can-utils)")
    return path


def _artifact_dir(tmp_path: Path) -> Path:
    directory = Path(os.environ.get("ELS_TEST_ARTIFACTS") or tmp_path)
    directory.mkdir(parents=True, exist_ok=True)
    return directory


def _frame_key(msg: can.Message) -> tuple[int, bool, bytes]:
    return msg.arbitration_id, msg.is_extended_id, bytes(msg.data)


def test_frame_sent_on_one_bus_arrives_on_another(socketcan_channel):
    sent = can.Message(arbitration_id=0x1A5, data=bytes(range(8)), is_extended_id=False)
    with (
        can.Bus(interface="socketcan", channel=socketcan_channel) as tx,
        can.Bus(interface="socketcan", channel=socketcan_channel) as rx,
    ):
        tx.send(sent)
        received = rx.recv(timeout=RECV_TIMEOUT_S)

    assert received is not None, f"no frame on {socketcan_channel} within {RECV_TIMEOUT_S} s"
    assert _frame_key(received) == _frame_key(sent)
    assert received.channel == socketcan_channel


def test_candump_logs_the_frames_python_can_sends(socketcan_channel, tmp_path):
    candump = _tool("candump")
    sent = [
        can.Message(arbitration_id=0x123, data=bytes.fromhex("DEADBEEF"), is_extended_id=False),
        can.Message(arbitration_id=0x18FF50E5, data=bytes(range(8)), is_extended_id=True),
        can.Message(arbitration_id=0x000, data=b"", is_extended_id=False),
    ]
    log_path = _artifact_dir(tmp_path) / "candump-python-can.log"

    dump = subprocess.Popen(
        ["stdbuf", "-oL", candump, "-L", socketcan_channel],
        stdout=subprocess.PIPE,
        text=True,
    )
    lines: queue.Queue[str] = queue.Queue()
    reader = threading.Thread(target=lambda: [lines.put(line) for line in dump.stdout], daemon=True)
    reader.start()
    recorded = []
    try:
        with can.Bus(interface="socketcan", channel=socketcan_channel) as bus:
            marker = can.Message(arbitration_id=MARKER_ID, data=b"ready", is_extended_id=False)
            deadline = time.monotonic() + CANDUMP_READY_TIMEOUT_S
            while not recorded:
                assert time.monotonic() < deadline, "candump printed nothing"
                bus.send(marker)
                try:
                    recorded.append(lines.get(timeout=0.2))
                except queue.Empty:
                    pass
            for msg in sent:
                bus.send(msg)
            deadline = time.monotonic() + RECV_TIMEOUT_S
            while sum(f" {socketcan_channel} {MARKER_ID:03X}#" not in line for line in recorded) < len(sent):
                remaining = deadline - time.monotonic()
                assert remaining > 0, f"candump logged only {recorded}"
                try:
                    recorded.append(lines.get(timeout=remaining))
                except queue.Empty:
                    pass
    finally:
        dump.terminate()
        dump.wait(timeout=RECV_TIMEOUT_S)
        reader.join(timeout=RECV_TIMEOUT_S)
    while not lines.empty():
        recorded.append(lines.get())
    log_path.write_text("".join(recorded))

    logged = [msg for msg in can.LogReader(log_path) if msg.arbitration_id != MARKER_ID]
    assert [_frame_key(msg) for msg in logged] == [_frame_key(msg) for msg in sent]
    assert {msg.channel for msg in logged} == {socketcan_channel}


def test_python_can_receives_a_frame_from_cansend(socketcan_channel):
    cansend = _tool("cansend")
    only_0x123 = [{"can_id": 0x123, "can_mask": 0x7FF, "extended": False}]
    with can.Bus(interface="socketcan", channel=socketcan_channel, can_filters=only_0x123) as bus:
        subprocess.run([cansend, socketcan_channel, "123#DEADBEEF"], check=True, timeout=RECV_TIMEOUT_S)
        received = bus.recv(timeout=RECV_TIMEOUT_S)

    assert received is not None, f"cansend's frame did not arrive within {RECV_TIMEOUT_S} s"
    assert _frame_key(received) == (0x123, False, bytes.fromhex("DEADBEEF"))
