"""``hybridcert compare``: the certified observer against baselines (IMM, a backlash-blind Kalman filter, and our
observer with ``place``/``dlqe`` gains) on one scenario, with the verifier's metrics (:mod:`~.verification.baselines`).

Writes ``DIR/compare.json`` and ``DIR/compare.csv`` (both or neither) and prints a table. Exit codes: 0, or 2 for
bad input (one ``error:`` line).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from hybridcert.base import HybridcertInputError
from hybridcert.cli import SCENARIO_NAMES, _user_errors, app

TABLE_WIDTH = 160


def _cell(value: Any, scale: float = 1.0, digits: int = 4) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int | float):
        v = float(value) * scale
        return f"{v:.{digits}g}" if math.isfinite(v) else "never"
    return str(value)


def comparison_table(comparison: Any, title: str) -> Table:
    """One row per estimator."""
    table = Table(title=title)
    columns = ("estimator", "id. delay worst [ms]", "id. delay mean [ms]", "T_hs max err [% peak]",
               "T_hs rms [N m]", "theta_b max err [mrad]", "mode seq. exact", "compute [us/sample]")
    for c in columns:
        table.add_column(escape(c), justify="left" if c == "estimator" else "right")
    for r in comparison.rows:
        table.add_row(r["estimator"], _cell(r["identification_delay_worst_s"], 1e3),
                      _cell(r["identification_delay_mean_s"], 1e3), _cell(r["T_hs_max_error_percent_of_peak"]),
                      _cell(r["T_hs_rms_error_N_m"]), _cell(r["theta_b_max_error_rad"], 1e3),
                      _cell(r["mode_sequence_exact"]), _cell(r["compute_us_per_sample"], digits=3))
    return table


@app.command(name="compare")
def compare_command(
    gain_file: Annotated[Path, typer.Argument(metavar="GAINS.yaml", help="A gain file written by synthesize.")],
    scenario_name: Annotated[
        str, typer.Option("--scenario", metavar="NAME", help=f"One of: {', '.join(SCENARIO_NAMES)}.")
    ],
    out: Annotated[Path, typer.Option("--out", metavar="DIR", help="Folder for compare.json and compare.csv.")],
    noise: Annotated[bool, typer.Option("--noise/--no-noise", help="Sensor noise and quantisation.")] = True,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the sensor noise.")] = 0,
) -> None:
    """Compare the gain file's observer with an IMM, a single Kalman filter and place/lqe gains on one scenario."""
    from hybridcert.base import atomic_write
    from hybridcert.certificates.verification.baselines import compare, csv_text
    from hybridcert.models.parameters import load_params
    from hybridcert.models.scenarios import get_scenario
    from hybridcert.observer.gainfile import read_gain_document

    stdout = Console(highlight=False)
    if not stdout.is_terminal:
        stdout = Console(highlight=False, width=TABLE_WIDTH)
    with _user_errors():
        if seed < 0:
            raise HybridcertInputError(f"--seed must be a non-negative integer (got {seed})")
        if out.exists() and not out.is_dir():
            raise HybridcertInputError(f"{out}: --out must be a folder")
        scenario = get_scenario(scenario_name)
        doc = read_gain_document(gain_file)
        params = load_params().with_overrides(doc.parameters.to_dict(), source=f"{gain_file}: parameters")
        result = compare(doc, params, scenario, noise=noise, seed=seed)
        json_text = json.dumps(result.to_dict(), indent=2, allow_nan=False) + "\n"
        csv = csv_text(result)
        try:
            out.mkdir(parents=True, exist_ok=True)
            with atomic_write(out / "compare.json") as fj, atomic_write(out / "compare.csv") as fc:
                fj.write(json_text)
                fc.write(csv)
        except OSError as err:
            raise HybridcertInputError(f"{out}: cannot write output ({err.strerror or err})") from None
    noise_text = f"noise seed {seed}" if noise else "no noise"
    stdout.print(comparison_table(result, f"compare on {scenario.name} ({noise_text})"))
    stdout.print(f"true modes: {' -> '.join(result.mode_sequence_true)}; wrote {out}", markup=False, soft_wrap=True)
