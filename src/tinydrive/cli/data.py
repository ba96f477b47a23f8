"""``tinydrive data``: datasets in the published layout."""

from __future__ import annotations

from pathlib import Path

import typer

from tinydrive.cli.options import json_option, out, print_json

NAME = "data"
app = typer.Typer(help="Inspect datasets in the published layout.", no_args_is_help=True)


@app.command("audit")
def data_audit(
    paths: list[Path] = typer.Argument(..., help="Dataset folders or .tar.gz archives."),
    as_json: bool = json_option(),
    no_cache: bool = typer.Option(False, "--no-cache", help="Decode every file again."),
) -> None:
    """Counts per split and state, duplicate rows, train/test leakage, and every bad file.

    Exits with status 1 when any file is bad.
    """
    from tinydrive.data import LoadConfig
    from tinydrive.data.audit import audit

    report = audit(paths, LoadConfig(cache=not no_cache))
    if as_json:
        print_json(report.to_json())
    else:
        out(report.render())
    if not report.ok:
        raise typer.Exit(1)
