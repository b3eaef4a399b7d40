"""``hybridcert compare``: the certified observer against baselines (IMM, a backlash-blind Kalman filter, and our
observer with ``place``/``dlqe`` gains) on one scenario, with the verifier's metrics (:mod:`~.verification.baselines`).

Writes ``DIR/compare.json`` and ``DIR/compare.csv`` (both or neither) and prints a table; ``compare.json`` names the
gain file by the SHA-256 of its bytes (``gain_file_sha256``), which ``report`` checks. The plant is the gain file's
own car unless ``--params``/``--set`` change it. Exit codes: 0, or 2 for bad input (one ``error:`` line).
"""

from __future__ import annotations

import json
import math
from typing import Any

from rich.console import Console
from rich.markup import escape
from rich.table import Table

from hybridcert.base import HybridcertInputError
from hybridcert.cli import _user_errors, app, simulation_inputs, staged_outputs
from hybridcert.options import (
    DurationOption,
    GainFileArgument,
    NoiseOption,
    OutDirOption,
    ParamsOption,
    ScenarioOption,
    SeedOption,
    SetOption,
)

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
    gain_file: GainFileArgument,
    scenario_name: ScenarioOption,
    out: OutDirOption,
    params_file: ParamsOption = None,
    settings: SetOption = None,
    noise: NoiseOption = True,
    seed: SeedOption = 0,
    duration_s: DurationOption = None,
) -> None:
    """Compare the gain file's observer with an IMM, a single Kalman filter and place/lqe gains on one scenario.

    Writes compare.json and compare.csv to DIR.
    """
    from hybridcert.certificates.verification.baselines import compare, csv_text
    from hybridcert.junit import file_sha256
    from hybridcert.models.parameters import load_params
    from hybridcert.models.scenarios import get_scenario
    from hybridcert.observer.gainfile import read_gain_document

    stdout = Console(highlight=False)
    if not stdout.is_terminal:
        stdout = Console(highlight=False, width=TABLE_WIDTH)
    with _user_errors():
        if out.exists() and not out.is_dir():
            raise HybridcertInputError(f"{out}: --out must be a folder")
        doc = read_gain_document(gain_file)
        gain_sha = file_sha256(gain_file)
        if params_file is not None:
            base = load_params(params_file)
        else:
            base = load_params().with_overrides(doc.parameters.to_dict(), source=f"{gain_file}: parameters")
        params, overrides = simulation_inputs(base, settings, duration_s)
        scenario = get_scenario(scenario_name, **overrides)
        result = compare(doc, params, scenario, noise=noise, seed=seed)
        document = {**result.to_dict(), "gain_file_sha256": gain_sha}
        json_text = json.dumps(document, indent=2, allow_nan=False) + "\n"
        csv = csv_text(result)
        with staged_outputs(out) as stage:
            stage("compare.json").write_text(json_text, encoding="utf-8")
            stage("compare.csv").write_text(csv, encoding="utf-8")
    noise_text = f"noise seed {seed}" if noise else "no noise"
    stdout.print(comparison_table(result, f"compare on {scenario.name} ({noise_text})"))
    stdout.print(f"true modes: {' -> '.join(result.mode_sequence_true)}; wrote {out}", markup=False, soft_wrap=True)
