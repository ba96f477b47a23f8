"""Checks of the values tinydrive reads back: run.json, quant.json, safetensors metadata, seeds, YAML.

A stored file may have been edited, truncated or written by another
version. Each check names the file, the field and the value that is wrong
and what was expected, and raises the error class the caller gives (a
:class:`~tinydrive.errors.RunError` for a run, a
:class:`~tinydrive.errors.ModelError` for a weights file, ...).

The parsers (:func:`parse_json`, :func:`parse_yaml`) refuse documents nested
deeper than :data:`MAX_NESTING`, and YAML whose aliases would expand it past
:data:`MAX_YAML_VALUES`, before anything is built from them.
"""

from __future__ import annotations

import json
import math
import re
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


def check_seeds(values: Any, name: str = "seeds", error: type[TinydriveError] = ConfigError) -> tuple[int, ...]:
    """Return ``values`` as a tuple of seeds: at least one, each :func:`check_seed`, no two alike.

    Raises:
        error: naming ``name``, the value and what was expected.
    """
    try:
        seeds = tuple(values)
    except TypeError:
        raise error(f"{name} = {printable(repr(values))}: expected a list of seeds") from None
    if not seeds:
        raise error(f"{name}: expected at least one seed")
    seeds = tuple(check_seed(s, name, error) for s in seeds)
    if len(set(seeds)) != len(seeds):
        raise error(f"{name} {list(seeds)}: expected distinct seeds")
    return seeds


def finite_number(value: Any, low: float | None = None, high: float | None = None) -> bool:
    """Whether ``value`` is a finite int or float (not a bool) within ``[low, high]`` (each bound optional)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return False
    try:
        if not math.isfinite(value):
            return False
    except OverflowError:  # an int too large for a float
        return False
    return (low is None or value >= low) and (high is None or value <= high)


#: What tinydrive writes and reads is nested a few levels (a loop.json's accuracy tables: 7). Python's parsers
#: recurse once per level and fail near 1,000 (a RecursionError), so a deeper document is refused before.
MAX_NESTING = 64

#: YAML aliases (``*name``) repeat a node without repeating its text: nine nested anchors of nine aliases
#: each (under 1 KB) stand for 9^9 values, which any walk over them (a check, an error message) expands.
#: A document may stand for at most this many values once expanded: twice what the largest file read
#: (1 MB, MAX_CIRCUIT_FILE_BYTES) holds without aliases (``[0,0,...]``: two bytes a value).
MAX_YAML_VALUES = 1_000_000


class _Refused(Exception):
    """A YAML document refused by a bound (its message says which, and where)."""


def json_nesting(text: str | bytes) -> int:
    """Return how deep the arrays and objects of JSON ``text`` nest (0 for a bare value), without parsing it.

    One linear pass (numpy over the bytes): a bracket counts unless it lies inside a string, a string
    running from an unescaped quote to the next (a quote is escaped by an odd run of backslashes).
    """
    import numpy as np

    data = np.frombuffer(text.encode("utf-8", "surrogatepass") if isinstance(text, str) else bytes(text), np.uint8)
    if data.size == 0:
        return 0
    index = np.arange(data.size)
    backslash = data == ord("\\")
    # the last position at or before i that is not a backslash: i - that = the run of backslashes ending at i
    last_other = np.maximum.accumulate(np.where(backslash, -1, index))
    run_before = np.zeros(data.size, np.int64)
    run_before[1:] = index[:-1] - last_other[:-1]
    quote = (data == ord('"')) & (run_before % 2 == 0)
    inside = (np.cumsum(quote) - quote) % 2 == 1  # after an odd number of quotes: within a string
    opening = ((data == ord("[")) | (data == ord("{"))) & ~inside
    closing = ((data == ord("]")) | (data == ord("}"))) & ~inside
    steps = opening.astype(np.int32) - closing.astype(np.int32)
    return max(0, int(np.cumsum(steps).max()))


def parse_json(text: str | bytes, where: str, error: type[TinydriveError]) -> Any:
    """Return the parsed JSON ``text`` read from ``where``.

    Raises:
        error: not JSON, or nested deeper than :data:`MAX_NESTING` (refused before it is parsed).
    """
    depth = json_nesting(text)
    if depth > MAX_NESTING:
        raise error(f"{where}: JSON nested {depth:,} levels deep: expected at most {MAX_NESTING} (refused before "
                    "it is parsed)")
    try:
        return json.loads(text)
    except (ValueError, UnicodeDecodeError) as exc:
        raise error(f"{where}: not valid JSON ({exc})") from None


def _yaml_loader():
    """PyYAML's SafeLoader (plain data, no objects) reading YAML 1.2 numbers, bounded.

    It refuses a document nested deeper than :data:`MAX_NESTING`, or whose aliases expand a node past
    :data:`MAX_YAML_VALUES` values or :data:`MAX_NESTING` levels, as each node is composed: before anything
    is constructed or expanded (the composed nodes are the text's own; an alias is a reference to one). A key
    given twice in a mapping is refused too (PyYAML keeps the last one).

    PyYAML follows YAML 1.1, where a float needs a dot (``1.0e12``), so it reads ``1e12`` as a string; YAML 1.2
    (and every other parser a user writes a file with) reads a number.
    """
    import yaml

    def at(mark) -> str:
        return f"line {mark.line + 1}, column {mark.column + 1}"

    class Loader(yaml.SafeLoader):
        def __init__(self, stream):
            super().__init__(stream)
            self.expanded: dict[int, tuple[int, int]] = {}  # id(node) -> (values, depth) once expanded
            self.depth = 0

        def compose_node(self, parent, index):
            event = self.peek_event()
            if isinstance(event, yaml.AliasEvent):
                node = super().compose_node(parent, index)
                if id(node) not in self.expanded:
                    raise _Refused(f"alias *{event.anchor} inside its own anchor ({at(event.start_mark)}): "
                                   "expected a document that ends")
                return node
            self.depth += 1
            if self.depth > MAX_NESTING:
                raise _Refused(f"nested deeper than {MAX_NESTING} levels ({at(event.start_mark)}): expected at "
                               f"most {MAX_NESTING}")
            try:
                node = super().compose_node(parent, index)
            finally:
                self.depth -= 1
            if isinstance(node, yaml.MappingNode):
                children = [child for pair in node.value for child in pair]
                keys = [(key.tag, key.value) for key, _ in node.value if isinstance(key, yaml.ScalarNode)]
                if len(set(keys)) != len(keys):  # PyYAML would keep the last one silently
                    twice = next(k for i, k in enumerate(keys) if k in keys[:i])[1]
                    raise _Refused(f"mapping at {at(event.start_mark)} gives the key {twice!r} twice: expected "
                                   "each key once")
            else:
                children = node.value if isinstance(node, yaml.SequenceNode) else []
            values = 1 + sum(self.expanded[id(child)][0] for child in children)
            depth = 1 + max((self.expanded[id(child)][1] for child in children), default=0)
            if values > MAX_YAML_VALUES:
                raise _Refused(f"aliases (*name) expand the node at {at(event.start_mark)} to {values:,} values: "
                               f"expected at most {MAX_YAML_VALUES:,} (refused before it is expanded)")
            if depth > MAX_NESTING:
                raise _Refused(f"aliases (*name) nest the node at {at(event.start_mark)} {depth:,} levels deep: "
                               f"expected at most {MAX_NESTING}")
            self.expanded[id(node)] = (values, depth)
            return node

    Loader.add_implicit_resolver(
        "tag:yaml.org,2002:float",
        re.compile(r"""^(?:[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?(?:[eE][-+]?[0-9]+)
                    |[-+]?(?:[0-9][0-9_]*)\.[0-9_]*
                    |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
                    |[-+]?\.(?:inf|Inf|INF)
                    |\.(?:nan|NaN|NAN))$""", re.X),
        list("-+0123456789."))
    return Loader


def parse_yaml(text: str, where: str, error: type[TinydriveError]) -> Any:
    """Return the parsed YAML ``text`` read from ``where`` (plain data only: PyYAML's safe subset, YAML 1.2 numbers
    such as ``1e12``).

    Raises:
        error: not YAML, nested deeper than :data:`MAX_NESTING`, or aliases that would expand it past
            :data:`MAX_YAML_VALUES` values (refused as it is read, before it is expanded); one line, with the
            line and column.
    """
    import yaml

    try:
        return yaml.load(text, Loader=_yaml_loader())
    except _Refused as exc:
        raise error(f"{where}: YAML {exc}") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        if getattr(exc, "problem", None) and mark is not None:
            context = f" ({exc.context})" if getattr(exc, "context", None) else ""
            reason = f"{exc.problem}{context}, line {mark.line + 1}, column {mark.column + 1}"
        else:
            reason = " ".join(str(exc).split())
        raise error(f"{where}: not valid YAML ({reason})") from None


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
        if not finite_number(value, low, high):
            raise self.fail(key, value, "a finite number" + _bounds(low, high))
        return float(value)

    def text(self, key: str, choices: tuple[str, ...] | None = None, default: Any = _MISSING) -> str:
        """Return a string field, one of ``choices`` when given."""
        value = self.get(key, default)
        if not isinstance(value, str) or (choices is not None and value not in choices):
            raise self.fail(key, value, f"one of {', '.join(choices)}" if choices else "a string")
        return value

    def seeds(self, key: str) -> list[int]:
        """Return a non-empty list of distinct seeds (:func:`check_seeds`)."""
        value = self.get(key)
        try:
            if not isinstance(value, list):
                raise ConfigError("not a list")
            return list(check_seeds(value, key))
        except ConfigError:
            raise self.fail(key, value, f"a non-empty list of distinct integer seeds from 0 to {MAX_SEED}") from None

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


def refuse_on_resume(given: dict[str, Any], options: dict[str, str], folder: Any, fresh: str) -> None:
    """Refuse options that a resumed run takes from its own stored configuration.

    ``given`` maps configuration fields to what the command line gave (None: not given),
    ``options`` the fields to their option names; ``fresh`` says how to start anew instead.

    Raises:
        ConfigError: naming ``folder`` and every option given, and where to start afresh instead.
    """
    conflicting = [options.get(name, name) for name, value in given.items() if value is not None]
    if conflicting:
        raise ConfigError(f"--resume continues {printable(str(folder))} with its stored configuration; drop "
                          f"{', '.join(conflicting)} (or {fresh})")
