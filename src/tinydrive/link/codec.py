"""Frames on the wire: COBS framing, a 6-byte header, CRC-32; the encoder and the byte-stream decoder.

A frame is ``COBS(header + payload + crc) 0x00``::

    header  version u8 (= 1) | type u8 | seq u16 | length u16     (little-endian, 6 bytes)
    payload length bytes (0-256), the message's layout (tinydrive.link.messages)
    crc     CRC-32/ISO-HDLC of header + payload, u32 little-endian
            (poly 0x04C11DB7 reflected, init 0xFFFFFFFF, refin/refout, xorout 0xFFFFFFFF;
             check value of b"123456789": 0xCBF43926)

COBS (Cheshire and Baker, IEEE/ACM Trans. Networking 7(2), 1999) removes
every 0x00 from the frame, so 0x00 delimits frames and a receiver
resynchronises at the next one whatever it received before. The decoder
checks a delimited frame in a fixed order and counts the first failure under
its reason (:data:`REASONS`); ``docs/link.md`` specifies each step, and
``link.c`` follows the same order so that both decoders give the same
verdict on any byte stream.

Sequence numbers count 0, 1, ..., 65535, 1, 2, ...: 0 is sent only as a
sender's first frame after it starts (the receiver then forgets the previous
numbering and counts a ``restart``); a frame whose number is the last one
accepted is a ``duplicate``, one that is behind it (by less than half the
cycle) is ``stale``; a jump forward is accepted and the frames skipped are
counted as ``lost``.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass, field

from tinydrive.errors import LinkError
from tinydrive.link.messages import MESSAGE_TYPES, REASONS, Message, PayloadError

PROTOCOL_VERSION = 1
HEADER = struct.Struct("<BBHH")
HEADER_BYTES = HEADER.size
CRC_BYTES = 4
MAX_PAYLOAD = 256
#: The longest frame before COBS (header, payload, CRC).
MAX_RAW = HEADER_BYTES + MAX_PAYLOAD + CRC_BYTES
#: The longest COBS-encoded frame, without its delimiter: one code byte per 254 data bytes started.
MAX_ENCODED = MAX_RAW + (MAX_RAW + 253) // 254
#: The CRC-32 of the ASCII bytes "123456789" (the catalogue's check value of CRC-32/ISO-HDLC).
CRC_CHECK = 0xCBF43926
# REASONS (why a frame was refused, in the order the decoder checks) is defined with the messages, since
# CONTROLLER_STATUS counts by it; it is this module's too.
SEQ_CYCLE = 65536


def crc32(data: bytes, crc: int = 0) -> int:
    """CRC-32/ISO-HDLC of ``data`` (zlib's; continue a running CRC with ``crc``)."""
    return zlib.crc32(data, crc) & 0xFFFFFFFF


def cobs_encode(data: bytes) -> bytes:
    """``data`` with every 0x00 removed by consistent-overhead byte stuffing (no delimiter added)."""
    out = bytearray()
    block = bytearray()
    for byte in data:
        if byte == 0:
            out.append(len(block) + 1)
            out += block
            block.clear()
        else:
            block.append(byte)
            if len(block) == 254:
                out.append(255)
                out += block
                block.clear()
    out.append(len(block) + 1)
    out += block
    return bytes(out)


def cobs_decode(data: bytes) -> bytes | None:
    """The bytes ``data`` encodes, or None if it is not a valid COBS encoding (a 0x00, a block cut short)."""
    out = bytearray()
    i, n = 0, len(data)
    while i < n:
        code = data[i]
        if code == 0 or i + code > n:
            return None
        block = data[i + 1:i + code]
        if 0 in block:
            return None
        out += block
        i += code
        if code < 255 and i < n:
            out.append(0)
    return bytes(out)


def next_seq(seq: int) -> int:
    """The sequence number after ``seq`` (0 is never reused: 65535 is followed by 1)."""
    return seq + 1 if seq < SEQ_CYCLE - 1 else 1


def encode(message: Message, seq: int = 0) -> bytes:
    """One whole frame carrying ``message`` with sequence number ``seq``, delimiter included.

    Raises:
        LinkError: a field out of its message's range (named), or ``seq`` outside 0-65535.
    """
    if not 0 <= seq < SEQ_CYCLE:
        raise LinkError(f"sequence number {seq}: expected 0-{SEQ_CYCLE - 1}")
    try:
        message.check_integers()
        message.check()
        payload = message.payload()
    except (PayloadError, struct.error, UnicodeEncodeError, OverflowError) as exc:
        raise LinkError(f"cannot encode {message.NAME}: {exc}") from None
    if len(payload) > MAX_PAYLOAD:  # pragma: no cover - the layouts keep under it
        raise LinkError(f"{message.NAME}: {len(payload)} payload bytes, over {MAX_PAYLOAD}")
    body = HEADER.pack(PROTOCOL_VERSION, message.TYPE, seq, len(payload)) + payload
    return cobs_encode(body + struct.pack("<I", crc32(body))) + b"\x00"


class Encoder:
    """Numbers the frames of one sender: 0 first, then 1, 2, ... (65535 is followed by 1)."""

    def __init__(self) -> None:
        self.seq = 0
        self._started = False

    def restart(self) -> None:
        """Number the next frame 0 again, as after a restart (the receiver forgets the previous numbering)."""
        self.seq, self._started = 0, False

    def encode(self, message: Message) -> bytes:
        """The next frame of this sender (see :func:`encode`)."""
        if self._started:
            self.seq = next_seq(self.seq)
        self._started = True
        return encode(message, self.seq)


@dataclass
class LinkStats:
    """What a decoder has seen: frames accepted (in all and per type name), rejected per reason, empty
    frames, frames lost (sequence jumps), sender restarts, bytes fed."""

    accepted: int = 0
    by_type: dict[str, int] = field(default_factory=dict)
    rejected: dict[str, int] = field(default_factory=lambda: {reason: 0 for reason in REASONS})
    empty: int = 0
    lost: int = 0
    restarts: int = 0
    bytes: int = 0

    @property
    def rejected_total(self) -> int:
        """Frames refused, whatever the reason."""
        return sum(self.rejected.values())

    def to_json(self) -> dict:
        """Every counter, JSON-ready."""
        return {"accepted": self.accepted, "by_type": dict(self.by_type), "rejected": dict(self.rejected),
                "rejected_total": self.rejected_total, "empty": self.empty, "lost": self.lost,
                "restarts": self.restarts, "bytes": self.bytes}


@dataclass(frozen=True)
class Frame:
    """An accepted frame: its sequence number and message."""

    seq: int
    message: Message


class Decoder:
    """Turns any chunking of a byte stream into messages; bad frames are counted, never raised.

    Memory is bounded: at most :data:`MAX_ENCODED` bytes are buffered; a longer run without a delimiter
    is dropped as it arrives and counted once (``too_long``) at the delimiter that ends it.

    >>> from tinydrive.link import Decoder, Heartbeat, encode
    >>> Decoder().feed(encode(Heartbeat(uptime_ms=5)) + b"junk")
    [Heartbeat(uptime_ms=5)]
    """

    def __init__(self) -> None:
        self.stats = LinkStats()
        self.last_seq: int | None = None
        #: the verdict on every delimited frame, in order: a message type's name, a reason, or "empty"
        self.verdicts: list[str] | None = None
        self._buffer = bytearray()
        self._overflow = False

    def feed(self, data: bytes) -> list[Message]:
        """The messages completed by ``data`` (any chunk of the stream), in order."""
        return [frame.message for frame in self.feed_frames(data)]

    def feed_frames(self, data: bytes) -> list[Frame]:
        """As :meth:`feed`, with each message's sequence number."""
        out: list[Frame] = []
        self.stats.bytes += len(data)
        start = 0
        while True:
            end = data.find(0, start)
            chunk = data[start:] if end < 0 else data[start:end]
            if not self._overflow:
                self._buffer += chunk[:MAX_ENCODED + 1 - len(self._buffer)]  # never more than one byte over
                if len(self._buffer) > MAX_ENCODED:
                    self._buffer.clear()
                    self._overflow = True
            if end < 0:
                return out
            frame = self._frame()
            if frame is not None:
                out.append(frame)
            start = end + 1

    def _frame(self) -> Frame | None:
        encoded, overflow = bytes(self._buffer), self._overflow
        self._buffer.clear()
        self._overflow = False
        if overflow:
            return self._reject("too_long")
        if not encoded:
            self.stats.empty += 1
            self._verdict("empty")
            return None
        raw = cobs_decode(encoded)
        if raw is None:
            return self._reject("cobs")
        if len(raw) < HEADER_BYTES + CRC_BYTES:
            return self._reject("short")
        body, crc = raw[:-CRC_BYTES], struct.unpack("<I", raw[-CRC_BYTES:])[0]
        if crc32(body) != crc:
            return self._reject("crc")
        version, kind, seq, length = HEADER.unpack_from(body)
        if version != PROTOCOL_VERSION:
            return self._reject("version")
        if length != len(body) - HEADER_BYTES:
            return self._reject("length")
        cls = MESSAGE_TYPES.get(kind)
        if cls is None:
            return self._reject("type")
        try:
            message = cls.from_payload(body[HEADER_BYTES:])
        except PayloadError:
            return self._reject("payload")
        reason = self._sequence(seq)
        if reason:
            return self._reject(reason)
        self.stats.accepted += 1
        self.stats.by_type[cls.NAME] = self.stats.by_type.get(cls.NAME, 0) + 1
        self._verdict(cls.NAME)
        return Frame(seq, message)

    def _sequence(self, seq: int) -> str | None:
        last = self.last_seq
        if seq == 0 or last is None:
            if seq == 0 and last is not None:
                self.stats.restarts += 1
            self.last_seq = seq
            return None
        step = (seq - last) % SEQ_CYCLE
        if step and step < SEQ_CYCLE // 2 and seq < last:
            step -= 1  # the sender's numbers skipped 0 on the way round
        if step == 0:
            return "duplicate"
        if step >= SEQ_CYCLE // 2:
            return "stale"
        self.stats.lost += step - 1
        self.last_seq = seq
        return None

    def _reject(self, reason: str) -> None:
        self.stats.rejected[reason] += 1
        self._verdict(reason)
        return None

    def _verdict(self, verdict: str) -> None:
        if self.verdicts is not None:
            self.verdicts.append(verdict)


__all__ = ["CRC_CHECK", "Decoder", "Encoder", "Frame", "HEADER_BYTES", "LinkStats", "MAX_ENCODED", "MAX_PAYLOAD",
           "MAX_RAW", "PROTOCOL_VERSION", "REASONS", "cobs_decode", "cobs_encode", "crc32", "encode", "next_seq"]
