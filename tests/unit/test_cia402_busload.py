"""Worst-case bus load with a CiA 402 loading drive (elsd/protocol/busload.py, docs/protocol.md)."""
from __future__ import annotations

import pytest

from elsd.protocol import cia402, default_protocol
from elsd.protocol.busload import (
    DESIGN_LIMIT, Cia402Bus, cia402_frame_loads, frame_bits_worst_case, main, max_rate,
    total_utilisation,
)

PROTOCOL = default_protocol()
# the issue's example map: TPDO1 statusword, torque actual, mode display; TPDO2 position and
# velocity, both every SYNC; SYNC without its counter
ISSUE_MAP = Cia402Bus.cst(tpdo1=(cia402.STATUSWORD, cia402.TORQUE_ACTUAL, cia402.MODES_DISPLAY),
                          tpdo2=(cia402.POSITION_ACTUAL, cia402.VELOCITY_ACTUAL), tpdo2_every=1,
                          sync_dlc=0)
# statusword alone every SYNC; torque actual and velocity every 10th; no SYNC counter
LEAN_MAP = Cia402Bus.cst(tpdo1=(cia402.STATUSWORD,),
                         tpdo2=(cia402.TORQUE_ACTUAL, cia402.VELOCITY_ACTUAL), tpdo2_every=10,
                         sync_dlc=0)
# what the daemon writes (elsd/protocol/cia402.py), the SYNC with its counter
DEFAULT_MAP = Cia402Bus.cst()


def test_the_drive_dbc_frames_and_the_dbc_sync_give_way_to_canopen():
    names = {f.name for f in cia402_frame_loads(PROTOCOL, ISSUE_MAP, 1000.0)}
    assert {"SYNC", "DRIVE_STATUS", "ESTOP_LOAD_DRIVE"}.isdisjoint(names)
    per_period = {f.name for f in cia402_frame_loads(PROTOCOL, ISSUE_MAP, 1000.0)
                  if f.trigger == "SYNC"}
    assert per_period == {"ACT_CMD", "TORQUE", "ACT_FB", "CANopen SYNC", "RPDO1", "TPDO1",
                          "TPDO2"}


def test_the_issue_map_load_adds_up_from_the_frame_lengths():
    dbc_bits = sum(frame_bits_worst_case(n) for n in (7, 5, 7))     # ACT_CMD, TORQUE, ACT_FB
    canopen_bits = sum(frame_bits_worst_case(n) for n in (0, 4, 5, 8))   # SYNC, PDOs
    heartbeats = 10 * (frame_bits_worst_case(2) + 2 * frame_bits_worst_case(1))
    expected = ((dbc_bits + canopen_bits) * 1000 + heartbeats) / 1e6
    loads = cia402_frame_loads(PROTOCOL, ISSUE_MAP, 1000.0)
    assert total_utilisation(loads, 1e6) == pytest.approx(expected)


def test_the_issue_map_exceeds_the_design_limit_at_1khz_and_a_lean_map_meets_it():
    assert total_utilisation(cia402_frame_loads(PROTOCOL, ISSUE_MAP, 1000.0), 1e6) > DESIGN_LIMIT
    assert total_utilisation(cia402_frame_loads(PROTOCOL, LEAN_MAP, 1000.0), 1e6) <= DESIGN_LIMIT


def test_a_pdo_every_nth_sync_costs_an_nth():
    tpdo2 = {f.name: f for f in cia402_frame_loads(PROTOCOL, LEAN_MAP, 1000.0)}["TPDO2"]
    assert tpdo2.frames_per_s == 100.0 and tpdo2.dlc == 6     # INTEGER16 + INTEGER32


@pytest.mark.parametrize("bus", [ISSUE_MAP, LEAN_MAP])
@pytest.mark.parametrize("bitrate", [125e3, 250e3, 500e3, 1e6])
def test_the_max_rate_puts_the_load_at_the_limit(bus, bitrate):
    rate = max_rate(cia402_frame_loads(PROTOCOL, bus, 1.0), bitrate, DESIGN_LIMIT)
    load = total_utilisation(cia402_frame_loads(PROTOCOL, bus, rate), bitrate)
    assert load == pytest.approx(DESIGN_LIMIT)


def test_a_transmission_type_beyond_240_is_refused():
    bus = Cia402Bus.cst(tpdo2_every=241)
    with pytest.raises(ValueError, match="TPDO2: transmission type must be 1..240 SYNCs, got 241"):
        cia402_frame_loads(PROTOCOL, bus, 1000.0)


def test_the_cli_prints_the_cia402_load(capsys):
    assert main(["--drive", "cia402", "--tpdo1", "6041", "--tpdo2", "6077,606C",
                 "--tpdo2-every", "10", "--no-sync-counter"]) == 0
    out = capsys.readouterr().out
    assert "worst-case load at 1000 Hz, 1 Mbit/s: 59.36 %" in out
    assert "RPDO1" in out and "DRIVE_STATUS" not in out


@pytest.mark.parametrize("argv, message", [
    (["--drive", "cia402", "--tpdo1", "6041,6099"], "TPDO1: object 0x6099 is not in the object"),
    (["--drive", "cia402", "--tpdo1", "60x1"], "expected hex object indices"),
    (["--drive", "cia402", "--tpdo2-every", "300"], "transmission type must be 1..240"),
])
def test_a_cli_mistake_is_one_line_and_exit_2(argv, message, capsys):
    with pytest.raises(SystemExit) as exit_:
        main(argv)
    assert exit_.value.code == 2
    assert message in capsys.readouterr().err


def test_the_default_map_is_the_contract_s_and_meets_the_design_limit_with_the_sync_counter():
    layouts = {layout.name: (layout.objects, every) for layout, every in DEFAULT_MAP.pdos}
    assert layouts == {"RPDO1": ((cia402.CONTROLWORD, cia402.TARGET_TORQUE), 1),
                       "TPDO1": ((cia402.STATUSWORD,), 1),
                       "TPDO2": ((cia402.TORQUE_ACTUAL, cia402.VELOCITY_ACTUAL), 20)}
    assert DEFAULT_MAP.sync_dlc == 1
    load = total_utilisation(cia402_frame_loads(PROTOCOL, DEFAULT_MAP, 1000.0), 1e6)
    assert load == pytest.approx(0.5978, abs=5e-5) and load <= DESIGN_LIMIT


def test_the_cli_default_is_the_map_the_daemon_writes(capsys):
    assert main(["--drive", "cia402"]) == 0
    default = capsys.readouterr().out
    assert "worst-case load at 1000 Hz, 1 Mbit/s: 59.78 %" in default
    assert main(["--drive", "cia402", "--tpdo1", "6041", "--tpdo2", "6077,606C",
                 "--tpdo2-every", "20", "--sync-counter"]) == 0
    assert capsys.readouterr().out == default
