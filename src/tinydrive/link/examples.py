"""The worked examples of ``docs/link.md``: one message of every type, and its frame.

Example ``i`` is sent with sequence number ``i``, so that the examples' frames
in order are a valid stream (the first, numbered 0, is a sender's first frame).
Both decoders are tested on them (``tests/test_link_protocol.py``,
``tests/test_link_c.py``).
"""

from __future__ import annotations

from tinydrive.link.codec import crc32, encode
from tinydrive.link.messages import (Ack, Command, ControllerStatus, Error, GetStatus, Heartbeat, Line, Message,
                                     ModelBegin, ModelChunk, ModelEnd, Nack, Prediction, Rollback, Sample, Status)

_PIXELS = bytes((17 + 3 * i) % 256 for i in range(143))
_CHUNK = bytes(range(1, 17))


def examples() -> tuple[Message, ...]:
    """One message of every type, in type-code order (the ``docs/link.md`` examples)."""
    return (
        Line(frame_id=1200, camera=1, exposure_ms=1.0, pixels=_PIXELS),
        Prediction(frame_id=1200, model_version=3, state=6, logits=(-40, -12, -90, 7, 2, -100, 61)),
        Command(frame_id=1200, steering_deg=-4.5, speed_m_s=1.0, exposure_ms=2.25, aim_px=64.5, state=0,
                aim_known=1),
        Sample(frame_id=1200, car=0, expert_state=3, student_state=6, truth=3, driver=1, exposure_ms=1.0,
               expert_exposure_ms=2.25, light_dn_per_ms=96.5, confidence=0.5, pixels=_PIXELS),
        ModelBegin(version=4, size=16, image_crc=crc32(_CHUNK), chunk_bytes=16),
        ModelChunk(version=4, offset=0, chunk_crc=crc32(_CHUNK), data=_CHUNK),
        ModelEnd(version=4, size=16, image_crc=crc32(_CHUNK)),
        Rollback(version=4),
        GetStatus(),
        Ack(of_type=0x11, of_seq=5, value=16),
        Nack(of_type=0x10, of_seq=4, reason=2, value=4),
        Status(active_slot=1, update_state=0, active_version=4, other_version=3, lines=52000, predictions=51987,
               frames_ok=104012, frames_rejected=3, updates=2, uptime_ms=61250),
        ControllerStatus(lines=12000, predictions=11990, frames_lost=10, predictions_late=2, samples=1500, relayed=120,
                         uptime_ms=61000, frames_ok=24100, rejected=(0, 1, 0, 3, 0, 0, 0, 0, 0, 0)),  # cobs 1, crc 3
        Heartbeat(uptime_ms=61250),
        Error(code=2, text="watchdog: no PREDICTION for 20 ms"),
    )


def example_frames() -> tuple[tuple[Message, bytes], ...]:
    """Each example message and its frame (sequence number = its position), delimiter included."""
    return tuple((message, encode(message, seq)) for seq, message in enumerate(examples()))


__all__ = ["example_frames", "examples"]
