"""The emulated CiA 402 drive as a CANopen node (plant_emulator/cia402_node.py) on a python-can
`virtual` bus, against a canopen master (SDO, NMT, EMCY) and our sequencer over the PDOs."""
from __future__ import annotations

import queue
import time
import uuid

import canopen
import pytest
from canopen.sdo import SdoAbortedError

from elsd.protocol import cia402 as c
from elsd.protocol.cia402 import DriveState, Sequencer
from plant_emulator.cia402_drive import Cia402Drive
from plant_emulator.cia402_node import Cia402Node

NODE_ID, MASTER_ID = 5, 1
WAIT_S = 2.0            # generous: the machine is shared; a pass takes milliseconds


class Master:
    def __init__(self, network: canopen.Network):
        self.network = network
        self.remote = network.add_node(NODE_ID, c.default_eds_path())
        self.layouts = c.cst_layouts(c.default_od(NODE_ID), NODE_ID)
        self.tpdo1: queue.Queue = queue.Queue()
        network.subscribe(self.layouts.tpdo1.cob_id,
                          lambda cob, data, ts: self.tpdo1.put(bytes(data)))
        self.seq = Sequencer(timeout_periods=10)
        self.heartbeat = True

    def period(self, torque_raw: int = 0) -> int:
        """SYNC, the drive's TPDO1, one sequencer step, RPDO1; returns the statusword."""
        self.network.send_message(c.SYNC_COB_ID, b"")
        (statusword,) = self.layouts.tpdo1.codec.unpack(self.tpdo1.get(timeout=WAIT_S))
        controlword = self.seq.step(statusword)
        self.network.send_message(self.layouts.rpdo1.cob_id, self.layouts.rpdo1.codec.pack(
            controlword, torque_raw if self.seq.enabled else 0))
        if self.heartbeat:
            self.network.send_message(c.HEARTBEAT_BASE + MASTER_ID, b"\x05")
        return statusword


def network(channel: str) -> canopen.Network:
    net = canopen.Network()
    net.NOTIFIER_CYCLE = 0.05           # its receive thread stops within this at disconnect
    return net.connect(interface="virtual", channel=channel, receive_own_messages=False)


@pytest.fixture
def bench():
    channel = f"cia402-{uuid.uuid4().hex}"
    drive_net, master_net = network(channel), network(channel)
    drive = Cia402Drive(cycle_period_s=0.0, sync_timeout_periods=10**6)
    node = Cia402Node(drive_net, NODE_ID, drive, master_node_id=MASTER_ID)
    master = Master(master_net)
    yield master, node
    node.node.nmt.stop_heartbeat()
    master_net.disconnect()
    drive_net.disconnect()


def start(master: Master) -> None:
    sdo = master.remote.sdo
    assert c.is_cia402(sdo[c.DEVICE_TYPE].raw)
    assert c.supports_cst(sdo[c.SUPPORTED_DRIVE_MODES].raw)
    sdo[c.MODES_OF_OPERATION].raw = c.MODE_CST
    master.remote.nmt.send_command(0x01)            # NMT start


def test_sdo_start_up_reads_the_profile_and_sets_the_drive(bench):
    master, node = bench
    sdo = master.remote.sdo
    assert sdo[c.DEVICE_TYPE].raw == 0x00020192
    assert sdo[c.IDENTITY][2].raw == 0x402
    assert sdo[c.MOTOR_RATED_TORQUE].raw == 10000 and sdo[c.MAX_TORQUE].raw == 3000
    sdo[c.MODES_OF_OPERATION].raw = c.MODE_CST
    sdo[c.CYCLE_PERIOD].raw = 1000
    sdo[c.SYNC_WINDOW].raw = 400
    sdo[c.CONSUMER_HEARTBEAT][1].raw = MASTER_ID << 16 | 300
    assert node.drive.mode == c.MODE_CST and sdo[c.MODES_DISPLAY].raw == c.MODE_CST
    assert node.drive.cycle_period_s == pytest.approx(1e-3)
    assert node.drive.sync_window_s == pytest.approx(4e-4)
    assert node.drive.heartbeat_timeout_s == pytest.approx(0.3)
    assert c.drive_state(sdo[c.STATUSWORD].raw) is DriveState.NOT_READY_TO_SWITCH_ON


def test_writing_the_mapping_it_has_is_accepted_any_other_refused(bench):
    master, _ = bench
    sdo = master.remote.sdo
    sdo[0x1A00][0].raw = 0
    sdo[0x1A00][1].raw = 0x60410010
    sdo[0x1A00][0].raw = 1
    with pytest.raises(SdoAbortedError) as refused:
        sdo[0x1A00][2].raw = 0x60640020
    assert refused.value.code == 0x06040041


def test_a_heartbeat_consumer_for_another_node_is_refused(bench):
    master, _ = bench
    with pytest.raises(SdoAbortedError):
        master.remote.sdo[c.CONSUMER_HEARTBEAT][1].raw = 9 << 16 | 300


def test_the_drive_produces_its_heartbeat_once_0x1017_is_written(bench):
    master, _ = bench
    master.remote.sdo[c.PRODUCER_HEARTBEAT].raw = 20
    assert master.remote.nmt.wait_for_heartbeat(timeout=WAIT_S) == "PRE-OPERATIONAL"


def test_no_pdo_before_nmt_start(bench):
    master, _ = bench
    master.network.send_message(c.SYNC_COB_ID, b"")
    with pytest.raises(queue.Empty):
        master.tpdo1.get(timeout=0.2)


def test_the_enable_sequence_over_the_bus_reaches_operation_enabled(bench):
    master, node = bench
    start(master)
    master.seq.enable()
    states = [c.drive_state(master.period(torque_raw=500)) for _ in range(8)]
    assert DriveState.READY_TO_SWITCH_ON in states and DriveState.SWITCHED_ON in states
    assert states[-1] is DriveState.OPERATION_ENABLED and master.seq.enabled
    assert node.drive.torque_demand_nm == pytest.approx(1.5)
    assert master.seq.refusal is None


def test_overspeed_sends_emcy_and_the_master_resets_once_it_is_gone(bench):
    master, node = bench
    start(master)
    master.seq.enable()
    for _ in range(8):
        master.period()
    node.supervise(2000.0)
    emcy = master.remote.emcy.wait(timeout=WAIT_S)
    assert emcy is not None and emcy.code == c.EMCY_SPEED
    for _ in range(3):
        master.period()
    assert master.seq.state is DriveState.FAULT and node.drive.torque_demand_nm == 0.0
    assert master.seq.refusal.startswith("drive entered FAULT")
    node.supervise(0.0)
    master.seq.reset_fault()
    for _ in range(4):
        master.period()
    assert master.seq.state is DriveState.SWITCH_ON_DISABLED and master.seq.refusal is None
    assert master.remote.sdo[c.ERROR_CODE].raw == 0


def test_the_masters_heartbeat_lost_faults_the_drive_with_emcy_0x8130(bench):
    master, node = bench
    master.remote.sdo[c.CONSUMER_HEARTBEAT][1].raw = MASTER_ID << 16 | 50
    start(master)
    master.seq.enable()
    for _ in range(8):
        master.period()
    assert master.seq.enabled
    master.heartbeat = False
    time.sleep(0.1)                                       # 2x the consumer time
    node.supervise(0.0)
    emcy = master.remote.emcy.wait(timeout=WAIT_S)
    assert emcy is not None and emcy.code == c.EMCY_HEARTBEAT
    master.period()
    master.period()
    assert master.seq.state is DriveState.FAULT and not master.seq.enabled
