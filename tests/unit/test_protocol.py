"""The ELS CAN protocol: DBC, E2E codec, receive rules, bus load (docs/protocol.md)."""
from __future__ import annotations

import math

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from elsd.protocol import (
    Protocol, ProtocolError, Receiver, Transmitter, crc8_sae_j1850, default_protocol,
)
from elsd.protocol.busload import (
    DESIGN_LIMIT, frame_bits_worst_case, frame_loads, max_control_rate, utilisation,
)
from elsd.protocol.codec import CRC8_TABLE, crc8_register
from tests.support.receive_model import crc8_bitwise

PROTOCOL = default_protocol()
NAMES = sorted(PROTOCOL.by_name)
REPLY_FRAMES = ("TORQUE", "DRIVE_STATUS", "ACT_FB")


def at_fraction(name: str, fraction: float) -> dict[str, float]:
    """Every signal of `name` at `fraction` of the way from its DBC minimum to its maximum."""
    values = {}
    for f in PROTOCOL.by_name[name].fields:
        raw = f.raw_min + round(fraction * (f.raw_max - f.raw_min))
        values[f.name] = raw if f.integral else raw * f.scale + f.offset
    return values


def frame(name: str, counter: int = 0, **overrides: float) -> can.Message:
    """A frame of `name` with mid-range values; SYNC takes `counter` as its CYCLE."""
    sequence = "COUNTER" if PROTOCOL.by_name[name].has_counter else "CYCLE"
    signals = {**at_fraction(name, 0.5), sequence: counter, **overrides}
    return Transmitter().encode(name, signals)


def with_payload(name: str, payload: bytes) -> can.Message:
    """A frame of `name` with these bytes 1.. and a correct CRC: for values encode refuses."""
    spec = PROTOCOL.by_name[name]
    crc = crc8_register(payload, spec.crc_seed) ^ 0xFF
    return can.Message(arbitration_id=spec.frame_id, is_extended_id=False, dlc=spec.length,
                       data=bytes([crc]) + payload)


# --- CRC-8/SAE-J1850 ------------------------------------------------------------------------

def test_crc8_gives_the_catalogue_check_value():
    assert crc8_sae_j1850(b"123456789") == 0x4B


@pytest.mark.parametrize("data, crc", [     # AUTOSAR SWS CRC Library, CRC8 (SAE J1850) examples
    ("00000000", 0x59), ("F20183", 0x37), ("0FAA0055", 0x79), ("00FF5511", 0xB8),
    ("332255AABBCCDDEEFF", 0xCB), ("926B55", 0x8C), ("FFFFFFFF", 0x74),
])
def test_crc8_matches_the_autosar_examples(data, crc):
    assert crc8_sae_j1850(bytes.fromhex(data)) == crc


@given(st.binary(max_size=16))
def test_crc8_table_agrees_with_the_bitwise_definition(data):
    assert len(CRC8_TABLE) == 256
    assert crc8_sae_j1850(data) == crc8_bitwise(data)


def test_crc_covers_the_can_id_as_data_id():
    spec = PROTOCOL.by_name["SYNC"]
    msg = frame("SYNC", counter=3)
    assert msg.data[0] == crc8_bitwise(spec.frame_id.to_bytes(2, "little") + msg.data[1:])


# --- The DBC --------------------------------------------------------------------------------

def test_every_frame_is_classic_can_with_an_11_bit_id_and_e2e_fields():
    for message in PROTOCOL.database.messages:
        assert not message.is_extended_frame and not message.is_fd
        assert message.frame_id <= 0x7FF and message.length <= 8
        crc = message.get_signal_by_name("CRC")
        assert (crc.start, crc.length) == (0, 8)
        assert any(s.start == 8 and s.length >= 4 for s in message.signals)


def test_every_signal_has_a_comment_and_every_frame_a_sender():
    for message in PROTOCOL.database.messages:
        assert message.comment and len(message.senders) == 1, message.name
        for signal in message.signals:
            assert signal.comment, f"{message.name}.{signal.name}"


def test_estop_frames_have_the_highest_priority():
    estops = [m.frame_id for m in PROTOCOL.database.messages if m.name.startswith("ESTOP_")]
    others = [m.frame_id for m in PROTOCOL.database.messages if not m.name.startswith("ESTOP_")]
    assert len(estops) == 4 and max(estops) < min(others)


def test_actuator_command_wins_arbitration_over_the_sync_it_precedes():
    assert PROTOCOL.by_name["ACT_CMD"].frame_id < PROTOCOL.by_name["SYNC"].frame_id


def test_enums_come_from_the_val_tables():
    state = PROTOCOL.enum("HEARTBEAT", "STATE")
    assert [s.name for s in state] == ["IDLE", "ARMED", "RUNNING", "STOPPING", "FAULT"]
    assert PROTOCOL.enum("DRIVE_STATUS", "STATE").FAULT == 2


def test_a_dbc_without_a_crc_byte_is_rejected_naming_the_frame():
    text = ('VERSION ""\nNS_ :\nBS_:\nBU_: A\n'
            'BO_ 5 BARE: 2 A\n SG_ X : 0|16@1+ (1,0) [0|65535] "" A\n')
    with pytest.raises(ProtocolError, match=r"test\.dbc: BARE \(0x005\).*CRC"):
        Protocol.from_string(text, "test.dbc")


# --- Encode / decode ------------------------------------------------------------------------

@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("fraction", [0.0, 1.0, 0.5])
def test_every_frame_round_trips_at_its_range_limits(name, fraction):
    sent = at_fraction(name, fraction)
    record = Receiver().decode(frame(name, counter=5, **sent))
    assert record is not None and record.name == name
    for f in PROTOCOL.by_name[name].fields:
        assert record.signals[f.name] == pytest.approx(sent[f.name], abs=f.scale / 2)


@pytest.mark.parametrize("name", NAMES)
def test_decoded_values_agree_with_cantools(name):
    msg = frame(name, counter=9, **at_fraction(name, 0.8))
    theirs = PROTOCOL.database.decode_message(name, bytes(msg.data), decode_choices=False)
    ours = Receiver().decode(msg)
    for key, value in ours.signals.items():
        assert value == pytest.approx(theirs[key])


def test_encode_quantizes_the_drive_voltage_to_20_microvolts():
    record = Receiver().decode(frame("SYNC", U_D=1.23456789))
    assert record.signals["U_D"] == pytest.approx(1.23456789, abs=1e-5)


@pytest.mark.parametrize("value", [150.02, -150.02, math.nan, math.inf])
def test_encode_refuses_a_value_outside_the_dbc_range(value):
    with pytest.raises(ProtocolError, match=r"SYNC\.U_D .* outside \[-150, 150\]"):
        frame("SYNC", U_D=value)


def test_encode_names_an_unknown_frame_and_a_missing_signal():
    with pytest.raises(ProtocolError, match="DRIVE_CMD"):
        Transmitter().encode("DRIVE_CMD", {})
    with pytest.raises(ProtocolError, match="TORQUE: signal T_S missing"):
        Transmitter().encode("TORQUE", {"OVERRANGE": 0, "SENSOR_FAULT": 0})


def test_transmitter_counts_its_own_frames_mod_16():
    tx = Transmitter()
    counters = [tx.encode("HEARTBEAT", {"STATE": 0}).data[1] & 0x0F for _ in range(18)]
    assert counters == [*range(16), 0, 1]


@pytest.mark.parametrize("name", REPLY_FRAMES + ("ACT_CMD",))
def test_frames_of_a_sync_cycle_carry_the_cycle_as_counter(name):
    assert Receiver().decode(frame(name, counter=0x1234 & 0x0F)).counter == 4


def test_sync_counter_is_the_low_nibble_of_its_cycle():
    rx = Receiver()
    records = [rx.decode(frame("SYNC", counter=cycle)) for cycle in (0xFFFE, 0xFFFF, 0, 1)]
    assert [r.signals["CYCLE"] for r in records] == [0xFFFE, 0xFFFF, 0, 1]
    assert [r.counter for r in records] == [14, 15, 0, 1]
    assert rx.counts.skipped_counter == 0


# --- Receive rules: each drop kind detected and counted -------------------------------------

@pytest.mark.parametrize("flags", [{"is_remote_frame": True}, {"is_error_frame": True},
                                   {"is_fd": True}])
def test_remote_error_and_fd_frames_are_dropped(flags):
    rx = Receiver()
    good = frame("TORQUE")
    assert rx.decode(can.Message(arbitration_id=good.arbitration_id, is_extended_id=False,
                                 data=good.data, **flags)) is None
    assert rx.counts.bad_frame_type == 1 and rx.counts.dropped() == 1


@pytest.mark.parametrize("arbitration_id, extended", [(0x7FF, False), (0x030, True)])
def test_frames_with_an_id_not_in_the_dbc_are_dropped(arbitration_id, extended):
    rx = Receiver()
    assert rx.decode(can.Message(arbitration_id=arbitration_id, is_extended_id=extended,
                                 data=frame("TORQUE").data)) is None
    assert rx.counts.unknown_id == 1


@pytest.mark.parametrize("length", [0, 4, 6, 8])
def test_frames_of_the_wrong_length_are_dropped(length):
    rx = Receiver()
    data = bytes(frame("TORQUE").data) + bytes(3)
    assert rx.decode(can.Message(arbitration_id=0x030, is_extended_id=False,
                                 data=data[:length])) is None
    assert rx.counts.wrong_length == 1


@pytest.mark.parametrize("bit", range(5 * 8))
def test_any_single_bit_error_is_dropped_as_bad_checksum(bit):
    data = bytearray(frame("TORQUE").data)
    data[bit // 8] ^= 1 << (bit % 8)
    rx = Receiver()
    assert rx.decode(can.Message(arbitration_id=0x030, is_extended_id=False, data=data)) is None
    assert rx.counts.bad_checksum == 1


def test_a_payload_sent_under_another_id_fails_the_checksum():
    rx = Receiver()
    estop = frame("ESTOP_ELSD")
    assert rx.decode(can.Message(arbitration_id=0x002, is_extended_id=False,
                                 data=estop.data)) is None
    assert rx.counts.bad_checksum == 1


def test_a_repeated_counter_is_dropped():
    rx = Receiver()
    assert rx.decode(frame("TORQUE", counter=7)) is not None
    assert rx.decode(frame("TORQUE", counter=7)) is None
    assert rx.counts.repeated_counter == 1 and rx.counts.accepted == 1


def test_a_value_outside_its_dbc_range_is_dropped():
    rx = Receiver()
    raw = 5_000_001    # T_S one step above +500 N.m; 24 bits could carry up to 838 N.m
    assert rx.decode(with_payload("TORQUE", bytes([0x03]) + raw.to_bytes(3, "little"))) is None
    assert rx.counts.out_of_range == 1


def test_an_undefined_enum_value_is_dropped_as_out_of_range():
    rx = Receiver()
    state_3 = 0x03 << 4     # DRIVE_STATUS.STATE at bits 12..13: 3 is not in its VAL_ table
    assert rx.decode(with_payload("DRIVE_STATUS", bytes([state_3 | 1, 0, 0, 0]))) is None
    assert rx.counts.out_of_range == 1


def test_an_estop_whose_source_disagrees_with_its_id_is_dropped():
    rx = Receiver()
    source_2 = 2 << 4
    assert rx.decode(with_payload("ESTOP_ELSD", bytes([source_2 | 1, 0]))) is None
    assert rx.counts.out_of_range == 1


def test_an_estop_with_an_unknown_reason_still_arrives():
    record = Receiver().decode(frame("ESTOP_ELSD", REASON=200))
    assert record is not None and record.signals["REASON"] == 200


def test_estop_counters_are_kept_per_sending_node():
    rx = Receiver()
    assert rx.decode(frame("ESTOP_ELSD", counter=4)) is not None
    assert rx.decode(frame("ESTOP_ACTUATOR", counter=4)) is not None
    assert rx.counts.dropped() == 0


# --- Counter sequence: first frame, skips, wrap, resync -------------------------------------

@pytest.mark.parametrize("counter", [0, 9, 15])
def test_the_first_frame_is_accepted_whatever_its_counter(counter):
    rx = Receiver()
    assert rx.decode(frame("ACT_FB", counter=counter)) is not None
    assert rx.counts.skipped_counter == 0


def test_counter_wraps_from_15_to_0_without_a_skip():
    rx = Receiver()
    assert all(rx.decode(frame("ACT_FB", counter=k % 16)) for k in range(40))
    assert rx.counts.accepted == 40 and rx.counts.skipped_counter == 0


def test_a_skipped_counter_is_counted_and_the_fresh_frame_accepted():
    rx = Receiver()
    rx.decode(frame("TORQUE", counter=3))
    record = rx.decode(frame("TORQUE", counter=5))      # frame 4 was lost
    assert record is not None and record.counter == 5
    assert rx.counts.skipped_counter == 1 and rx.counts.dropped() == 0


def test_the_stream_resyncs_after_a_gap_so_one_loss_costs_one_frame():
    rx = Receiver()
    sent = [k % 16 for k in range(30) if k not in (10, 11, 12)]
    accepted = [rx.decode(frame("DRIVE_STATUS", counter=c)) is not None for c in sent]
    assert all(accepted)
    assert rx.counts.skipped_counter == 1


def test_a_sender_restart_that_repeats_the_last_counter_costs_one_frame():
    rx = Receiver()
    for counter in (0, 1, 2, 3):
        rx.decode(frame("TORQUE", counter=counter))
    after_restart = [rx.decode(frame("TORQUE", counter=c)) is not None for c in (3, 4, 5)]
    assert after_restart == [False, True, True]


def test_a_frame_dropped_for_range_still_advances_the_sequence():
    rx = Receiver()
    rx.decode(frame("TORQUE", counter=1))
    rx.decode(with_payload("TORQUE", bytes([0x02]) + (6_000_000).to_bytes(3, "little")))
    assert rx.decode(frame("TORQUE", counter=3)) is not None
    assert rx.counts.out_of_range == 1 and rx.counts.skipped_counter == 0


# --- Never raises ---------------------------------------------------------------------------

frames = st.builds(
    can.Message,
    arbitration_id=st.one_of(st.sampled_from(sorted(PROTOCOL.by_id)), st.integers(0, 2**29 - 1)),
    is_extended_id=st.booleans(), is_remote_frame=st.booleans(), is_error_frame=st.booleans(),
    is_fd=st.booleans(), data=st.binary(max_size=64), dlc=st.integers(0, 64),
    check=st.just(False))


@settings(max_examples=500)
@given(st.lists(frames, max_size=20))
def test_receiver_never_raises_and_counts_every_frame(messages):
    rx = Receiver()
    for msg in messages:
        assert rx.decode(msg) is None or msg.arbitration_id in PROTOCOL.by_id
    assert rx.counts.accepted + rx.counts.dropped() == len(messages)


@settings(max_examples=300)
@given(st.sampled_from(sorted(PROTOCOL.by_id)), st.binary(min_size=1, max_size=7))
def test_any_payload_with_a_valid_crc_decodes_or_counts_out_of_range(frame_id, payload):
    spec = PROTOCOL.by_id[frame_id]
    payload = (payload * 8)[:spec.length - 1]
    rx = Receiver()
    record = rx.decode(with_payload(spec.name, payload))
    assert (record is not None) != (rx.counts.out_of_range == 1)


# --- Bus load -------------------------------------------------------------------------------

@pytest.mark.parametrize("dlc, bits", [(0, 55), (1, 65), (2, 75), (5, 105), (8, 135)])
def test_worst_case_frame_bits(dlc, bits):
    assert frame_bits_worst_case(dlc) == bits


def test_bus_load_at_1khz_on_1_mbit_is_within_the_design_limit():
    assert utilisation(PROTOCOL, 1000.0, 1e6) <= DESIGN_LIMIT


def test_bus_load_counts_every_frame_of_a_control_period_from_the_dbc():
    per_period = {f.name for f in frame_loads(PROTOCOL, 1000.0) if f.trigger == "SYNC"}
    assert per_period == {"ACT_CMD", "SYNC", *REPLY_FRAMES}


def test_the_bus_not_the_software_limits_the_control_rate_below_5khz():
    assert 1000.0 < max_control_rate(PROTOCOL, 1e6) < 5000.0
    assert utilisation(PROTOCOL, 5000.0, 1e6) > 1.0
