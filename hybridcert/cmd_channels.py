"""``hybridcert channels``: every channel of an MDF log, to write the mapping for ``replay`` (registers itself).

Per channel its name (and the other names a mapping may use), unit, sample count, rate and time span, as a Rich
table or as JSON. A bus-logged file (raw CAN frames) is listed decoded when ``--dbc`` databases are given, else its
raw frame channels (``CAN_DataFrame.ID``, ``.DataBytes``, ...). Only asammdf and numpy are loaded.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from hybridcert.base import HybridcertInputError
from hybridcert.cli import _user_errors, app
from hybridcert.options import DbcOption

if TYPE_CHECKING:
    from hybridcert.observer.mdf import ChannelInfo

CHANNEL_FORMATS = ("table", "json")
"""``--format`` of ``channels``."""

PIPED_WIDTH = 160
"""Width of the table when stdout is not a terminal."""


def _number(value: float, spec: str) -> str:
    return format(value, spec) if math.isfinite(value) else "-"


def channels_table(path: Path, infos: list[ChannelInfo], decoded: bool) -> Table:
    """The channels as a Rich table (name, other names, unit, samples, rate, median step, first and last time)."""
    table = Table(title=f"{escape(str(path))}: {len(infos)} channels" + (" (decoded with the DBC)" if decoded else ""))
    table.add_column("channel", no_wrap=True)
    table.add_column("also named", no_wrap=True)
    table.add_column("unit")
    table.add_column("samples", justify="right")
    table.add_column(escape("rate [Hz]"), justify="right")
    table.add_column(escape("median step [ms]"), justify="right")
    table.add_column(escape("first [s]"), justify="right")
    table.add_column(escape("last [s]"), justify="right")
    for c in infos:
        table.add_row(escape(c.name), escape("\n".join(c.aliases)), escape(c.unit) or "-", str(c.n_samples),
                      _number(c.rate_hz, ".6g"), _number(1e3 * c.median_step_s, ".6g"), _number(c.t_first_s, ".6f"),
                      _number(c.t_last_s, ".6f"))
    return table


@app.command()
def channels(
    log_file: Annotated[Path, typer.Argument(metavar="LOG", help="An ASAM MDF file (.mf4/.mdf/.dat).")],
    dbc: DbcOption = None,
    out_format: Annotated[str, typer.Option("--format", metavar="table|json", help="Output format.")] = "table",
) -> None:
    """List every channel of a log (unit, samples, rate, time span), to write the mapping for replay."""
    from hybridcert.observer.mdf import list_channels

    with _user_errors():
        fmt = out_format.strip().lower()
        if fmt not in CHANNEL_FORMATS:
            raise HybridcertInputError(f"--format: unknown value '{out_format}' (known: {', '.join(CHANNEL_FORMATS)})")
        databases = list(dbc or [])
        infos = list_channels(log_file, databases)
    if fmt == "json":
        typer.echo(json.dumps({"log": str(log_file), "databases": [str(p) for p in databases],
                               "channels": [c.as_dict() for c in infos]}, indent=2))
        return
    console = Console(highlight=False)
    if not console.is_terminal:  # piped or captured: wide enough for the names, not cut at 80 columns
        console = Console(highlight=False, width=PIPED_WIDTH)
    console.print(channels_table(log_file, infos, bool(databases)))
