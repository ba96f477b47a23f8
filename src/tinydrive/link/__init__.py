"""The vehicle link: one wire protocol between the cameras, the accelerator, the controller and the PC.

On the paper's car the GAP8 accelerator sends every result over UART to the
controller, the frames where student and expert disagree go to the PC, and the
retrained model comes back after each phase. This box is that wire: the
messages (:mod:`~tinydrive.link.messages`), the frames and the decoder
(:mod:`~tinydrive.link.codec`), the same protocol in C for the MCU
(``link/c/``), transports over any pyserial URL, and the model images and
A/B-slot updates that cannot brick the car. ``docs/link.md`` is the
specification.

>>> from tinydrive.link import Decoder, Prediction, encode
>>> frame = encode(Prediction(frame_id=7, model_version=1, state=6, logits=(0, 0, 0, 0, 0, 0, 9)))
>>> Decoder().feed(frame[:5]) + Decoder().feed(frame)
[Prediction(frame_id=7, model_version=1, state=6, logits=(0, 0, 0, 0, 0, 0, 9))]
"""

from __future__ import annotations

from tinydrive.link.codec import (CRC_CHECK, MAX_ENCODED, MAX_PAYLOAD, MAX_RAW, PROTOCOL_VERSION, REASONS,
                                  Decoder, Encoder, Frame, LinkStats, crc32, encode)
from tinydrive.link.examples import example_frames, examples
from tinydrive.link.messages import (CAMERA_EXPERT, CAMERA_SESSION_START, CAMERA_STUDENT, CAMERA_WHITE,
                                     MESSAGE_NAMES, MESSAGE_TYPES, NACK_REASONS, Ack, Command, ControllerStatus,
                                     Error, GetStatus, Heartbeat, Line, Message, ModelBegin, ModelChunk, ModelEnd,
                                     Nack, Prediction, Rollback, Sample, Status)

__all__ = ["CAMERA_EXPERT", "CAMERA_SESSION_START", "CAMERA_STUDENT", "CAMERA_WHITE", "CRC_CHECK", "MAX_ENCODED", "MAX_PAYLOAD", "MAX_RAW", "MESSAGE_NAMES", "MESSAGE_TYPES", "NACK_REASONS",
           "PROTOCOL_VERSION", "REASONS", "Ack", "Command", "ControllerStatus", "Decoder", "Encoder", "Error", "Frame",
           "GetStatus", "Heartbeat", "Line", "LinkStats", "Message", "ModelBegin", "ModelChunk", "ModelEnd", "Nack", "Prediction",
           "Rollback", "Sample", "Status", "crc32", "encode", "example_frames", "examples"]
