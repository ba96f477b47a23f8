"""The C link (``link/c/td_link.c``) on the host: built on first use, bound with ctypes.

The same C the MCU runs is compiled with the system C compiler through
:func:`tinydrive.native.compile_library` (cached by the hash of its sources
and header) together with ``td_link_host.c``, a batch loop that feeds a whole
buffer in one call. :class:`CDecoder` is the C decoder behind the Python
:class:`~tinydrive.link.codec.Decoder`'s interface, and :func:`c_encode` the
C encoder behind :func:`~tinydrive.link.codec.encode`'s, so that tests and
benchmarks can hold the two implementations to the same verdict on any byte
stream.

>>> from tinydrive.link import Heartbeat, encode
>>> from tinydrive.link.native import CDecoder, c_encode
>>> c_encode(Heartbeat(uptime_ms=5), 0) == encode(Heartbeat(uptime_ms=5), 0)
True
>>> CDecoder().feed(encode(Heartbeat(uptime_ms=5)) + b"junk")
[Heartbeat(uptime_ms=5)]
"""

from __future__ import annotations

import ctypes
import hashlib
import threading
from dataclasses import fields
from pathlib import Path

import numpy as np

from tinydrive.errors import LinkError
from tinydrive.link.codec import MAX_ENCODED, REASONS, SEQ_CYCLE, Frame, LinkStats
from tinydrive.link.messages import MAX_CHUNK_BYTES, MAX_ERROR_TEXT, MESSAGE_TYPES, Message, PayloadError
from tinydrive.native import compile_library, load_library
from tinydrive.states import LINE_WIDTH, NUM_STATES

#: The C sources: the link itself (the MCU's too) and the host's batch loop; the header they share.
C_DIR = Path(__file__).resolve().with_name("c")
SOURCES = (C_DIR / "td_link.c", C_DIR / "td_link_host.c")
HEADER = C_DIR / "td_link.h"

#: The message types in the order of ``td_link_type_index()`` (by type code).
TYPE_ORDER: tuple[type[Message], ...] = tuple(MESSAGE_TYPES[code] for code in sorted(MESSAGE_TYPES))
#: Verdict codes of the batch path: 0-14 a frame accepted (its type's index in :data:`TYPE_ORDER`),
#: :data:`VERDICT_EMPTY` (15, ``TD_LINK_TYPE_COUNT``) an empty frame, :data:`VERDICT_REJECTED` + i (16 + i) a frame
#: refused for ``REASONS[i]``; ``c/td_link_emu.c`` writes the same codes.
VERDICT_EMPTY = len(TYPE_ORDER)
VERDICT_REJECTED = VERDICT_EMPTY + 1
#: A verdict code's name, as :attr:`tinydrive.link.codec.Decoder.verdicts` records it.
VERDICT_NAMES: dict[int, str] = {**{i: cls.NAME for i, cls in enumerate(TYPE_ORDER)}, VERDICT_EMPTY: "empty",
                                 **{VERDICT_REJECTED + i: reason for i, reason in enumerate(REASONS)}}
#: Frames delimited per call of the batch loop when messages are converted (bounds the message array).
_BATCH_FRAMES = 1024
_FLAGS = ["-O2", "-std=c99", "-shared", "-fPIC", f"-I{C_DIR}", f"-DTD_VERDICT_EMPTY={VERDICT_EMPTY}",
          f"-DTD_VERDICT_REJECTED={VERDICT_REJECTED}"]

u8, u16, u32, f32 = ctypes.c_uint8, ctypes.c_uint16, ctypes.c_uint32, ctypes.c_float


# ---- the structs of td_link.h, field for field (checked against the C's sizeof when loaded) ----------------------
class _Line(ctypes.Structure):
    _fields_ = [("frame_id", u32), ("camera", u8), ("exposure_ms", f32), ("pixels", u8 * LINE_WIDTH)]


class _Prediction(ctypes.Structure):
    _fields_ = [("frame_id", u32), ("model_version", u32), ("state", u8), ("logits", ctypes.c_int8 * NUM_STATES)]


class _Command(ctypes.Structure):
    _fields_ = [("frame_id", u32), ("steering_deg", f32), ("speed_m_s", f32), ("exposure_ms", f32),
                ("aim_px", f32), ("state", u8), ("aim_known", u8)]


class _Sample(ctypes.Structure):
    _fields_ = [("frame_id", u32), ("car", u8), ("expert_state", u8), ("student_state", u8), ("truth", u8),
                ("driver", u8), ("exposure_ms", f32), ("expert_exposure_ms", f32), ("light_dn_per_ms", f32),
                ("confidence", f32), ("pixels", u8 * LINE_WIDTH)]


class _ModelBegin(ctypes.Structure):
    _fields_ = [("version", u32), ("size", u32), ("image_crc", u32), ("chunk_bytes", u16)]


class _ModelChunk(ctypes.Structure):
    _fields_ = [("version", u32), ("offset", u32), ("chunk_crc", u32), ("length", u16),
                ("data", u8 * MAX_CHUNK_BYTES)]


class _ModelEnd(ctypes.Structure):
    _fields_ = [("version", u32), ("size", u32), ("image_crc", u32)]


class _Ack(ctypes.Structure):
    _fields_ = [("of_type", u8), ("of_seq", u16), ("value", u32)]


class _Nack(ctypes.Structure):
    _fields_ = [("of_type", u8), ("of_seq", u16), ("reason", u8), ("value", u32)]


class _Status(ctypes.Structure):
    _fields_ = [("active_slot", u8), ("update_state", u8)] + [
        (name, u32) for name in ("active_version", "other_version", "lines", "predictions", "frames_ok",
                                 "frames_rejected", "updates", "uptime_ms")]


class _ControllerStatus(ctypes.Structure):
    _fields_ = [(name, u32) for name in ("lines", "predictions", "frames_lost", "predictions_late", "samples",
                                         "relayed", "uptime_ms", "frames_ok")] + [("rejected", u32 * len(REASONS))]


class _Rollback(ctypes.Structure):
    _fields_ = [("version", u32)]


class _Heartbeat(ctypes.Structure):
    _fields_ = [("uptime_ms", u32)]


class _Error(ctypes.Structure):
    _fields_ = [("code", u8), ("length", u8), ("text", u8 * MAX_ERROR_TEXT)]


#: Each type's member of the message union (None: no fields) and its struct.
_MEMBERS: dict[str, tuple[str | None, type[ctypes.Structure] | None]] = {
    "LINE": ("line", _Line), "PREDICTION": ("prediction", _Prediction), "COMMAND": ("command", _Command),
    "SAMPLE": ("sample", _Sample), "MODEL_BEGIN": ("model_begin", _ModelBegin),
    "MODEL_CHUNK": ("model_chunk", _ModelChunk), "MODEL_END": ("model_end", _ModelEnd), "ROLLBACK": ("rollback", _Rollback),
    "GET_STATUS": (None, None), "ACK": ("ack", _Ack), "NACK": ("nack", _Nack), "STATUS": ("status", _Status),
    "CONTROLLER_STATUS": ("controller_status", _ControllerStatus), "HEARTBEAT": ("heartbeat", _Heartbeat), "ERROR": ("error", _Error)}


class _Union(ctypes.Union):
    _fields_ = [(member, struct) for member, struct in _MEMBERS.values() if member is not None]


class _Message(ctypes.Structure):
    _fields_ = [("type", u8), ("seq", u16), ("u", _Union)]


class _Stats(ctypes.Structure):
    _fields_ = [("accepted", u32), ("by_type", u32 * len(TYPE_ORDER)), ("rejected", u32 * len(REASONS)),
                ("empty", u32), ("lost", u32), ("restarts", u32), ("bytes", u32)]


class _Decoder(ctypes.Structure):
    _fields_ = [("buffer", u8 * MAX_ENCODED), ("length", u16), ("encoded", u16), ("state", u8), ("block", u8),
                ("zero", u8), ("have_last", u8), ("last_seq", u16), ("reason", u8), ("crc", u32),
                ("stats", _Stats)]


class _Encoder(ctypes.Structure):
    _fields_ = [("seq", u16), ("started", u8)]


_lib: ctypes.CDLL | None = None
_lock = threading.Lock()


def library() -> ctypes.CDLL:
    """The host build of ``td_link.c`` and ``td_link_host.c``, compiled on first use (cached) and loaded.

    Raises:
        LinkError: no C compiler, the build failed, or the structs bound here do not match ``td_link.h``.
    """
    global _lib
    with _lock:
        if _lib is None:
            try:
                path = compile_library(list(SOURCES), _FLAGS, "link", "C link",
                                       hashlib.sha256(HEADER.read_bytes()).hexdigest())
                lib = load_library(path)
            except OSError as exc:
                raise LinkError(f"cannot build the C link from {C_DIR}: {exc}") from None
            _declare(lib)
            for which, struct in enumerate((_Decoder, _Message, _Stats)):
                if lib.td_link_host_sizeof(which) != ctypes.sizeof(struct):
                    raise LinkError(f"{HEADER}: sizeof({struct.__name__}) is {lib.td_link_host_sizeof(which)} in C, "
                                    f"{ctypes.sizeof(struct)} in tinydrive/link/native.py: update the binding")
            _lib = lib
        return _lib


def _declare(lib: ctypes.CDLL) -> None:
    p = ctypes.POINTER
    lib.td_link_crc32.argtypes = [u32, ctypes.c_char_p, ctypes.c_size_t]
    lib.td_link_crc32.restype = u32
    lib.td_link_type_index.argtypes = [u8]
    lib.td_link_type_index.restype = ctypes.c_int
    lib.td_link_decoder_init.argtypes = [p(_Decoder)]
    lib.td_link_decoder_init.restype = None
    lib.td_link_decoder_feed.argtypes = [p(_Decoder), u8, p(_Message)]
    lib.td_link_decoder_feed.restype = ctypes.c_int
    lib.td_link_encode.argtypes = [p(_Message), u16, ctypes.c_char_p, ctypes.c_size_t]
    lib.td_link_encode.restype = ctypes.c_size_t
    lib.td_link_encoder_init.argtypes = [p(_Encoder)]
    lib.td_link_encoder_init.restype = None
    lib.td_link_encoder_encode.argtypes = [p(_Encoder), p(_Message), ctypes.c_char_p, ctypes.c_size_t]
    lib.td_link_encoder_encode.restype = ctypes.c_size_t
    lib.td_link_host_sizeof.argtypes = [ctypes.c_int]
    lib.td_link_host_sizeof.restype = ctypes.c_size_t
    lib.td_link_host_feed.argtypes = [p(_Decoder), ctypes.c_void_p, ctypes.c_size_t, ctypes.c_void_p,
                                      ctypes.c_void_p, ctypes.c_void_p, ctypes.c_size_t, p(ctypes.c_size_t)]
    lib.td_link_host_feed.restype = ctypes.c_size_t


def c_crc32(data: bytes, crc: int = 0) -> int:
    """``td_link_crc32``: CRC-32/ISO-HDLC of ``data`` (continuing ``crc``), computed by the C link."""
    return int(library().td_link_crc32(crc, bytes(data), len(data)))


def c_type_index(code: int) -> int:
    """``td_link_type_index``: the type's index in :data:`TYPE_ORDER` by the C link, -1 for an unknown code."""
    return int(library().td_link_type_index(code))


# ---- messages between Python and C ---------------------------------------------------------------------------
def _int_range(kind) -> tuple[int, int]:
    """The values a ctypes integer type holds."""
    bits = 8 * ctypes.sizeof(kind)
    return (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if kind(-1).value < 0 else (0, (1 << bits) - 1)


def _to_c(message: Message) -> _Message:
    """The C message of ``message``; LinkError names a field that does not fit its C type."""
    out = _Message(type=message.TYPE)
    member, struct = _MEMBERS[message.NAME]
    if member is None:
        return out
    target = getattr(out.u, member)
    for f in fields(message):
        value = getattr(message, f.name)
        where = f"cannot encode {message.NAME}: {f.name}"
        if isinstance(value, str):  # ERROR.text
            try:
                value = value.encode("latin-1")
            except UnicodeEncodeError:
                raise LinkError(f"{where} = {value!r}: expected ASCII") from None
        if isinstance(value, (bytes, tuple)):
            array = getattr(target, f.name)
            exact = f.name == "pixels" or f.name in message.ARRAYS  # data and text: up to the array's size
            if len(value) > len(array) or (exact and len(value) != len(array)):
                raise LinkError(f"{where}: {len(value)} values, expected "
                                f"{'' if exact else 'at most '}{len(array)}")
            low, high = _int_range(array._type_)
            if any(not (isinstance(v, int) and low <= v <= high) for v in value):
                raise LinkError(f"{where}: values must be integers {low}-{high}")
            array[:len(value)] = value
            if f.name in ("data", "text"):
                target.length = len(value)
        elif isinstance(value, float):
            setattr(target, f.name, value)
        else:
            kind = dict(struct._fields_)[f.name]
            bits = 8 * ctypes.sizeof(kind)
            if not (isinstance(value, int) and 0 <= value < 1 << bits):
                raise LinkError(f"{where} = {value!r}: expected an integer 0-{(1 << bits) - 1}")
            setattr(target, f.name, value)
    return out


def _from_c(message: _Message) -> Message:
    """The Python message of a C message the C decoder accepted."""
    cls = TYPE_ORDER[c_type_index(message.type)]
    member, _ = _MEMBERS[cls.NAME]
    if member is None:
        return cls()
    source = getattr(message.u, member)
    values = {}
    for f in fields(cls):
        value = getattr(source, f.name)
        if f.name in ("data", "text"):
            value = bytes(value[:source.length])
            value = value.decode("latin-1") if f.name == "text" else value
        elif f.name == "pixels":
            value = bytes(value)
        elif f.name in cls.ARRAYS:
            value = tuple(value)
        values[f.name] = value
    return cls(**values)


def c_encode(message: Message, seq: int = 0) -> bytes:
    """One whole frame carrying ``message`` with sequence number ``seq``, delimiter included, made by the C
    encoder (``td_link_encode``): the same bytes as :func:`tinydrive.link.codec.encode`.

    Raises:
        LinkError: a field out of its range (the C encoder refused it), or ``seq`` outside 0-65535.
    """
    if not (isinstance(seq, int) and 0 <= seq < SEQ_CYCLE):
        raise LinkError(f"sequence number {seq}: expected 0-{SEQ_CYCLE - 1}")
    c_message = _to_c(message)
    out = ctypes.create_string_buffer(MAX_ENCODED + 1)
    n = library().td_link_encode(ctypes.byref(c_message), seq, out, len(out))
    if n == 0:
        try:
            message.check()
            detail = "a field out of its range"
        except PayloadError as exc:
            detail = str(exc)
        raise LinkError(f"cannot encode {message.NAME}: the C encoder refused it ({detail})")
    return out.raw[:n]


class CEncoder:
    """The C encoder of one sender (``td_link_encoder_encode``) behind :class:`tinydrive.link.codec.Encoder`'s
    interface: sequence numbers 0 first, then 1, 2, ... (65535 is followed by 1)."""

    def __init__(self) -> None:
        self._lib = library()
        self._encoder = _Encoder()
        self._lib.td_link_encoder_init(ctypes.byref(self._encoder))

    @property
    def seq(self) -> int:
        """The sequence number of the last frame made (0 before the first)."""
        return int(self._encoder.seq)

    def encode(self, message: Message) -> bytes:
        """The next frame of this sender (see :func:`c_encode`).

        Raises:
            LinkError: a field out of its range.
        """
        c_message = _to_c(message)
        out = ctypes.create_string_buffer(MAX_ENCODED + 1)
        n = self._lib.td_link_encoder_encode(ctypes.byref(self._encoder), ctypes.byref(c_message), out, len(out))
        if n == 0:
            raise LinkError(f"cannot encode {message.NAME}: the C encoder refused it (a field out of its range)")
        return out.raw[:n]


# ---- the transcript of td_link_check.c ---------------------------------------------------------------------------
def canonical(message: Message) -> str:
    """``message`` as ``td_link_check`` prints it: :meth:`~tinydrive.link.messages.Message.describe`, except that
    an f32 is written ``%.9g`` (the shortest form C's printf and Python share that gives the binary32 back)."""
    return message.describe(".9g")


def transcript(data: bytes) -> str:
    """What ``c/td_link_check.c`` prints for the stream ``data`` (its header gives the format), made by the
    Python decoder: one line per delimited frame, then the statistics."""
    from tinydrive.link.codec import Decoder

    decoder = Decoder()
    decoder.verdicts = []
    frames = iter(decoder.feed_frames(data))
    lines = []
    for verdict in decoder.verdicts:
        if verdict == "empty":
            lines.append("empty")
        elif verdict in REASONS:
            lines.append(f"rejected {verdict}")
        else:
            frame = next(frames)
            lines.append(f"seq={frame.seq} {canonical(frame.message)}")
    s = decoder.stats
    by_type = ",".join(f"{cls.NAME}:{s.by_type[cls.NAME]}" for cls in TYPE_ORDER if s.by_type.get(cls.NAME))
    rejected = ",".join(f"{reason}:{s.rejected[reason]}" for reason in REASONS)
    lines.append(f"stats accepted={s.accepted} by_type={by_type} rejected={rejected} empty={s.empty} "
                 f"lost={s.lost % 2**32} restarts={s.restarts} bytes={s.bytes % 2**32}")
    return "\n".join(lines) + "\n"


def _stats(s: _Stats) -> LinkStats:
    return LinkStats(accepted=s.accepted,
                     by_type={cls.NAME: s.by_type[i] for i, cls in enumerate(TYPE_ORDER) if s.by_type[i]},
                     rejected={reason: s.rejected[i] for i, reason in enumerate(REASONS)},
                     empty=s.empty, lost=s.lost, restarts=s.restarts, bytes=s.bytes)


def decoder_stats(raw: bytes) -> LinkStats:
    """The statistics held in the bytes of a ``td_link_decoder`` (little-endian, as a Cortex-M4 or the host
    lays it out: ``sizeof`` 404), for example read from an emulated MCU's RAM.

    Raises:
        LinkError: ``raw`` is not the size of a ``td_link_decoder``.
    """
    if len(raw) != ctypes.sizeof(_Decoder):
        raise LinkError(f"a td_link_decoder is {ctypes.sizeof(_Decoder)} bytes, got {len(raw)}")
    return _stats(_Decoder.from_buffer_copy(raw).stats)


# ---- the decoder ------------------------------------------------------------------------------------------------
class CDecoder:
    """The C decoder (``td_link_decoder_feed``, byte by byte) behind :class:`tinydrive.link.codec.Decoder`'s
    interface: :meth:`feed`, :meth:`feed_frames`, :attr:`stats`, and :attr:`verdicts` (set it to ``[]`` to
    record the verdict on every delimited frame). :meth:`feed_codes` is the fast path: verdict codes only.

    Raises:
        LinkError: (when made) the C link cannot be built.
    """

    def __init__(self) -> None:
        self._lib = library()
        self._decoder = _Decoder()
        self._lib.td_link_decoder_init(ctypes.byref(self._decoder))
        #: the verdict on every delimited frame, in order: a message type's name, a reason, or "empty"
        self.verdicts: list[str] | None = None

    @property
    def stats(self) -> LinkStats:
        """The C decoder's counters (``decoder->stats``) as a :class:`~tinydrive.link.codec.LinkStats`."""
        return _stats(self._decoder.stats)

    @property
    def buffered(self) -> int:
        """Bytes the C decoder holds of the frame in progress (never more than ``MAX_ENCODED``)."""
        return int(self._decoder.length)

    def feed(self, data: bytes) -> list[Message]:
        """The messages completed by ``data`` (any chunk of the stream), in order."""
        return [frame.message for frame in self.feed_frames(data)]

    def feed_frames(self, data: bytes) -> list[Frame]:
        """As :meth:`feed`, with each message's sequence number."""
        data = bytes(data)
        out: list[Frame] = []
        capacity = min(max(data.count(0), 1), _BATCH_FRAMES)
        messages = (_Message * capacity)()
        verdicts = np.zeros(capacity, dtype=np.uint8)
        for codes, count in self._batches(data, verdicts, messages, None, capacity):
            accepted = 0
            for code in codes:
                if code < VERDICT_EMPTY:
                    out.append(Frame(messages[accepted].seq, _from_c(messages[accepted])))
                    accepted += 1
            assert accepted == count
        return out

    def feed_codes(self, data: bytes, digests: bool = False) -> tuple[np.ndarray, np.ndarray | None]:
        """The verdict code (:data:`VERDICT_NAMES`) of every frame ``data`` delimits, in one C call, and with
        ``digests`` the CRC-32 of the frame the C encoder makes again of each accepted message (equal to the
        CRC-32 of the frame that was sent, for a frame accepted intact)."""
        data = bytes(data)
        capacity = max(data.count(0), 1)
        verdicts = np.zeros(capacity, dtype=np.uint8)
        sums = np.zeros(capacity, dtype=np.uint32) if digests else None
        codes, accepted = next(self._batches(data, verdicts, None, sums, capacity), (verdicts[:0], 0))
        return codes.copy(), (sums[:accepted].copy() if sums is not None else None)

    def _batches(self, data: bytes, verdicts: np.ndarray, messages, digests: np.ndarray | None,
                 capacity: int = _BATCH_FRAMES):
        """Feed ``data`` through the C batch loop; yields (the verdict codes, frames accepted) of each call."""
        buffer = np.frombuffer(data, dtype=np.uint8)
        base = buffer.ctypes.data if len(data) else None
        consumed = ctypes.c_size_t()
        offset = 0
        while offset < len(data):
            frames = self._lib.td_link_host_feed(
                ctypes.byref(self._decoder), base + offset, len(data) - offset, verdicts.ctypes.data,
                ctypes.cast(messages, ctypes.c_void_p) if messages is not None else None,
                digests.ctypes.data if digests is not None else None, capacity, ctypes.byref(consumed))
            offset += consumed.value
            codes = verdicts[:frames]
            if self.verdicts is not None:
                self.verdicts.extend(VERDICT_NAMES[int(c)] for c in codes)
            yield codes, int(np.count_nonzero(codes < VERDICT_EMPTY))


__all__ = ["C_DIR", "CDecoder", "CEncoder", "TYPE_ORDER", "VERDICT_EMPTY", "VERDICT_NAMES", "VERDICT_REJECTED",
           "c_crc32", "c_encode", "c_type_index", "canonical", "decoder_stats", "library", "transcript"]
