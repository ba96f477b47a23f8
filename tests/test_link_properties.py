"""Both link decoders, Python's and C's, on streams hypothesis makes and breaks: random bytes, flipped bits,
bytes inserted and deleted, frames truncated and run together, numbers duplicated and reordered, lengths that
lie, unknown types, a wrong protocol version. Neither raises, both give the same verdict on every frame, neither
accepts a corrupted frame, both resynchronise at the next delimiter, neither holds more than
MAX_ENCODED bytes, and every verdict is counted in the statistics."""

from __future__ import annotations

import struct
from collections import Counter

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tinydrive.link import (MAX_ENCODED, MAX_PAYLOAD, REASONS, Ack, Command, ControllerStatus, Decoder, Error, GetStatus,
                            Heartbeat, Line, ModelBegin, ModelChunk, ModelEnd, Nack, Prediction, Rollback, Sample,
                            Status, encode)
from tinydrive.link.codec import HEADER, cobs_encode, crc32
from tinydrive.link.messages import LINE_CAMERAS, MESSAGE_TYPES, payload_range
from tinydrive.link.native import CDecoder

PROPERTY = settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])

u8, u16, u32 = st.integers(0, 255), st.integers(0, 65535), st.integers(0, 2**32 - 1)
f32 = st.floats(width=32, allow_nan=False, allow_infinity=False)
state = st.integers(0, 6)
pixels = st.binary(min_size=143, max_size=143)
messages = st.one_of(
    st.builds(Line, frame_id=u32, camera=st.sampled_from(LINE_CAMERAS), exposure_ms=f32, pixels=pixels),
    st.builds(Prediction, frame_id=u32, model_version=u32, state=state,
              logits=st.tuples(*[st.integers(-128, 127)] * 7)),
    st.builds(Command, frame_id=u32, steering_deg=f32, speed_m_s=f32, exposure_ms=f32, aim_px=f32, state=state,
              aim_known=st.integers(0, 1)),
    st.builds(Sample, frame_id=u32, car=u8, expert_state=state, student_state=state,
              truth=st.one_of(state, st.just(255)), driver=st.integers(0, 1), exposure_ms=f32,
              expert_exposure_ms=f32, light_dn_per_ms=f32, confidence=f32, pixels=pixels),
    st.builds(ModelBegin, version=st.integers(1, 2**32 - 1), size=u32, image_crc=u32,
              chunk_bytes=st.integers(1, 244)),
    st.builds(ModelChunk, version=u32, offset=u32, chunk_crc=u32, data=st.binary(min_size=1, max_size=244)),
    st.builds(ModelEnd, version=u32, size=u32, image_crc=u32),
    st.builds(Rollback, version=u32), st.just(GetStatus()),
    st.builds(Ack, of_type=u8, of_seq=u16, value=u32),
    st.builds(Nack, of_type=u8, of_seq=u16, reason=u8, value=u32),
    st.builds(Status, active_slot=st.sampled_from((0, 1, 255)), update_state=u8, active_version=u32,
              other_version=u32, lines=u32, predictions=u32, frames_ok=u32, frames_rejected=u32, updates=u32,
              uptime_ms=u32),
    st.builds(ControllerStatus, lines=u32, predictions=u32, frames_lost=u32, predictions_late=u32, samples=u32,
              relayed=u32, uptime_ms=u32, frames_ok=u32, rejected=st.tuples(*[u32] * len(REASONS))),
    st.builds(Heartbeat, uptime_ms=u32),
    st.builds(Error, code=u8, text=st.text(st.characters(min_codepoint=0x20, max_codepoint=0x7E), max_size=64)),
)


def _raw_frame(version: int, kind: int, seq: int, payload: bytes, length: int) -> bytes:
    """A frame with a good CRC around whatever header it is given."""
    body = HEADER.pack(version, kind, seq, length) + payload
    return cobs_encode(body + struct.pack("<I", crc32(body))) + b"\x00"


def _mutate(frame: bytes, how: str, draw) -> bytes:
    """``frame`` broken ``how`` (any result: the delimiter too may be hit)."""
    data = bytearray(frame)
    if how == "flip":
        for _ in range(draw(st.integers(1, 4))):
            data[draw(st.integers(0, len(data) - 1))] ^= 1 << draw(st.integers(0, 7))
    elif how == "insert":
        data.insert(draw(st.integers(0, len(data))), draw(u8))
    elif how == "delete":
        del data[draw(st.integers(0, len(data) - 1))]
    elif how == "truncate":
        data = data[:draw(st.integers(0, len(data) - 1))] + b"\x00"
    elif how == "glue":  # its delimiter lost: it runs into the next frame
        data = data[:-1]
    return bytes(data)


@st.composite
def traffic(draw):
    """A stream of frames, some sent intact and some broken, and every (seq, frame) a sender made for it (a frame
    whose bytes were broken counts: if the decoder gets its very message back, nothing was corrupted)."""
    stream = bytearray()
    sent: set[tuple[int, bytes]] = set()
    seq = draw(u16)
    for _ in range(draw(st.integers(1, 12))):
        message = draw(messages)
        seq = draw(st.one_of(st.just((seq + 1) % 65536), st.just(seq), st.just((seq - 1) % 65536), u16))
        how = draw(st.sampled_from(("intact", "intact", "intact", "flip", "insert", "delete", "truncate", "glue",
                                    "version", "type", "length", "garbage", "oversized")))
        if how not in ("version", "type", "length", "garbage", "oversized"):
            sent.add((seq, encode(message, seq)))
        if how == "intact":
            stream += encode(message, seq)
        elif how == "version":
            payload = message.payload()
            stream += _raw_frame(draw(u8.filter(lambda v: v != 1)), message.TYPE, seq, payload, len(payload))
        elif how == "type":
            payload = message.payload()
            stream += _raw_frame(1, draw(u8.filter(lambda t: t not in MESSAGE_TYPES)), seq, payload, len(payload))
        elif how == "length":
            payload = message.payload()
            stream += _raw_frame(1, message.TYPE, seq, payload, draw(u16.filter(lambda n: n != len(payload))))
        elif how == "garbage":
            stream += draw(st.binary(max_size=300))
        elif how == "oversized":
            stream += draw(st.binary(min_size=MAX_ENCODED + 1, max_size=3000)).replace(b"\x00", b"\x01")
        else:
            stream += _mutate(encode(message, seq), how, draw)
    return bytes(stream), sent


@st.composite
def chunked(draw, data: bytes):
    """``data`` cut into chunks at places hypothesis picks."""
    cuts = sorted(set(draw(st.lists(st.integers(0, len(data)), max_size=8))))
    bounds = [0, *cuts, len(data)]
    return [data[a:b] for a, b in zip(bounds, bounds[1:])]


def _run_both(chunks: list[bytes]):
    """Both decoders over the same chunks; checks the memory bound after every chunk. Returns both, and the
    frames each accepted."""
    python, c = Decoder(), CDecoder()
    python.verdicts, c.verdicts = [], []
    python_frames, c_frames = [], []
    for chunk in chunks:
        python_frames += python.feed_frames(chunk)
        c_frames += c.feed_frames(chunk)
        assert len(python._buffer) <= MAX_ENCODED
        assert c.buffered <= MAX_ENCODED
    return python, c, python_frames, c_frames


def _counted(decoder) -> None:
    """The decoder's statistics are exactly the tally of its verdicts."""
    tally = Counter(decoder.verdicts)
    stats = decoder.stats
    assert stats.rejected == {reason: tally[reason] for reason in REASONS}
    assert stats.empty == tally["empty"]
    assert stats.by_type == {name: n for name, n in tally.items() if name not in REASONS and name != "empty"}
    assert stats.accepted == sum(stats.by_type.values())


@PROPERTY
@given(st.binary(max_size=2000).flatmap(lambda data: chunked(data)))
def test_random_bytes_in_any_chunks_get_the_same_verdicts_from_both_decoders_and_every_one_is_counted(chunks):
    python, c, python_frames, c_frames = _run_both(chunks)
    assert c.verdicts == python.verdicts
    assert c.stats == python.stats
    assert c_frames == python_frames
    _counted(python)
    _counted(c)


@PROPERTY
@given(traffic().flatmap(lambda sent: st.tuples(st.just(sent[1]), chunked(sent[0]))))
def test_broken_traffic_gets_the_same_verdicts_from_both_decoders_and_no_corrupted_frame_is_accepted(case):
    sent, chunks = case
    python, c, python_frames, c_frames = _run_both(chunks)
    assert c.verdicts == python.verdicts
    assert c.stats == python.stats
    assert c_frames == python_frames
    for frame in python_frames:  # no corrupted frame accepted: a sender made this very message with this number
        assert (frame.seq, encode(frame.message, frame.seq)) in sent
    _counted(python)
    _counted(c)


@PROPERTY
@given(st.binary(max_size=4000), messages)
def test_after_any_garbage_and_a_delimiter_the_next_intact_frame_is_decoded_by_both(garbage, message):
    frame = encode(message, 0)  # 0: a sender's first frame, accepted whatever came before
    for decoder in (Decoder(), CDecoder()):
        decoder.verdicts = []
        decoder.feed(garbage + b"\x00")
        assert decoder.feed(frame) == [message]
        assert decoder.verdicts[-1] == message.NAME


@PROPERTY
@given(messages, st.integers(0, 65535), st.sampled_from(("version", "type", "length", "too_long")), st.data())
def test_a_frame_with_a_wrong_version_an_unknown_type_a_lying_length_or_no_end_is_refused_for_that_reason(
        message, seq, fault, data):
    payload = message.payload()
    if fault == "version":
        frame = _raw_frame(data.draw(u8.filter(lambda v: v != 1)), message.TYPE, seq, payload, len(payload))
    elif fault == "type":
        frame = _raw_frame(1, data.draw(u8.filter(lambda t: t not in MESSAGE_TYPES)), seq, payload, len(payload))
    elif fault == "length":
        frame = _raw_frame(1, message.TYPE, seq, payload, data.draw(u16.filter(lambda n: n != len(payload))))
    else:
        frame = encode(message, seq)[:-1] * (MAX_ENCODED // (len(encode(message, seq)) - 1) + 1) + b"\x00"
    for decoder in (Decoder(), CDecoder()):
        decoder.verdicts = []
        assert decoder.feed(frame) == []
        assert decoder.verdicts == [fault]
        assert decoder.stats.rejected[fault] == 1


@PROPERTY
@given(st.lists(st.one_of(u16, st.sampled_from((0, 1, 2, 32767, 32768, 32769, 65534, 65535))), max_size=40))
def test_duplicated_and_reordered_sequence_numbers_get_the_same_verdicts_and_losses_from_both_decoders(numbers):
    heartbeat = Heartbeat(uptime_ms=1)
    stream = b"".join(encode(heartbeat, seq) for seq in numbers)
    python, c, python_frames, c_frames = _run_both([stream])
    assert c.verdicts == python.verdicts
    assert c.stats == python.stats  # lost and restarts too
    assert [f.seq for f in c_frames] == [f.seq for f in python_frames]
    accepted = [f.seq for f in python_frames]
    assert all(b != a or b == 0 for a, b in zip(accepted, accepted[1:]))  # never the same number twice in a row
    _counted(python)


@PROPERTY
@given(st.sampled_from(sorted(MESSAGE_TYPES)), st.integers(0, 65535), st.data())
def test_any_payload_under_a_good_crc_gets_the_same_verdict_from_both_decoders(kind, seq, data):
    low, high = payload_range(MESSAGE_TYPES[kind])
    payload = data.draw(st.one_of(st.binary(min_size=low, max_size=high), st.binary(max_size=MAX_PAYLOAD)))
    frame = _raw_frame(1, kind, seq, payload, len(payload))
    python, c, python_frames, c_frames = _run_both([frame])
    assert c.verdicts == python.verdicts and len(python.verdicts) == 1
    assert c_frames == python_frames


@PROPERTY
@given(st.integers(MAX_ENCODED - 4, MAX_ENCODED + 4), st.binary(min_size=MAX_ENCODED + 4, max_size=MAX_ENCODED + 4))
def test_a_run_without_a_delimiter_is_too_long_exactly_when_it_is_over_max_encoded_bytes(length, filler):
    run = filler[:length].replace(b"\x00", b"\x01") + b"\x00"
    python, c, _, _ = _run_both([run])
    assert c.verdicts == python.verdicts
    assert (python.verdicts == ["too_long"]) == (length > MAX_ENCODED)
