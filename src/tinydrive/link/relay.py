"""A faulty wire: a relay between two serial ports that drops, duplicates and corrupts bytes at a given rate.

A real UART loses bytes to noise, overruns and loose connectors; this relay makes that reproducible.
Every byte crossing it, either way, is independently dropped, sent twice, or sent with one bit flipped,
each with probability ``rate / 3`` (so ``rate`` is the chance that a byte is damaged at all), from a
seeded generator; what it did is counted per direction and kind. ``tinydrive link relay A B --faults
RATE`` runs one between two serial URLs::

    relay = Relay(open_port("unix:///run/uart0.sock"), open_pty(), rate=1e-3, seed=0)
    relay.start()      # two threads, one per direction
    ...                # talk to the device through relay's second port
    relay.stop(); relay.counts
"""

from __future__ import annotations

import random
import threading
from dataclasses import dataclass, field

from tinydrive.errors import ConfigError

#: What the relay can do to a byte.
FAULTS = ("dropped", "duplicated", "corrupted")


@dataclass
class RelayCounts:
    """Bytes relayed per direction (``a->b``, ``b->a``) and the faults made, per direction and kind."""

    bytes: dict[str, int] = field(default_factory=lambda: {"a->b": 0, "b->a": 0})
    faults: dict[str, dict[str, int]] = field(default_factory=lambda: {
        d: {kind: 0 for kind in FAULTS} for d in ("a->b", "b->a")})

    def to_json(self) -> dict:
        """Every counter, JSON-ready."""
        return {"bytes": dict(self.bytes), "faults": {d: dict(k) for d, k in self.faults.items()}}


class Relay:
    """Copies every byte from port ``a`` to port ``b`` and back, damaging each at ``rate`` (see the module
    docstring). Ports are pyserial-like (``read(n)`` with a timeout, ``write``, ``in_waiting``).

    Raises:
        ConfigError: ``rate`` outside [0, 1].
    """

    def __init__(self, a, b, rate: float = 0.0, seed: int = 0) -> None:
        if not 0.0 <= rate <= 1.0:
            raise ConfigError(f"relay fault rate = {rate!r}: expected a probability from 0 to 1")
        self.a, self.b, self.rate = a, b, rate
        self.counts = RelayCounts()
        self.error: str | None = None
        self._stop = threading.Event()
        self._rngs = {"a->b": random.Random(f"{seed}:a->b"), "b->a": random.Random(f"{seed}:b->a")}
        self._threads = [threading.Thread(target=self._pump, args=(a, b, "a->b"), daemon=True),
                         threading.Thread(target=self._pump, args=(b, a, "b->a"), daemon=True)]

    def damage(self, data: bytes, direction: str) -> bytes:
        """``data`` as it arrives on the far side: each byte dropped, doubled or bit-flipped at the rate."""
        if self.rate == 0.0:
            self.counts.bytes[direction] += len(data)
            return data
        rng, faults = self._rngs[direction], self.counts.faults[direction]
        out = bytearray()
        for byte in data:
            draw = rng.random()
            if draw < self.rate / 3:
                faults["dropped"] += 1
            elif draw < 2 * self.rate / 3:
                faults["duplicated"] += 1
                out += bytes((byte, byte))
            elif draw < self.rate:
                faults["corrupted"] += 1
                out.append(byte ^ (1 << rng.randrange(8)))
            else:
                out.append(byte)
        self.counts.bytes[direction] += len(data)
        return bytes(out)

    def _pump(self, source, sink, direction: str) -> None:
        try:
            while not self._stop.is_set():
                data = source.read(max(1, source.in_waiting))
                if data:
                    sink.write(self.damage(data, direction))
        except Exception as exc:  # a port that failed or closed ends the relay; the reason is kept
            if not self._stop.is_set():
                self.error = f"{direction}: {exc}"
                self._stop.set()

    def start(self) -> "Relay":
        """Start relaying (two threads); return self."""
        for thread in self._threads:
            thread.start()
        return self

    def stopped(self) -> bool:
        """Whether the relay has stopped (asked to, or a port failed: see ``error``)."""
        return self._stop.is_set()

    def stop(self) -> RelayCounts:
        """Stop relaying and return the counts."""
        self._stop.set()
        for thread in self._threads:
            if thread.is_alive():
                thread.join(5)
        return self.counts


def run_relay(a_url: str, b_url: str | None, rate: float, seed: int = 0, seconds: float | None = None,
              announce=print) -> RelayCounts:
    """Relay between the serial URLs ``a_url`` and ``b_url`` (None: a new pseudo-terminal, its path announced),
    damaging bytes at ``rate``, until ``seconds`` pass, a port fails, or Ctrl-C; return the counts.

    Raises:
        LinkError: a URL cannot be opened. ConfigError: a rate outside [0, 1].
    """
    import signal
    import threading
    import time

    from tinydrive.link.transport import open_port, open_pty

    a = open_port(a_url)
    b = open_pty() if b_url is None else open_port(b_url)
    interrupted = threading.Event()
    # Ctrl-C (SIGINT) ends the relay through an event the loop waits on, whichever thread the signal reaches
    previous = signal.signal(signal.SIGINT, lambda *_: interrupted.set()) \
        if threading.current_thread() is threading.main_thread() else None
    try:
        announce(b.name if b_url is None else b_url)
        relay = Relay(a, b, rate, seed).start()
        deadline = None if seconds is None else time.monotonic() + seconds
        while not relay.stopped() and not interrupted.is_set() and (deadline is None or time.monotonic() < deadline):
            interrupted.wait(0.05)
        counts = relay.stop()
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)
    if relay.error:
        announce(f"the relay stopped: {relay.error}")
    for port in (a, b):
        try:
            port.close()
        except OSError:
            pass
    return counts


__all__ = ["FAULTS", "Relay", "RelayCounts", "run_relay"]
