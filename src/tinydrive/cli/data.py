"""``tinydrive data``: datasets in the published layout."""

from __future__ import annotations

from pathlib import Path

import typer

from tinydrive.cli.options import json_option, out, print_json

NAME = "data"
app = typer.Typer(help="Inspect datasets in the published layout; pass raw ones through its table.",
                  no_args_is_help=True)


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


@app.command("lut")
def data_lut(
    path: Path = typer.Argument(..., help="A dataset of raw sensor values (folder or .tar.gz, the published layout)."),
    out_dir: Path = typer.Option(..., "--out", "-o", help="Where to write the new dataset (no file is overwritten)."),
    as_json: bool = json_option(),
) -> None:
    """Pass a raw recording through the published lookup table, as the published sets were: the lines a student
    trains on (`train --data`) and reads on the car. A team's raw recordings, calibrated on with `expert
    calibrate --raw`, are trained on through this."""
    from tinydrive.data.lut import write_through_table

    result = write_through_table(path, out_dir)
    if as_json:
        print_json(result)
    else:
        out(f"wrote {result['out']}: {result['files']} lines through the table "
            f"({', '.join(f'{k} {v}' for k, v in result['per_split'].items())})")
