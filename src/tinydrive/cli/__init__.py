"""The ``tinydrive`` command line: parses arguments and calls the library.

One module per command group (:mod:`.data`, :mod:`.sim`, :mod:`.expert`, :mod:`.train` for
train/eval/quantize/export, :mod:`.loop`, :mod:`.targets`, :mod:`.jobs` for demo/reproduce/sweep,
:mod:`.models`), the options they share in :mod:`.options`; each command parses, calls one
library function and prints.

Every expected failure (bad data, a bad option, a full or read-only disk, an
output another command is writing, ...) is printed to stderr as one clear
message naming the file, field or value, with exit code 1. Anything else is a
bug: one line "internal error ... rerun with --debug" and exit code 70.
``--debug`` (or ``TINYDRIVE_DEBUG=1``) shows the traceback instead.
"""

from __future__ import annotations

import logging
import os
import sys

import typer

from tinydrive.cli import car, data, expert, jobs, link, loop, models, robustness, sim, targets, train
from tinydrive.cli.options import Messages, err
from tinydrive.errors import TinydriveError, printable

app = typer.Typer(
    help="tinydrive: tiny CNNs that drive a line-scan mini-vehicle robustly.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)
for group in (data, sim, expert, loop, targets, link, car):
    app.add_typer(group.app, name=group.NAME)
for group in (models, train, robustness, jobs):
    for name, command in group.COMMANDS.items():
        app.command(name)(command)

_state = {"debug": bool(os.environ.get("TINYDRIVE_DEBUG"))}

#: Exit code of an unexpected exception (a bug): EX_SOFTWARE of sysexits.h.
EXIT_INTERNAL = 70


@app.callback()
def _main(debug: bool = typer.Option(False, "--debug", help="Show tracebacks on errors.")) -> None:
    if debug:
        _state["debug"] = True


#: Click's base exception (typer may vendor click: take it from typer's own BadParameter).
_ClickException = next(c for c in typer.BadParameter.__mro__ if c.__name__ == "ClickException")


def _failed(exc: BaseException) -> int:
    """Print an exception that ended a command as one line on stderr; return the exit code."""
    from tinydrive.storage import os_reason

    if isinstance(exc, _ClickException):
        command = getattr(getattr(exc, "ctx", None), "command_path", "tinydrive")
        err(f"error: {exc.format_message()} (see `{command} --help`)")
        return exc.exit_code
    if isinstance(exc, typer.Abort):
        err("aborted")
        return 1
    if isinstance(exc, KeyboardInterrupt):
        err("interrupted")
        return 130
    if _state["debug"]:
        raise exc
    if isinstance(exc, TinydriveError):
        err(f"error: {exc}")
    elif isinstance(exc, MemoryError):
        err("error: out of memory: reduce the sizes asked for (--cars, --per-class, --frames, --batch-size)")
    elif isinstance(exc, OSError):  # the environment refused something: a full or read-only disk, a permission
        where = exc.filename if exc.filename is not None else "tinydrive"
        err(f"error: {printable(str(where))}: {os_reason(exc)}")
    else:  # anything else is a bug: one line, the traceback on request
        first = (str(exc).splitlines() or [""])[0][:200]
        err(f"internal error ({type(exc).__name__}: {printable(first)}); rerun with --debug for the traceback "
            "and report it")
        return EXIT_INTERNAL
    return 1


def main() -> None:
    """Entry point of the ``tinydrive`` console script (see the module docstring for exit codes)."""
    messages = logging.getLogger("tinydrive")
    if not any(isinstance(h, Messages) for h in messages.handlers):
        messages.addHandler(Messages())
    messages.setLevel(logging.INFO)
    messages.propagate = False
    _state["debug"] = bool(os.environ.get("TINYDRIVE_DEBUG")) or "--debug" in sys.argv[1:]
    try:
        code = app(standalone_mode=False)
    except (Exception, KeyboardInterrupt, typer.Abort) as exc:  # noqa: BLE001 - each kind is reported by _failed
        sys.exit(_failed(exc))
    if code == 130:  # typer turns Ctrl-C (SIGINT) into an exit code of 130, silently
        err("interrupted")
    if isinstance(code, int) and code:
        sys.exit(code)
