"""elsd/rings.py over a buffer two sides share: what one side pushes the other drains, a full ring
drops and counts, a detached ring lets go of the buffer. (SampleRing alone, private:
tests/test_telemetry.py.)"""
from __future__ import annotations

import can
import numpy as np
import pytest

from elsd.rings import FrameRing, SampleRing

CHANNELS = ("a", "b", "c")


def shared_rows(capacity: int = 4, offset: int = 16):
    buffer = bytearray(offset + SampleRing.nbytes(len(CHANNELS), capacity))
    producer = SampleRing(CHANNELS, capacity, buffer, offset)
    consumer = SampleRing(CHANNELS, capacity, buffer, offset, attach=True)
    return buffer, producer, consumer


def test_an_attached_sample_ring_drains_what_the_producer_pushed():
    _, producer, consumer = shared_rows()
    for k in range(3):
        assert producer.push((k, 2 * k, 3 * k))
    assert consumer.published == 3
    assert consumer.drain().tolist() == [[k, 2 * k, 3 * k] for k in range(3)]
    assert producer.consumed == 3, "the consumer's progress frees the producer's slots"


def test_a_full_shared_ring_drops_and_counts_on_both_sides():
    _, producer, consumer = shared_rows(capacity=4)
    accepted = [producer.push((k, 0, 0)) for k in range(6)]
    assert accepted == [True] * 4 + [False] * 2
    assert producer.dropped == consumer.dropped == 2
    assert consumer.drain()[:, 0].tolist() == [0, 1, 2, 3]
    assert producer.push((9, 0, 0))


def test_attaching_keeps_what_is_in_the_buffer_and_a_new_ring_clears_it():
    buffer, producer, _ = shared_rows()
    producer.push((1, 1, 1))
    assert SampleRing(CHANNELS, 4, buffer, 16, attach=True).published == 1
    assert SampleRing(CHANNELS, 4, buffer, 16).published == 0


def test_the_ring_stays_inside_its_region():
    buffer, producer, _ = shared_rows(capacity=2, offset=16)
    buffer[:16] = b"\xab" * 16
    for k in range(5):
        producer.push((k, k, k))
    assert buffer[:16] == b"\xab" * 16
    with pytest.raises(ValueError):
        SampleRing(CHANNELS, 4, bytearray(SampleRing.nbytes(len(CHANNELS), 4) - 8))


def test_a_detached_ring_lets_go_of_the_buffer_and_keeps_its_counters():
    segment = memoryview(bytearray(SampleRing.nbytes(len(CHANNELS), 4)))
    ring = SampleRing(CHANNELS, 4, segment)
    ring.push((1, 2, 3))
    ring.detach()
    segment.release()                       # raises BufferError while a view is held
    assert ring.published == 1 and ring.push((4, 5, 6)) and ring.published == 2


def frames() -> list[can.Message]:
    return [
        can.Message(timestamp=1.5, arbitration_id=0x20, is_extended_id=False, data=b"\x01\x02", is_rx=False),
        can.Message(timestamp=1.6, arbitration_id=0x1ABCDE01, is_extended_id=True, data=bytes(range(8)), is_rx=True),
        can.Message(timestamp=1.7, arbitration_id=0x321, is_extended_id=False, is_remote_frame=True, dlc=4, is_rx=True),
        can.Message(timestamp=1.8, arbitration_id=0x7FF, is_extended_id=False, is_error_frame=True, data=b"", is_rx=True),
    ]


def test_a_frame_ring_hands_every_field_of_a_classic_frame_over():
    buffer = bytearray(FrameRing.nbytes(8))
    producer, consumer = FrameRing(8, buffer), FrameRing(8, buffer, attach=True)
    for msg in frames():
        producer.record(msg)
    got = consumer.drain()
    assert consumer.drain() == []
    for sent, received in zip(frames(), got, strict=True):
        assert sent.equals(received, timestamp_delta=0.0), (sent, received)
        assert received.is_rx == sent.is_rx


def test_a_full_frame_ring_drops_and_counts_without_waiting():
    ring = FrameRing(2)
    for msg in frames():
        ring.record(msg)
    assert (ring.published, ring.dropped) == (2, 2)
    assert [m.arbitration_id for m in ring.drain()] == [0x20, 0x1ABCDE01]


def test_a_ring_needs_two_entries():
    with pytest.raises(ValueError, match="at least 2"):
        SampleRing(CHANNELS, 1)
    with pytest.raises(ValueError, match="at least 2"):
        FrameRing(1)


def test_rows_start_as_nan_so_every_page_is_written_before_the_loop_runs():
    ring = SampleRing(CHANNELS, 4, bytearray(SampleRing.nbytes(len(CHANNELS), 4)))
    assert np.isnan(ring._rows).all()


def test_a_frame_ring_hands_a_can_fd_frame_over_with_its_flags_and_64_bytes():
    ring = FrameRing(4)
    sent = can.Message(timestamp=2.0, arbitration_id=0x456, is_extended_id=False, is_fd=True,
                       bitrate_switch=True, error_state_indicator=True, data=bytes(range(64)), is_rx=False)
    ring.record(sent)
    [received] = ring.drain()
    assert sent.equals(received, timestamp_delta=0.0) and received.error_state_indicator
