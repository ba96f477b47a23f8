"""Checks of the values tinydrive reads back: run.json, quant.json, safetensors metadata, seeds.

A stored file may have been edited, truncated or written by another
version. Each check names the file, the field and the value that is wrong
and what was expected, and raises the error class the caller gives (a
:class:`~tinydrive.errors.RunError` for a run, a
:class:`~tinydrive.errors.ModelError` for a weights file, ...).
"""

from __future__ import annotations

import json
from typing import Any

from tinydrive.errors import ConfigError, TinydriveError, printable
from tinydrive.states import STATES

#: Seeds are unsigned 32-bit integers (what every generator in the package accepts, and what users type).
MAX_SEED = 2**32 - 1

_MISSING = object()


def check_int(value: Any, name: str, low: int, high: int, error: type[TinydriveError] = ConfigError) -> int:
    """Return ``value`` if it is an integer (not a bool) from ``low`` to ``high``, else raise ``error`` naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
        raise error(f"{name} = {value!r}: expected an integer from {low:,} to {high:,}")
    return value


def check_seed(value: Any, name: str = "seed", error: type[TinydriveError] = ConfigError) -> int:
    """Return ``value`` as a seed, or raise ``error`` naming ``name``: 0 <= seed <= 2^32 - 1."""
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= MAX_SEED:
        raise error(f"{name} = {printable(repr(value))}: expected an integer from 0 to {MAX_SEED} "
                    "(an unsigned 32-bit seed)")
    return int(value)


def parse_json(text: str | bytes, where: str, error: type[TinydriveError]) -> Any:
    """Return the parsed JSON ``text`` read from ``where``, or raise ``error`` saying it is not JSON."""
    try:
        return json.loads(text)
    except (ValueError, UnicodeDecodeError) as exc:
        raise error(f"{where}: not valid JSON ({exc})") from None


def _bounds(low: float | None, high: float | None) -> str:
    if low is not None and high is not None:
        return f" from {low} to {high}"
    if low is not None:
        return f" >= {low}"
    return f" <= {high}" if high is not None else ""


class Fields:
    """Typed access to a JSON object read from ``where``, each failure an ``error`` naming the field.

    Example::

        meta = Fields(json.loads(text), "runs/x/run.json", RunError)
        epochs = meta.integer("epochs_done", low=0)
    """

    def __init__(self, data: Any, where: str, error: type[TinydriveError], prefix: str = ""):
        if not isinstance(data, dict):
            raise error(f"{where}: {('field ' + repr(prefix) + ' ') if prefix else ''}is "
                        f"{type(data).__name__}, expected a JSON object")
        self.data, self.where, self.error, self.prefix = data, where, error, prefix

    def _name(self, key: str) -> str:
        return f"{self.prefix}.{key}" if self.prefix else key

    def fail(self, key: str, value: Any, expected: str) -> TinydriveError:
        """Return the error for field ``key`` holding ``value`` where ``expected`` was expected."""
        shown = printable(repr(value))
        if len(shown) > 80:
            shown = shown[:77] + "..."
        return self.error(f"{self.where}: field {self._name(key)!r} = {shown}: expected {expected}")

    def get(self, key: str, default: Any = _MISSING) -> Any:
        """Return the raw value of ``key`` (``default`` when absent, else an error)."""
        if key not in self.data:
            if default is _MISSING:
                raise self.error(f"{self.where}: missing field {self._name(key)!r}")
            return default
        return self.data[key]

    def integer(self, key: str, low: int | None = None, high: int | None = None, default: Any = _MISSING) -> int:
        """Return an integer field within ``[low, high]``."""
        value = self.get(key, default)
        if isinstance(value, bool) or not isinstance(value, int) or (low is not None and value < low) \
                or (high is not None and value > high):
            raise self.fail(key, value, "an integer" + _bounds(low, high))
        return value

    def number(self, key: str, low: float | None = None, high: float | None = None, default: Any = _MISSING) -> float:
        """Return a finite number field within ``[low, high]``."""
        value = self.get(key, default)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or value != value \
                or value in (float("inf"), float("-inf")) or (low is not None and value < low) \
                or (high is not None and value > high):
            raise self.fail(key, value, "a finite number" + _bounds(low, high))
        return float(value)

    def text(self, key: str, choices: tuple[str, ...] | None = None, default: Any = _MISSING) -> str:
        """Return a string field, one of ``choices`` when given."""
        value = self.get(key, default)
        if not isinstance(value, str) or (choices is not None and value not in choices):
            raise self.fail(key, value, f"one of {', '.join(choices)}" if choices else "a string")
        return value

    def seeds(self, key: str) -> list[int]:
        """Return a non-empty list of distinct seeds."""
        value = self.get(key)
        if not isinstance(value, list) or not value or any(
                isinstance(s, bool) or not isinstance(s, int) or not 0 <= s <= MAX_SEED for s in value) \
                or len(set(value)) != len(value):
            raise self.fail(key, value, f"a non-empty list of distinct integer seeds from 0 to {MAX_SEED}")
        return list(value)

    def classes(self, key: str, default: Any = _MISSING) -> list[str]:
        """Return the class list, which must be the seven states in tinydrive's order."""
        value = self.get(key, default)
        if value != list(STATES):
            raise self.fail(key, value, f"the seven states in order {list(STATES)}")
        return value

    def mapping(self, key: str, default: Any = _MISSING) -> "Fields":
        """Return a nested object field as :class:`Fields`."""
        return Fields(self.get(key, default), self.where, self.error, self._name(key))

    def items(self, key: str, default: Any = _MISSING) -> list[Any]:
        """Return a list field."""
        value = self.get(key, default)
        if not isinstance(value, list):
            raise self.fail(key, value, "a list")
        return value
