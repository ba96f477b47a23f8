"""What every command group shares: the choice enums, the options spelled once, parsing, printing.

One option name means one thing across the CLI: ``--data`` is a dataset (a folder or
``.tar.gz``), ``--sets`` a folder holding the published sets, ``--resume`` the flag that continues
the run in ``--out``, ``--schedule`` a training preset, ``--schedule-file`` a loop schedule,
``--engine`` the training engine and ``--backend`` what runs a firmware's layers. An old spelling
where it meant the other thing is kept as a hidden option that refuses with the new name
(:func:`renamed_option`).
"""

from __future__ import annotations

import json
import logging
from enum import Enum
from typing import Any, Optional

import typer

from tinydrive.car.drive import DRIVERS
from tinydrive.car.generate import LABELS
from tinydrive.errors import ConfigError, printable
from tinydrive.loop.replay import REPLAY_BASES
from tinydrive.loop.rules import RULES
from tinydrive.nets.models import MODEL_NAMES
from tinydrive.quant.model import SCHEMES
from tinydrive.quant.quantize import CALIBRATIONS
from tinydrive.targets.firmware import KERNEL_BACKENDS
from tinydrive.train.init import INIT_POLICIES
from tinydrive.train.schedule import PRESETS
from tinydrive.train.trainer import ENGINE_CHOICES


def _choices(name: str, values) -> type[Enum]:
    """An enum of the library's own names for a fixed choice (click checks it before any work starts)."""
    return Enum(name, {v.replace("-", "_"): v for v in values}, type=str)


Model = _choices("Model", MODEL_NAMES)
SchedulePreset = _choices("SchedulePreset", PRESETS)
InitPolicy = _choices("InitPolicy", INIT_POLICIES)
Engine = _choices("Engine", ENGINE_CHOICES)
Scheme = _choices("Scheme", SCHEMES)
Calibration = _choices("Calibration", CALIBRATIONS)
Label = _choices("Label", LABELS)
Rule = _choices("Rule", RULES)
Driver = _choices("Driver", DRIVERS)
ReplayBase = _choices("ReplayBase", REPLAY_BASES)
KernelBackend = _choices("KernelBackend", KERNEL_BACKENDS)


def value(choice: Optional[Enum]) -> Optional[str]:
    """The library's name of a choice, None when none was given."""
    return None if choice is None else choice.value


# -- printing ------------------------------------------------------------------


def print_json(obj: Any) -> None:
    typer.echo(json.dumps(obj, indent=1))


def err(message: str) -> None:
    typer.echo(printable(message), err=True)


def out(text: str) -> None:
    """Print to stdout; file names that are not UTF-8 as ``\\xNN`` (never an encoding error)."""
    typer.echo(printable(text))


class Messages(logging.Handler):
    """Print the library's warnings and notes (``logging.getLogger("tinydrive")``) as plain lines on stderr."""

    def emit(self, record: logging.LogRecord) -> None:
        err(record.getMessage())


# -- parsing -------------------------------------------------------------------


def parse_seeds(text: Optional[str]) -> Optional[tuple[int, ...]]:
    """``"0,1,2"`` as seeds (None stays None: not given)."""
    from tinydrive.validate import check_seeds

    if text is None:
        return None
    try:
        seeds = tuple(int(s) for s in text.split(",") if s.strip())
    except ValueError:
        raise ConfigError(f"--seeds {text!r}: expected comma-separated integers such as 0,1,2") from None
    return check_seeds(seeds, "--seeds")


def parse_models(text: Optional[str]) -> Optional[tuple[str, ...]]:
    """``"vnn1,vnn4"`` as network names (None stays None: not given)."""
    if text is None:
        return None
    names = tuple(n.strip().lower() for n in text.split(",") if n.strip())
    unknown = [n for n in names if n not in MODEL_NAMES]
    if unknown or not names:
        raise ConfigError(f"--models {text!r}: expected comma-separated names of {', '.join(MODEL_NAMES)}")
    return names


# -- options spelled once ------------------------------------------------------


def renamed_option(old: str, new: str, meaning: str):
    """A hidden ``old`` option that refuses at once, naming ``new`` (what ``old`` meant here before)."""
    def refuse(given: Optional[str]) -> None:
        if given is not None:
            raise typer.BadParameter(f"{old} is not an option of this command any more: {meaning} is {new}")

    return typer.Option(None, old, hidden=True, callback=refuse, help=f"Refused: use {new}.")


def json_option():
    return typer.Option(False, "--json", help="Machine-readable output on stdout.")


def skip_bad_option():
    return typer.Option(False, "--skip-bad", help="Load the good files, list the bad ones.")


def allow_missing_option():
    return typer.Option(False, "--allow-missing-states", help="Use a set whose splits lack some of the seven "
                        "states (recorded in the run) instead of refusing it.")


def quiet_option():
    return typer.Option(False, "--quiet", "-q", help="No progress bar.")


def seed_option(what: str):
    return typer.Option(0, "--seed", help=f"Seed of {what}: everything random derives from it.")


def sets_option(help_text: str = "The folder holding the published sets (Dset-2.0, Dset-2.0+I1..I3, Dset-1.5, "
                "Dset-1.0; folders or .tar.gz)."):
    return typer.Option(..., "--sets", help=help_text)


def models_option(help_text: str, default: Optional[str] = ",".join(MODEL_NAMES)):
    return typer.Option(default, "--models", help=help_text)


def seeds_option(help_text: str = "Comma-separated seeds, one student each.", default: Optional[str] = "0,1,2"):
    return typer.Option(default, "--seeds", help=help_text)


def quantized_argument():
    return typer.Argument(..., metavar="Q", help="A quantized run (directory) or one .int8.safetensors.")


def model_seed_option():
    return typer.Option(None, "--model-seed", help="Which seed of the quantized run (default: the first).")


def old_model_seed_option():
    return renamed_option("--seed", "--model-seed", "which seed of the quantized run")


def circuit_option():
    return typer.Option("figure-eight", "--circuit", help="Built-in circuit name or a .yaml/.json file.")


def light_option(default_text: str):
    return typer.Option(None, "--light", help=f"White level in DN per ms: a number (fixed) or LOW,HIGH (drawn per "
                        f"session); default {default_text}.")
