"""The link's messages: one frozen dataclass per message type, with its byte layout.

Every field is little-endian; ``f32`` is an IEEE-754 binary32 and must be
finite (an exponent of all ones, infinity or NaN, is refused). The layouts
are the specification (``docs/link.md`` prints them from :data:`LAYOUTS`);
``link.c`` implements the same table.

====  =================  =======  ===================================================================
type  name               bytes    fields, in order
====  =================  =======  ===================================================================
0x01  LINE               152      frame_id u32, camera u8 (0 expert's, 1 student's; flags 0x40 session
                                  start, 0x80 white target), exposure_ms f32, pixels u8[143]
0x02  PREDICTION         16       frame_id u32, model_version u32, state u8 (0-6), logits i8[7]
0x03  COMMAND            22       frame_id u32, steering_deg f32, speed_m_s f32, exposure_ms f32, aim_px f32,
                                  state u8 (0-6), aim_known u8 (0, 1)
0x04  SAMPLE             168      frame_id u32, car u8, expert_state u8, student_state u8, truth u8
                                  (0-6, 255 unknown), driver u8 (0 expert, 1 student), exposure_ms f32,
                                  expert_exposure_ms f32, light_dn_per_ms f32, confidence f32,
                                  pixels u8[143]
0x10  MODEL_BEGIN        14       version u32 (>= 1), size u32, image_crc u32, chunk_bytes u16
0x11  MODEL_CHUNK        13-256   version u32, offset u32, chunk_crc u32, data u8[1-244]
0x12  MODEL_END          12       version u32, size u32, image_crc u32
0x13  ROLLBACK           4        version u32 (the version running, to leave)
0x14  GET_STATUS         0        -
0x20  ACK                7        of_type u8, of_seq u16, value u32
0x21  NACK               8        of_type u8, of_seq u16, reason u8, value u32
0x30  STATUS             34       active_slot u8 (0, 1, 255 none), update_state u8, active_version u32,
                                  other_version u32, lines u32, predictions u32, frames_ok u32,
                                  frames_rejected u32, updates u32, uptime_ms u32
0x31  CONTROLLER_STATUS  72       lines u32, predictions u32, frames_lost u32, predictions_late u32,
                                  samples u32, relayed u32, uptime_ms u32, frames_ok u32, rejected u32[10]
                                  (frames refused per reason, in the order of REASONS)
0x40  HEARTBEAT          4        uptime_ms u32
0x41  ERROR              1-65     code u8, text (printable ASCII 0x20-0x7E, 0-64 bytes)
====  =================  =======  ===================================================================
"""

from __future__ import annotations

import math
import operator
import re
import struct
from dataclasses import dataclass, fields
from typing import ClassVar

from tinydrive.states import LINE_WIDTH, NUM_STATES

#: Bytes of data in one MODEL_CHUNK at most (its payload is then the maximum, 256).
MAX_CHUNK_BYTES = 244
#: Characters of an ERROR's text at most.
MAX_ERROR_TEXT = 64
#: ``truth`` of a SAMPLE when the truth is not known (a real car).
UNKNOWN_STATE = 255
#: ``active_slot`` of a STATUS when no slot holds a valid model.
NO_SLOT = 255
#: The cameras of a LINE: the expert's auto-exposed one and the student's fixed 1.0 ms one.
CAMERAS = ("expert", "student")
#: LINE.camera's low six bits: which camera took the line (an index into :data:`CAMERAS`).
CAMERA_EXPERT = 0
CAMERA_STUDENT = 1
#: LINE.camera's flag: the first line of a session, the car just placed at the start (the controller resets
#: its expert, exposure and speed zone).
CAMERA_SESSION_START = 0x40
#: LINE.camera's flag: a line of the white calibration target (the flat field), not of the track.
CAMERA_WHITE = 0x80
#: Every value LINE.camera may take: a camera, with or without either flag.
LINE_CAMERAS = tuple(sorted(camera | flags for camera in (CAMERA_EXPERT, CAMERA_STUDENT)
                            for flags in (0, CAMERA_SESSION_START, CAMERA_WHITE,
                                          CAMERA_SESSION_START | CAMERA_WHITE)))
#: Who drove a SAMPLE's frame.
DRIVERS = ("expert", "student")
#: A NACK's reason codes (the device's update code refuses a request with one of these).
NACK_REASONS = ("unknown", "busy", "old_version", "too_large", "bad_size", "wrong_version", "offset",
                "chunk_crc", "short_image", "image_crc", "layers", "no_transfer", "no_previous", "flash")
#: A device's update states (STATUS.update_state).
UPDATE_STATES = ("idle", "receiving")
#: Why a decoder refused a frame, in the order it checks (:class:`tinydrive.link.codec.Decoder`); ``empty`` (two
#: delimiters in a row, idle fill) is counted but is not an error. Here, with the messages, because
#: CONTROLLER_STATUS.rejected counts the controller's refused frames by these reasons, in this order.
REASONS = ("too_long", "cobs", "short", "crc", "version", "length", "type", "payload", "duplicate", "stale")


#: The range of each integer wire type (struct codes).
_INT_RANGES = {"B": (0, 255), "b": (-128, 127), "H": (0, 65535), "I": (0, 2**32 - 1)}


class PayloadError(ValueError):
    """A payload that does not fit its message's layout (the decoder counts it under ``payload``)."""


def to_f32(value: float) -> float:
    """``value`` rounded to the nearest IEEE-754 binary32 (infinite beyond its range), as a Python float."""
    try:
        return struct.unpack("<f", struct.pack("<f", float(value)))[0]
    except OverflowError:
        return math.copysign(math.inf, value)


@dataclass(frozen=True)
class Message:
    """A link message (subclasses are the message types)."""

    TYPE: ClassVar[int] = 0
    NAME: ClassVar[str] = ""
    #: struct format of the fixed fields, in order; a trailing bytes field (if any) follows them.
    FIXED: ClassVar[str] = ""
    #: (fewest, most) bytes of the trailing field; (0, 0) when there is none.
    TAIL: ClassVar[tuple[int, int]] = (0, 0)
    #: fields that are f32 (checked finite).
    FLOATS: ClassVar[tuple[str, ...]] = ()
    #: fixed-size array fields (a tuple of ints in Python, an array in C) and their number of values.
    ARRAYS: ClassVar[dict[str, int]] = {}

    def __post_init__(self) -> None:
        # an f32 field holds the binary32 the wire carries, so that a decoded message equals the one encoded
        for name in self.FLOATS:
            object.__setattr__(self, name, to_f32(getattr(self, name)))

    def payload(self) -> bytes:
        """The message's payload bytes (its layout in the module docstring)."""
        names = [f.name for f in fields(self)]
        values = [getattr(self, n) for n in names]
        if self.TAIL != (0, 0):
            *values, tail = values
            tail = tail.encode("ascii") if isinstance(tail, str) else bytes(tail)
        else:
            tail = b""
        flat: list = []
        for value in values:
            flat.extend(value if isinstance(value, tuple) else [value])
        return struct.pack("<" + self.FIXED, *flat) + tail

    @classmethod
    def from_payload(cls, payload: bytes) -> "Message":
        """The message whose payload is ``payload``.

        Raises:
            PayloadError: a size outside the layout, or a field out of its range.
        """
        fixed = struct.calcsize("<" + cls.FIXED)
        low, high = cls.TAIL
        if not fixed + low <= len(payload) <= fixed + high:
            raise PayloadError(f"{cls.NAME}: {len(payload)} payload bytes, expected "
                               f"{fixed + low}" + (f"-{fixed + high}" if high != low else ""))
        flat = list(struct.unpack_from("<" + cls.FIXED, payload))
        values: list = []
        names = [f.name for f in fields(cls)]
        for i, name in enumerate(names):
            if cls.TAIL != (0, 0) and i == len(names) - 1:
                tail = bytes(payload[fixed:])
                values.append(tail.decode("latin-1") if name == "text" else tail)
            elif name in cls.ARRAYS:
                values.append(tuple(flat[:cls.ARRAYS[name]]))
                del flat[:cls.ARRAYS[name]]
            else:
                values.append(flat.pop(0))
        message = cls(*values)
        message.check()
        return message

    def check_integers(self) -> None:
        """Raise :class:`PayloadError` naming the first integer field that its wire type cannot hold."""
        codes = [code for count, code in re.findall(r"(\d*)([a-zA-Z])", self.FIXED)
                 for _ in range(int(count or 1))]
        values: list[tuple[str, object]] = []
        for f in fields(self):
            value = getattr(self, f.name)
            values.extend((f.name, v) for v in value) if isinstance(value, tuple) else values.append((f.name, value))
        for (name, value), code in zip(values, codes):
            if code in _INT_RANGES:
                low, high = _INT_RANGES[code]
                try:
                    number = operator.index(value)  # Python and numpy integers; not floats
                except TypeError:
                    number = None
                if number is None or not low <= number <= high:
                    raise PayloadError(f"{self.NAME}.{name} = {value!r}: expected an integer from {low} to {high}")

    def check(self) -> None:
        """Raise :class:`PayloadError` if a field is out of its range (the ranges in the module docstring)."""
        for name in self.FLOATS:
            if not math.isfinite(getattr(self, name)):
                raise PayloadError(f"{self.NAME}.{name} = {getattr(self, name)!r}: expected a finite number")

    def describe(self, float_format: str = "") -> str:
        """One line: the type's name and every field (bytes fields as hex), as ``link monitor`` prints it;
        floats as ``repr`` gives them, or in ``float_format`` (``".9g"``: as C's printf can write them)."""
        parts = []
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bytes):
                value = value.hex()
            elif isinstance(value, tuple):
                value = ",".join(str(v) for v in value)
            elif isinstance(value, float):
                value = format(value, float_format) if float_format else repr(value)
            parts.append(f"{f.name}={value}")
        return " ".join([self.NAME, *parts])


def _state(message: Message, name: str, unknown: bool = False) -> None:
    value = getattr(message, name)
    if not (0 <= value < NUM_STATES or (unknown and value == UNKNOWN_STATE)):
        raise PayloadError(f"{message.NAME}.{name} = {value}: expected 0-{NUM_STATES - 1}"
                           + (f" or {UNKNOWN_STATE}" if unknown else ""))


def _choice(message: Message, name: str, allowed: tuple[int, ...]) -> None:
    value = getattr(message, name)
    if value not in allowed:
        raise PayloadError(f"{message.NAME}.{name} = {value}: expected one of {list(allowed)}")


def _camera(message: Message, name: str = "camera") -> None:
    value = getattr(message, name)
    if value not in LINE_CAMERAS:  # low six bits 0 or 1; bits 6 and 7 are the two flags
        raise PayloadError(f"{message.NAME}.{name} = {value}: expected {CAMERA_EXPERT} (expert) or "
                           f"{CAMERA_STUDENT} (student), with the flags 0x{CAMERA_SESSION_START:02X} "
                           f"(session start) and 0x{CAMERA_WHITE:02X} (white target): one of {list(LINE_CAMERAS)}")


def _array(message: Message, name: str) -> None:
    values = getattr(message, name)
    if len(values) != message.ARRAYS[name]:
        raise PayloadError(f"{message.NAME}.{name}: {len(values)} values, expected {message.ARRAYS[name]}")


def _line(message: Message, name: str = "pixels") -> None:
    if len(getattr(message, name)) != LINE_WIDTH:
        raise PayloadError(f"{message.NAME}.{name}: {len(getattr(message, name))} bytes, expected {LINE_WIDTH}")


@dataclass(frozen=True)
class Line(Message):
    """One camera line: 143 pixels (0-255) of ``camera`` at ``exposure_ms``; camera -> accelerator/controller.

    ``camera & 0x3F`` is the camera (:data:`CAMERA_EXPERT` or :data:`CAMERA_STUDENT`); the flag
    :data:`CAMERA_SESSION_START` marks a session's first line, :data:`CAMERA_WHITE` a line of the white
    calibration target."""

    frame_id: int
    camera: int
    exposure_ms: float
    pixels: bytes
    TYPE: ClassVar[int] = 0x01
    NAME: ClassVar[str] = "LINE"
    FIXED: ClassVar[str] = "IBf"
    TAIL: ClassVar[tuple[int, int]] = (LINE_WIDTH, LINE_WIDTH)
    FLOATS: ClassVar[tuple[str, ...]] = ("exposure_ms",)

    def check(self) -> None:
        super().check()
        _camera(self)
        _line(self)


@dataclass(frozen=True)
class Prediction(Message):
    """The student's answer for one line: its state and int8 logits, and which model gave it; accelerator ->
    controller."""

    frame_id: int
    model_version: int
    state: int
    logits: tuple[int, ...]
    TYPE: ClassVar[int] = 0x02
    NAME: ClassVar[str] = "PREDICTION"
    FIXED: ClassVar[str] = "IIB7b"
    ARRAYS: ClassVar[dict[str, int]] = {"logits": NUM_STATES}

    def check(self) -> None:
        _state(self, "state")
        _array(self, "logits")


@dataclass(frozen=True)
class Command(Message):
    """What the controller commands for the next step: steering (the pure-pursuit angle of its aim), speed, the
    expert camera's next exposure, and the aim and state it drives by; controller -> world. A simulated world
    steers by aim_px (with its vehicle model's sway), a real servo by steering_deg."""

    frame_id: int
    steering_deg: float
    speed_m_s: float
    exposure_ms: float
    aim_px: float
    state: int
    aim_known: int
    TYPE: ClassVar[int] = 0x03
    NAME: ClassVar[str] = "COMMAND"
    FIXED: ClassVar[str] = "IffffBB"
    FLOATS: ClassVar[tuple[str, ...]] = ("steering_deg", "speed_m_s", "exposure_ms", "aim_px")

    def check(self) -> None:
        super().check()
        _state(self, "state")
        _choice(self, "aim_known", (0, 1))


@dataclass(frozen=True)
class Sample(Message):
    """A kept frame, labelled by the expert; vehicle -> PC (the loop's sample store has these columns)."""

    frame_id: int
    car: int
    expert_state: int
    student_state: int
    truth: int
    driver: int
    exposure_ms: float
    expert_exposure_ms: float
    light_dn_per_ms: float
    confidence: float
    pixels: bytes
    TYPE: ClassVar[int] = 0x04
    NAME: ClassVar[str] = "SAMPLE"
    FIXED: ClassVar[str] = "IBBBBBffff"
    TAIL: ClassVar[tuple[int, int]] = (LINE_WIDTH, LINE_WIDTH)
    FLOATS: ClassVar[tuple[str, ...]] = ("exposure_ms", "expert_exposure_ms", "light_dn_per_ms", "confidence")

    def check(self) -> None:
        super().check()
        _state(self, "expert_state")
        _state(self, "student_state")
        _state(self, "truth", unknown=True)
        _choice(self, "driver", (0, 1))
        _line(self)


@dataclass(frozen=True)
class ModelBegin(Message):
    """Opens a model transfer: the image's version (newer than the running one), size and CRC-32, and the
    chunk size the sender will use; PC -> vehicle."""

    version: int
    size: int
    image_crc: int
    chunk_bytes: int
    TYPE: ClassVar[int] = 0x10
    NAME: ClassVar[str] = "MODEL_BEGIN"
    FIXED: ClassVar[str] = "IIIH"

    def check(self) -> None:
        if self.version < 1:
            raise PayloadError(f"MODEL_BEGIN.version = {self.version}: expected >= 1")
        if not 1 <= self.chunk_bytes <= MAX_CHUNK_BYTES:
            raise PayloadError(f"MODEL_BEGIN.chunk_bytes = {self.chunk_bytes}: expected 1-{MAX_CHUNK_BYTES}")


@dataclass(frozen=True)
class ModelChunk(Message):
    """``data`` at ``offset`` of the image being sent, with its own CRC-32; PC -> vehicle."""

    version: int
    offset: int
    chunk_crc: int
    data: bytes
    TYPE: ClassVar[int] = 0x11
    NAME: ClassVar[str] = "MODEL_CHUNK"
    FIXED: ClassVar[str] = "III"
    TAIL: ClassVar[tuple[int, int]] = (1, MAX_CHUNK_BYTES)

    def check(self) -> None:
        # the decoder refuses an empty chunk (TAIL), so the encoder must not make one
        if not 1 <= len(self.data) <= MAX_CHUNK_BYTES:
            raise PayloadError(f"MODEL_CHUNK.data: {len(self.data)} bytes, expected 1-{MAX_CHUNK_BYTES}")


@dataclass(frozen=True)
class ModelEnd(Message):
    """Closes a transfer: the device verifies the image and only then makes it active; PC -> vehicle."""

    version: int
    size: int
    image_crc: int
    TYPE: ClassVar[int] = 0x12
    NAME: ClassVar[str] = "MODEL_END"
    FIXED: ClassVar[str] = "III"


@dataclass(frozen=True)
class Rollback(Message):
    """Leave ``version`` (the model running) for the other slot's model, if it verifies; a ROLLBACK sent again
    after it was done (its ACK lost) is acknowledged without switching back; PC -> vehicle."""

    version: int
    TYPE: ClassVar[int] = 0x13
    NAME: ClassVar[str] = "ROLLBACK"
    FIXED: ClassVar[str] = "I"


@dataclass(frozen=True)
class GetStatus(Message):
    """Ask for a STATUS (the car's controller, asked on its world link, and its accelerator, asked on its camera
    link, answer with their own CONTROLLER_STATUS)."""

    TYPE: ClassVar[int] = 0x14
    NAME: ClassVar[str] = "GET_STATUS"


@dataclass(frozen=True)
class Ack(Message):
    """The request of type ``of_type`` sent with sequence number ``of_seq`` was done; ``value`` is the
    type's result (MODEL_BEGIN, MODEL_CHUNK: the next offset expected; MODEL_END, ROLLBACK: the
    version now running)."""

    of_type: int
    of_seq: int
    value: int
    TYPE: ClassVar[int] = 0x20
    NAME: ClassVar[str] = "ACK"
    FIXED: ClassVar[str] = "BHI"


@dataclass(frozen=True)
class Nack(Message):
    """The request was refused for ``reason`` (an index into :data:`NACK_REASONS`); ``value`` says more
    (the offset expected, the version running)."""

    of_type: int
    of_seq: int
    reason: int
    value: int
    TYPE: ClassVar[int] = 0x21
    NAME: ClassVar[str] = "NACK"
    FIXED: ClassVar[str] = "BHBI"

    @property
    def reason_name(self) -> str:
        """The reason's name (``reason-N`` for a code this version does not know)."""
        return NACK_REASONS[self.reason] if self.reason < len(NACK_REASONS) else f"reason-{self.reason}"


@dataclass(frozen=True)
class Status(Message):
    """The device's state: its active slot and model version, the other slot's version (0: none valid),
    its update state and its counters."""

    active_slot: int
    update_state: int
    active_version: int
    other_version: int
    lines: int
    predictions: int
    frames_ok: int
    frames_rejected: int
    updates: int
    uptime_ms: int
    TYPE: ClassVar[int] = 0x30
    NAME: ClassVar[str] = "STATUS"
    FIXED: ClassVar[str] = "BBIIIIIIII"

    def check(self) -> None:
        _choice(self, "active_slot", (0, 1, NO_SLOT))


@dataclass(frozen=True)
class ControllerStatus(Message):
    """The controller's own counters: lines, predictions used, frames lost to its watchdog, late predictions,
    samples sent, frames relayed, uptime, and the frames its decoders accepted and refused by reason;
    controller -> world, the answer to a GET_STATUS on its world link (the car's accelerator answers one on
    its camera link with its lines, predictions, uptime and decoders, the controller's fields 0).

    ``rejected[i]`` counts the frames refused for ``REASONS[i]``, summed over its three links (world,
    accelerator, PC)."""

    lines: int
    predictions: int
    frames_lost: int
    predictions_late: int
    samples: int
    relayed: int
    uptime_ms: int
    frames_ok: int
    rejected: tuple[int, ...]
    TYPE: ClassVar[int] = 0x31
    NAME: ClassVar[str] = "CONTROLLER_STATUS"
    FIXED: ClassVar[str] = f"8I{len(REASONS)}I"
    ARRAYS: ClassVar[dict[str, int]] = {"rejected": len(REASONS)}

    def check(self) -> None:
        _array(self, "rejected")


@dataclass(frozen=True)
class Heartbeat(Message):
    """I am alive (sent when nothing else was sent for a while)."""

    uptime_ms: int
    TYPE: ClassVar[int] = 0x40
    NAME: ClassVar[str] = "HEARTBEAT"
    FIXED: ClassVar[str] = "I"


@dataclass(frozen=True)
class Error(Message):
    """Something went wrong on the sender: a code and a short printable text."""

    code: int
    text: str
    TYPE: ClassVar[int] = 0x41
    NAME: ClassVar[str] = "ERROR"
    FIXED: ClassVar[str] = "B"
    TAIL: ClassVar[tuple[int, int]] = (0, MAX_ERROR_TEXT)

    def check(self) -> None:
        if len(self.text) > MAX_ERROR_TEXT or any(not 0x20 <= ord(c) <= 0x7E for c in self.text):
            raise PayloadError(f"ERROR.text = {self.text!r}: expected at most {MAX_ERROR_TEXT} printable "
                               "ASCII characters")


#: Every message type, by type code.
MESSAGE_TYPES: dict[int, type[Message]] = {cls.TYPE: cls for cls in (
    Line, Prediction, Command, Sample, ModelBegin, ModelChunk, ModelEnd, Rollback, GetStatus, Ack, Nack,
    Status, ControllerStatus, Heartbeat, Error)}
#: Every message type, by name.
MESSAGE_NAMES: dict[str, type[Message]] = {cls.NAME: cls for cls in MESSAGE_TYPES.values()}


def payload_range(cls: type[Message]) -> tuple[int, int]:
    """The fewest and most payload bytes of a message type."""
    fixed = struct.calcsize("<" + cls.FIXED)
    return fixed + cls.TAIL[0], fixed + cls.TAIL[1]


__all__ = ["CAMERAS", "CAMERA_EXPERT", "CAMERA_SESSION_START", "CAMERA_STUDENT", "CAMERA_WHITE", "DRIVERS",
           "LINE_CAMERAS", "MAX_CHUNK_BYTES", "MAX_ERROR_TEXT", "MESSAGE_NAMES", "MESSAGE_TYPES",
           "NACK_REASONS", "NO_SLOT", "REASONS", "UNKNOWN_STATE", "UPDATE_STATES", "Ack", "Command",
           "ControllerStatus", "Error", "GetStatus", "Heartbeat", "Line", "Message", "ModelBegin", "ModelChunk",
           "ModelEnd", "Nack", "PayloadError", "Prediction", "Rollback", "Sample", "Status", "payload_range",
           "to_f32"]
