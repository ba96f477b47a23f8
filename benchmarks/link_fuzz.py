"""A million random and mutated frames through both link decoders: no corrupted accept, the same verdicts.

Usage: python benchmarks/link_fuzz.py [--frames 1000000] [--seed 21] [--block 20000]

The stream is made of "frames sent", each one of: an intact frame (a random
message of any type from a seeded pool, its sequence number moving on),
one with bits flipped, a byte inserted or deleted, cut short, run into the
next one (its delimiter lost), resent (a duplicate), sent with an older
number (stale), a restart or a jump (lost frames); well-framed with a good
CRC around a wrong version, an unknown type, a lying length, a payload byte
set to a field's edge value or a payload of the wrong size; random bytes;
runs over the maximum frame length; idle delimiters. It is fed block by block
(each block ends on a delimiter) to the Python decoder
(:class:`tinydrive.link.codec.Decoder`, the reference) and to the C decoder
through its batch entry point (:meth:`tinydrive.link.native.CDecoder.feed_codes`).

A corrupted accept is an accepted (sequence number, message) that no sender
made: for Python the decoded message's payload is looked up exactly; for C,
the CRC-32 of the frame the C encoder makes again of each accepted message
must be the CRC-32 of the frame sent for the message Python accepted at the
same place. Exit status 1 if there is a corrupted accept or the two
decoders' verdicts or statistics differ anywhere.
"""

from __future__ import annotations

import argparse
import random
import struct
import sys
import time
import zlib
from collections import Counter

import numpy as np

from tinydrive.link import (MAX_ENCODED, REASONS, Ack, Command, ControllerStatus, Decoder, Error, GetStatus, Heartbeat,
                            Line, ModelBegin, ModelChunk, ModelEnd, Nack, Prediction, Rollback, Sample, Status)
from tinydrive.link.messages import LINE_CAMERAS, MESSAGE_TYPES
from tinydrive.link.native import VERDICT_NAMES, CDecoder

HEADER = struct.Struct("<BBHH")
#: What a frame sent may be, and how often (weights).
KINDS = {"intact": 34, "flip": 10, "insert": 5, "delete": 5, "truncate": 5, "glue": 5, "duplicate": 5, "stale": 4,
         "restart": 1, "jump": 3, "version": 3, "type": 3, "length": 3, "edge": 6, "size": 3, "garbage": 3,
         "oversized": 1, "idle": 1}
EDGES = (0, 1, 2, 6, 7, 0x1F, 0x20, 0x3F, 0x40, 0x41, 0x42, 0x7E, 0x7F, 0x80, 0x81, 0xC1, 0xC2, 0xF4, 0xF5, 0xFE,
         0xFF)
UNKNOWN_TYPES = tuple(t for t in range(256) if t not in MESSAGE_TYPES)


def cobs(data: bytes) -> bytes:
    """COBS as :func:`tinydrive.link.codec.cobs_encode` (the same bytes), a block at a time."""
    out = bytearray()
    for part in data.split(b"\x00"):
        while len(part) >= 254:
            out.append(255)
            out += part[:254]
            part = part[254:]
        out.append(len(part) + 1)
        out += part
    return bytes(out)


def frame(kind: int, seq: int, payload: bytes, version: int = 1, length: int | None = None) -> bytes:
    body = HEADER.pack(version, kind, seq, len(payload) if length is None else length) + payload
    return cobs(body + struct.pack("<I", zlib.crc32(body))) + b"\x00"


def message_pool(rng: random.Random, size: int) -> list:
    """``size`` random valid messages, PREDICTION and LINE the most common (as on the car)."""
    def u32():
        return rng.getrandbits(32)

    def f32():
        return struct.unpack("<f", struct.pack("<f", rng.uniform(-1e4, 1e4) * rng.choice((1e-6, 1e-2, 1, 1e3))))[0]

    def pixels():
        return rng.randbytes(143)

    makers = [
        (6, lambda: Prediction(frame_id=u32(), model_version=u32(), state=rng.randrange(7),
                               logits=tuple(rng.randrange(-128, 128) for _ in range(7)))),
        (4, lambda: Line(frame_id=u32(), camera=rng.choice(LINE_CAMERAS), exposure_ms=f32(), pixels=pixels())),
        (3, lambda: Command(frame_id=u32(), steering_deg=f32(), speed_m_s=f32(), exposure_ms=f32(), aim_px=f32(),
                            state=rng.randrange(7), aim_known=rng.randrange(2))),
        (2, lambda: Sample(frame_id=u32(), car=rng.randrange(256), expert_state=rng.randrange(7),
                           student_state=rng.randrange(7), truth=rng.choice((*range(7), 255)),
                           driver=rng.randrange(2), exposure_ms=f32(), expert_exposure_ms=f32(),
                           light_dn_per_ms=f32(), confidence=f32(), pixels=pixels())),
        (1, lambda: ModelBegin(version=u32() or 1, size=u32(), image_crc=u32(), chunk_bytes=rng.randrange(1, 245))),
        (2, lambda: ModelChunk(version=u32(), offset=u32(), chunk_crc=u32(),
                               data=rng.randbytes(rng.randrange(1, 245)))),
        (1, lambda: ModelEnd(version=u32(), size=u32(), image_crc=u32())),
        (1, lambda: Rollback(version=u32())), (1, lambda: GetStatus()),
        (1, lambda: Ack(of_type=rng.randrange(256), of_seq=rng.randrange(65536), value=u32())),
        (1, lambda: Nack(of_type=rng.randrange(256), of_seq=rng.randrange(65536), reason=rng.randrange(256),
                         value=u32())),
        (1, lambda: Status(rng.choice((0, 1, 255)), rng.randrange(256), *(u32() for _ in range(8)))),
        (1, lambda: ControllerStatus(*(u32() for _ in range(8)), rejected=tuple(u32() for _ in REASONS))),
        (1, lambda: Heartbeat(uptime_ms=u32())),
        (1, lambda: Error(code=rng.randrange(256),
                          text="".join(chr(rng.randrange(0x20, 0x7F)) for _ in range(rng.randrange(65))))),
    ]
    weights = [w for w, _ in makers]
    return [rng.choices(makers, weights)[0][1]() for _ in range(size)]


class Sender:
    """Makes the stream: frames sent of every kind, and the (seq, type, payload) -> CRC-32 of each frame a sender
    made (a good-CRC frame counts: its bytes are what was put on the wire)."""

    def __init__(self, rng: random.Random, pool: list) -> None:
        self.rng = rng
        self.pool = [(m.TYPE, m.payload()) for m in pool]
        self.seq = 0
        self.last = frame(*self._next())
        self.kinds = list(KINDS)
        self.weights = list(KINDS.values())

    def _next(self) -> tuple[int, int, bytes]:
        kind, payload = self.rng.choice(self.pool)
        self.seq = self.seq + 1 if self.seq < 65535 else 1
        return kind, self.seq, payload

    def block(self, count: int) -> tuple[bytes, dict, Counter]:
        rng, out, made, kinds = self.rng, bytearray(), {}, Counter()
        for how in rng.choices(self.kinds, self.weights, k=count):
            kinds[how] += 1
            if how in ("garbage", "oversized", "idle"):
                if how == "idle":
                    out += b"\x00"
                else:
                    n = rng.randrange(0, 60) if how == "garbage" else rng.randrange(MAX_ENCODED + 1, 2000)
                    out += rng.randbytes(n).replace(b"\x00", b"\x01") + b"\x00"
                continue
            if how == "duplicate":
                out += self.last
                continue
            kind, seq, payload = self._next()
            version, length = 1, None
            if how == "stale":
                seq = (seq - rng.randrange(2, 100)) % 65536 or 1
            elif how == "restart":
                seq = self.seq = 0
            elif how == "jump":
                seq = self.seq = (seq + rng.randrange(2, 30000)) % 65535 + 1
            elif how == "version":
                version = rng.choice((0, 2, 3, 255))
            elif how == "type":
                kind = rng.choice(UNKNOWN_TYPES)
            elif how == "length":
                length = (len(payload) + rng.choice((-1, 1, 2, 200, 65000))) % 65536
            elif how == "edge" and payload:
                at = rng.randrange(len(payload))
                payload = payload[:at] + bytes([rng.choice(EDGES)]) + payload[at + 1:]
            elif how == "size":
                payload = payload + rng.randbytes(rng.randrange(1, 4)) if rng.random() < 0.5 else payload[:-1]
            sent = frame(kind, seq, payload, version, length)
            if version == 1 and length is None:
                made[(seq, kind, payload)] = zlib.crc32(sent)
            if how in ("intact", "stale", "restart", "jump", "edge", "size"):
                out += sent
                self.last = sent
                continue
            data = bytearray(sent)
            if how == "flip":
                for _ in range(rng.randrange(1, 4)):
                    data[rng.randrange(len(data))] ^= 1 << rng.randrange(8)
            elif how == "insert":
                data.insert(rng.randrange(len(data)), rng.randrange(256))
            elif how == "delete":
                del data[rng.randrange(len(data))]
            elif how == "truncate":
                data = data[:rng.randrange(len(data) - 1)] + b"\x00"
            elif how == "glue":
                data = data[:-1]
            out += data
        if not out.endswith(b"\x00"):
            out += b"\x00"  # every frame of the block ends in it
        return bytes(out), made, kinds


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=1_000_000, help="frames sent (default 1,000,000)")
    parser.add_argument("--seed", type=int, default=21)
    parser.add_argument("--block", type=int, default=20_000, help="frames sent per block fed to the decoders")
    args = parser.parse_args()
    start = time.perf_counter()
    rng = random.Random(args.seed)
    sender = Sender(rng, message_pool(rng, 4096))
    python, c = Decoder(), CDecoder()
    kinds: Counter = Counter()
    code_of = {name: code for code, name in VERDICT_NAMES.items()}
    sent = delimited = stream_bytes = corrupted_python = corrupted_c = disagreements = 0
    first_disagreement = ""
    times = Counter()
    previous: dict = {}  # the last block's frames made: a duplicate may resend one of them
    while sent < args.frames:
        count = min(args.block, args.frames - sent)
        t0 = time.perf_counter()
        data, made, block_kinds = sender.block(count)
        t1 = time.perf_counter()
        python.verdicts = []
        frames = python.feed_frames(data)
        t2 = time.perf_counter()
        codes, digests = c.feed_codes(data, digests=True)
        t3 = time.perf_counter()
        times["generate"] += t1 - t0
        times["python"] += t2 - t1
        times["c"] += t3 - t2
        expected_digests = []
        for f in frames:
            key = (f.seq, f.message.TYPE, f.message.payload())
            digest = made.get(key, previous.get(key))
            if digest is None:
                corrupted_python += 1
            expected_digests.append(digest)
        python_codes = np.array([code_of[v] for v in python.verdicts], dtype=np.uint8)
        if len(python_codes) != len(codes) or not np.array_equal(python_codes, codes):
            disagreements += 1
            if not first_disagreement:
                where = next((i for i, (a, b) in enumerate(zip(python_codes, codes)) if a != b),
                             min(len(codes), len(python_codes)))
                first_disagreement = f"block at frame sent {sent}, frame {where}"
        if digests is not None:
            corrupted_c += sum(1 for d, e in zip(digests.tolist(), expected_digests) if d != e)
            corrupted_c += abs(len(digests) - len(expected_digests))
        previous = made
        kinds.update(block_kinds)
        sent += count
        delimited += len(codes)
        stream_bytes += len(data)
    stats_equal = c.stats == python.stats
    s = python.stats
    elapsed = time.perf_counter() - start
    print(f"link fuzz: seed {args.seed}, {sent:,} frames sent ({stream_bytes / 1e6:.1f} MB), "
          f"{delimited:,} delimited frames")
    print("  frames sent by kind: " + ", ".join(f"{k} {kinds[k]:,}" for k in KINDS))
    print(f"  accepted {s.accepted:,} (" + ", ".join(f"{name} {n:,}" for name, n in sorted(s.by_type.items())) + ")")
    print(f"  rejected {s.rejected_total:,}: " + ", ".join(f"{r} {s.rejected[r]:,}" for r in REASONS))
    print(f"  empty {s.empty:,}, lost {s.lost:,}, restarts {s.restarts:,}")
    print(f"  corrupted accepts: Python {corrupted_python}, C {corrupted_c} (must be 0)")
    print(f"  verdicts equal on every frame: {'yes' if disagreements == 0 else 'NO, first at ' + first_disagreement}; "
          f"statistics equal: {'yes' if stats_equal else 'NO'}")
    print(f"  time {elapsed:.1f} s (generating {times['generate']:.1f} s, Python decoder {times['python']:.1f} s, "
          f"C decoder {times['c']:.2f} s)")
    failed = corrupted_python or corrupted_c or disagreements or not stats_equal
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
