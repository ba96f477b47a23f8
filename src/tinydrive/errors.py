"""Typed exceptions of tinydrive: every error the package raises on purpose.

Each message names the file, field or value that was wrong and what was
expected. The CLI prints ``str(error)`` to stderr and exits non-zero.
"""

from __future__ import annotations

from dataclasses import dataclass


class TinydriveError(Exception):
    """Base class of every error tinydrive raises deliberately."""


class ConfigError(TinydriveError, ValueError):
    """A configuration value is out of range or of the wrong kind."""


class UnknownStateError(TinydriveError, KeyError):
    """A state name or index that is not one of the seven states."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


@dataclass(frozen=True)
class Problem:
    """One thing wrong with a dataset: where it is and why it is wrong."""

    file: str
    reason: str

    def __str__(self) -> str:
        return f"{self.file}: {self.reason}"

    def to_json(self) -> dict[str, str]:
        """Return ``{"file": ..., "reason": ...}``."""
        return {"file": self.file, "reason": self.reason}


class DatasetError(TinydriveError):
    """A dataset could not be read as the published layout.

    ``problems`` lists every bad file or folder found (not only the first).
    """

    def __init__(self, message: str, problems: list[Problem] | None = None):
        self.problems = list(problems or [])
        self.message = message
        super().__init__(self._render())

    def _render(self) -> str:
        if not self.problems:
            return self.message
        shown = self.problems[:20]
        lines = [self.message] + [f"  {p}" for p in shown]
        if len(self.problems) > len(shown):
            lines.append(f"  ... and {len(self.problems) - len(shown)} more")
        return "\n".join(lines)


class ModelError(TinydriveError):
    """An unknown network, or weights that do not fit the network."""


class RunError(TinydriveError):
    """A run directory is missing, incomplete or inconsistent."""


class CollectionError(RunError):
    """A loop collection that cannot reach its target: its rate so far (frames kept of frames visited)
    and the bound it would pass are named."""


class TrackError(ConfigError):
    """A circuit description that cannot be built: names the file, piece and field."""


class SimError(TinydriveError):
    """A simulator or expert used outside what it supports (bad shapes, unknown options)."""


class StorageError(TinydriveError):
    """A file or folder could not be written or claimed: full or read-only disk, a path that
    is not a folder, an output another command is writing. Names the path and the reason."""


class TargetError(TinydriveError):
    """A microcontroller build or run that cannot be done: a missing toolchain or emulator (what to
    install), an unknown board or backend (the known ones listed), a firmware that failed or hung."""


class LinkError(TinydriveError):
    """The vehicle link cannot do what was asked: a message that cannot be encoded (the field named), a
    serial URL that cannot be opened, a device that did not answer in time or refused a request (its
    reason), a model image that does not verify."""


class CarError(TinydriveError):
    """The emulated car stopped driving: a processor that hung, exited or closed its socket, or said it
    could not go on. Names the processor (controller, accelerator) and what it did; the samples already
    received are kept."""


class PrerequisiteError(TinydriveError):
    """A job cannot start: a part one of its stages needs (a compiler, the emulator, data, disk space) is
    missing. Lists what was found and what is missing, with how to get it; nothing was run."""


def printable(text: str) -> str:
    """Return ``text`` safe to print: bytes of a file name that are not UTF-8 (surrogate escapes) as ``\\xNN``."""
    try:
        text.encode("utf-8")
        return text
    except UnicodeEncodeError:
        pass
    try:
        return text.encode("utf-8", "surrogateescape").decode("utf-8", "backslashreplace")
    except UnicodeEncodeError:  # a lone surrogate that is not an escaped byte
        return text.encode("utf-8", "backslashreplace").decode("utf-8")
