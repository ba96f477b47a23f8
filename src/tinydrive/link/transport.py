"""Link endpoints over pyserial: any serial URL carries frames.

``serial_for_url`` opens a device (``/dev/ttyUSB0``), one end of a
pseudo-terminal pair (``/dev/pts/5``), a TCP socket (``socket://127.0.0.1:PORT``)
or an in-process loop (``loop://``); a real car's serial cable and the emulated
car's character devices use the same :class:`Endpoint`.

>>> from tinydrive.link import Heartbeat
>>> from tinydrive.link.transport import open_endpoint
>>> with open_endpoint("loop://") as end:
...     _ = end.send(Heartbeat(uptime_ms=1))
...     [frame.message for frame in end.receive(timeout_s=0.5)]
[Heartbeat(uptime_ms=1)]
"""

from __future__ import annotations

import fcntl
import os
import select
import struct
import termios
import time
import tty
from typing import Callable, Iterator

from tinydrive.errors import LinkError
from tinydrive.link.codec import Decoder, Encoder, Frame
from tinydrive.link.messages import Message

#: The package of tinydrive's own pyserial URL handlers (``unix://``).
_HANDLERS = "tinydrive.link.urlhandler"
#: The baud rates the docs' tables use: the paper car's UART default and a fast setting.
BAUD_RATES = (115_200, 921_600)
#: Bits on the wire per byte with 8N1 framing (start bit, 8 data bits, stop bit).
BITS_PER_BYTE = 10


def open_port(url: str, baudrate: int = 115_200, timeout_s: float = 0.05):
    """A pyserial port for ``url`` (anything ``serial.serial_for_url`` takes, and ``unix:///PATH``), opened.

    Raises:
        LinkError: pyserial is missing, or the port cannot be opened (the URL and pyserial's reason).
    """
    try:
        import serial
    except ImportError:  # pragma: no cover - a declared dependency
        raise LinkError("pyserial is not installed: pip install pyserial") from None
    if _HANDLERS not in serial.protocol_handler_packages:
        serial.protocol_handler_packages.append(_HANDLERS)  # unix:///PATH (tinydrive.link.urlhandler)
    try:
        # exclusive: a second program on the same port would steal half of the replies; it is refused instead
        return serial.serial_for_url(url, baudrate=baudrate, timeout=timeout_s, write_timeout=5.0, exclusive=True)
    except (serial.SerialException, ValueError, OSError) as exc:
        busy = " (another program has it open)" if "exclusively lock" in str(exc) else ""
        raise LinkError(f"cannot open the serial URL {url!r}{busy}: {exc}") from None


class Endpoint:
    """One end of a link: sends messages (numbered by its :class:`Encoder`) and decodes what arrives.

    ``port`` is any object with pyserial's ``read(n)``, ``write(data)``, ``in_waiting`` and ``close()``.
    """

    def __init__(self, port, name: str = "") -> None:
        self.port = port
        self.name = name or getattr(port, "name", "") or getattr(port, "port", "") or "port"
        self.encoder = Encoder()
        self.decoder = Decoder()
        self.sent = 0
        self.sent_bytes = 0

    def __enter__(self) -> "Endpoint":
        return self

    def __exit__(self, *_exc) -> None:
        self.close()

    def close(self) -> None:
        """Close the port."""
        self.port.close()

    def send(self, message: Message) -> int:
        """Send ``message`` as the next frame; return its sequence number.

        Raises:
            LinkError: the message cannot be encoded, or the port refused the write.
        """
        frame = self.encoder.encode(message)
        self.write(frame)
        self.sent += 1
        return self.encoder.seq

    def write(self, data: bytes) -> None:
        """Write raw bytes to the port (frames made elsewhere, or noise in a test).

        Raises:
            LinkError: the port refused the write (its reason).
        """
        try:
            self.port.write(data)
            self.port.flush()
        except Exception as exc:  # pyserial raises SerialException, SerialTimeoutException or OSError
            raise LinkError(f"{self.name}: writing {len(data)} bytes failed: {exc}") from None
        self.sent_bytes += len(data)

    def read_available(self) -> bytes:
        """The bytes waiting, or those that arrive within the port's timeout (empty if none).

        Raises:
            LinkError: the port failed (its reason).
        """
        try:
            waiting = self.port.in_waiting
            data = self.port.read(max(1, waiting))
            if data and self.port.in_waiting:
                data += self.port.read(self.port.in_waiting)
        except Exception as exc:
            raise LinkError(f"{self.name}: reading failed: {exc}") from None
        return data

    def receive(self, timeout_s: float = 0.0, until: Callable[[Frame], bool] | None = None) -> list[Frame]:
        """The frames decoded within ``timeout_s`` (returning as soon as one satisfies ``until``)."""
        deadline = time.monotonic() + timeout_s
        frames: list[Frame] = []
        while True:
            data = self.read_available()
            if data:
                got = self.decoder.feed_frames(data)
                frames.extend(got)
                if until is not None and any(until(f) for f in got):
                    return frames
            if time.monotonic() >= deadline:
                return frames

    def frames(self, idle_s: float = 0.05) -> Iterator[Frame | None]:
        """Frames as they arrive, forever; None whenever ``idle_s`` passes with nothing decoded."""
        while True:
            got = self.receive(idle_s)
            if not got:
                yield None
            yield from got

    def request(self, message: Message, answers: tuple[type[Message], ...], timeout_s: float = 1.0,
                retries: int = 3) -> Message:
        """Send ``message`` and return the first answer of one of the types ``answers`` that refers to it.

        An ACK or NACK refers to a request by its type and sequence number; any other answer type is taken
        as it comes. Without an answer in ``timeout_s`` the message is sent again, with a new sequence
        number (0 again while the peer has answered nothing), up to ``retries`` more times; the device's
        requests are all safe to repeat.

        Raises:
            LinkError: no answer after every try (how many tries and how long).
        """
        for attempt in range(retries + 1):
            if attempt and self.decoder.stats.accepted == 0:
                # nothing answered yet: perhaps our first frame (0, a restart) was lost, and the peer still
                # counts from our previous session, so anything but 0 would be stale to it; start again at 0
                self.encoder.restart()
            seq = self.send(message)

            def answers_it(frame: Frame, seq=seq) -> bool:
                reply = frame.message
                if not isinstance(reply, answers):
                    return False
                if hasattr(reply, "of_seq"):
                    return reply.of_type == message.TYPE and reply.of_seq == seq
                return True

            for frame in self.receive(timeout_s, until=answers_it):
                if answers_it(frame):
                    return frame.message
        names = "/".join(a.NAME for a in answers)
        raise LinkError(f"{self.name}: no {names} answered {message.NAME} in {retries + 1} tries of "
                        f"{timeout_s:g} s each")


def open_endpoint(url: str, baudrate: int = 115_200, timeout_s: float = 0.05, pace: bool = False) -> Endpoint:
    """An :class:`Endpoint` on the serial URL ``url`` (see :func:`open_port`); ``pace``: writes leave no
    faster than ``baudrate`` allows (for a pseudo-terminal or a socket, which have no baud rate).

    Raises:
        LinkError: the port cannot be opened.
    """
    port = open_port(url, baudrate, timeout_s)
    return Endpoint(PacedPort(port, baudrate) if pace else port, name=url)


def wire_seconds(n_bytes: int, baudrate: int) -> float:
    """Seconds that ``n_bytes`` take on a UART at ``baudrate`` with 8N1 framing."""
    return n_bytes * BITS_PER_BYTE / baudrate




class PtyPort:
    """The controlling end of a pseudo-terminal pair, with pyserial's port methods.

    :func:`open_pty` makes one: the other end is a path (``/dev/pts/N``) that any program opens as a
    serial port. A pseudo-terminal has no baud rate; ``baudrate`` only paces writes (see
    :class:`PacedPort`) when asked.
    """

    #: How long a write waits for the other end to read before it fails.
    write_timeout_s = 5.0

    def __init__(self, master: int, slave: int, path: str, timeout_s: float = 0.05) -> None:
        self.fd, self._slave, self.name, self.timeout = master, slave, path, timeout_s
        self.port = f"pty:{path}"

    @property
    def in_waiting(self) -> int:
        """Bytes ready to read."""

        return struct.unpack("i", fcntl.ioctl(self.fd, termios.FIONREAD, b"\0\0\0\0"))[0]

    def read(self, n: int = 1) -> bytes:
        """Up to ``n`` bytes: what is ready, else what arrives within the timeout (may be empty)."""

        ready, _, _ = select.select([self.fd], [], [], self.timeout)
        return os.read(self.fd, n) if ready else b""

    def write(self, data: bytes) -> int:
        """Write every byte of ``data``.

        Raises:
            OSError: the other end has read nothing for ``write_timeout_s`` (the pseudo-terminal's buffer is
                full: nobody is reading it), instead of waiting for ever.
        """

        view = memoryview(data)
        while view:
            _, ready, _ = select.select([], [self.fd], [], self.write_timeout_s)
            if not ready:
                raise OSError(f"{self.name}: nothing read the pseudo-terminal for {self.write_timeout_s:g} s "
                              f"({len(view)} bytes not written)")
            view = view[os.write(self.fd, view):]
        return len(data)

    def flush(self) -> None:
        """Nothing to flush (writes go straight to the kernel)."""

    def close(self) -> None:
        """Close both ends."""

        for fd in (self.fd, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass


def open_pty(timeout_s: float = 0.05) -> PtyPort:
    """A new pseudo-terminal pair in raw mode: the returned port, and its other end at ``port.name``.

    Raises:
        LinkError: the system has no pseudo-terminals (its reason).
    """

    try:
        master, slave = os.openpty()
        tty.setraw(slave)  # no echo, no line editing, no CR/LF translation: every byte passes as it is
        tty.setraw(master)
        path = os.ttyname(slave)
    except OSError as exc:
        raise LinkError(f"cannot open a pseudo-terminal pair: {exc}") from None
    return PtyPort(master, slave, path, timeout_s)


class PacedPort:
    """A port whose writes leave no faster than a UART at ``baudrate`` (8N1) would send them.

    A pseudo-terminal or a socket moves bytes at memory speed; pacing the writes makes a transfer over
    one take the time it would take on a serial line, turnarounds included.
    """

    def __init__(self, port, baudrate: int) -> None:
        self._port, self.baudrate = port, baudrate
        self._free_at = 0.0

    def __getattr__(self, name: str):
        return getattr(self._port, name)

    def write(self, data: bytes) -> int:
        """Deliver ``data`` when its last byte would have arrived: after the line is free and the bytes'
        wire time has passed (a frame can only be decoded once its delimiter arrives)."""
        now = time.monotonic()
        self._free_at = max(now, self._free_at) + wire_seconds(len(data), self.baudrate)
        time.sleep(max(0.0, self._free_at - now))
        return self._port.write(data)


def serve(endpoint: Endpoint, handler: Callable[[bytes], bytes], seconds: float | None = None,
          stop: Callable[[], bool] | None = None) -> int:
    """Feed every byte that arrives at ``endpoint`` to ``handler`` and write back what it returns, until
    ``seconds`` have passed or ``stop()`` is true; return the bytes received.

    Raises:
        LinkError: the port failed (its reason).
    """
    deadline = None if seconds is None else time.monotonic() + seconds
    received = 0
    while (deadline is None or time.monotonic() < deadline) and not (stop is not None and stop()):
        data = endpoint.read_available()
        if data:
            received += len(data)
            reply = handler(data)
            if reply:
                endpoint.write(reply)
    return received


__all__ = ["BAUD_RATES", "BITS_PER_BYTE", "Endpoint", "PacedPort", "PtyPort", "open_endpoint", "open_port", "open_pty",
           "serve", "wire_seconds"]
