"""The report's inputs as plain data: verifications (in memory or saved folders), Monte Carlo and compare folders.

A verification folder holds ``verification.json`` and ``estimates.csv`` (:func:`~.verify.write_verification`); a
Monte Carlo folder ``monte_carlo.json`` and, when saved, the worst run's verification in ``worst_run/``; a compare
folder ``compare.json``. Each reader checks the keys the report needs and raises a one-line
:class:`ReportInputError` otherwise.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from hybridcert.base import HybridcertInputError, read_mapping
from hybridcert.certificates.report.formatting import fmt_ms, fmt_number
from hybridcert.certificates.verification.verify import VERDICTS

if TYPE_CHECKING:
    from hybridcert.certificates.verification.verify import VerificationResult

REQUIRED_COLUMNS = (
    "t_s", "mode", "mode_hat", "T_hs_N_m", "T_hs_hat_N_m", "theta_b_rad", "theta_b_hat_rad", "residual_contact",
    "residual_traverse",
)
"""Columns of ``estimates.csv`` the report needs (truth beside the estimates, and the residuals)."""
OPTIONAL_COLUMNS = ("T_hs_band_N_m", "T_hs_std_N_m", "held")
"""Columns read when present: the certified bound on ``|T_hs - T_hs^|`` at each sample and the filter's standard
deviation of that error (both N m; an older file has neither, and the figures then draw no band), and ``held``."""
LABEL_COLUMNS = ("mode", "mode_hat")
"""Columns of mode labels (text); every other column is a number."""
INPUT_COLUMNS = ("t_s", "T_m_ref_N_m", "T_m_N_m", "p_FW_Pa")
"""The measured inputs a scenario section draws (the columns of ``measurements.csv``): the torque command, the
motor torque and the wheel-cylinder brake pressure."""

COMPARE_COLUMNS = (
    ("estimator", "estimator"), ("identification_delay_worst_s", "worst delay"),
    ("identification_delay_mean_s", "mean delay"), ("transitions_never_identified", "never identified"),
    ("T_hs_max_error_percent_of_peak", "T_hs max error [% of peak]"), ("T_hs_rms_error_N_m", "T_hs rms [N m]"),
    ("theta_b_max_error_rad", "theta_b max error [rad]"), ("mode_sequence_exact", "mode sequence exact"),
    ("compute_us_per_sample", "compute [us/sample]"),
)
"""Columns of a compare table: key of an ``estimators`` entry of ``compare.json``, column header."""


class ReportInputError(HybridcertInputError):
    """A report input (gain file, verification folder, Monte Carlo folder) is missing or malformed."""


@dataclass(frozen=True)
class ScenarioData:
    """One verification as plain data: ``summary`` is what ``verification.json`` holds, ``series`` the columns of
    ``estimates.csv`` (:data:`REQUIRED_COLUMNS` and those of :data:`OPTIONAL_COLUMNS` it has), ``source`` where it
    came from.

    ``inputs`` are the run's measured inputs (:data:`INPUT_COLUMNS`), which a verification folder does not hold:
    :func:`~.rerun.measured_inputs` re-simulates them; ``inputs_note`` says how they were obtained, or why not.
    ``parameters_file`` is the folder's ``parameters.yaml`` (a Monte Carlo worst run's perturbed plant), if any.
    """

    summary: dict[str, Any]
    series: dict[str, np.ndarray] = field(repr=False)
    source: str
    inputs: dict[str, np.ndarray] | None = field(default=None, repr=False)
    inputs_note: str = ""
    parameters_file: str | None = None

    @property
    def name(self) -> str:
        return str(self.summary["scenario"]["name"])

    @property
    def noise(self) -> bool:
        return bool(self.summary.get("noise", True))

    @property
    def seed(self) -> int | None:
        seed = self.summary.get("seed")
        return None if seed is None else int(seed)

    @property
    def title(self) -> str:
        """E.g. ``tip-out (noise, seed 0)`` or ``sine (nominal, no noise)``."""
        return f"{self.name} (noise, seed {self.seed})" if self.noise else f"{self.name} (nominal, no noise)"


@dataclass(frozen=True)
class MonteCarloData:
    """A Monte Carlo folder: ``monte_carlo.json`` (:meth:`~.montecarlo.MonteCarloResult.to_dict` plus
    wall time and executor) and, when saved, the worst run's verification."""

    summary: dict[str, Any]
    source: str
    worst: ScenarioData | None = None


def scenario_from_result(result: VerificationResult, source: str = "run for this report") -> ScenarioData:
    """A :class:`ScenarioData` from an in-memory :class:`certificates.verification.verify.VerificationResult`.

    The summary is passed through JSON, exactly as :func:`~.verify.write_verification` writes it, so
    that a report from memory and one from the saved folder are the same.
    """
    summary = json.loads(json.dumps(result.to_dict(), allow_nan=False))
    series = {name: np.asarray(result.series[name]) for name in (*REQUIRED_COLUMNS, *OPTIONAL_COLUMNS)
              if name in result.series}
    return ScenarioData(summary=summary, series=series, source=source)


def _require(doc: Any, where: str, *path: str, kind: type | tuple[type, ...] = object) -> Any:
    """``doc[path[0]][path[1]]...``, which must be an instance of ``kind``; else a :class:`ReportInputError`."""
    node = doc
    for i, key in enumerate(path):
        if not isinstance(node, dict) or key not in node:
            raise ReportInputError(f"{where}: missing '{'.'.join(path[: i + 1])}'")
        node = node[key]
    if not isinstance(node, kind):
        raise ReportInputError(f"{where}: '{'.'.join(path)}' has the wrong type ({type(node).__name__})")
    return node


def _read_json(path: Path, what: str) -> Any:
    """The JSON file ``path``; its absence is reported as the folder not being ``what``."""
    if not path.exists():
        raise ReportInputError(f"{path.parent}: no {path.name} (not {what})")
    return read_mapping(path, path.name, ReportInputError, empty_ok=False)


def _read_csv_rows(path: Path) -> tuple[list[str], list[list[str]]]:
    """The header and the rows of a CSV file, every row as wide as the header."""
    try:
        with path.open(newline="", encoding="utf-8") as handle:
            reader = csv.reader(handle)
            header = next(reader, None)
            rows = list(reader)
    except FileNotFoundError:
        raise ReportInputError(f"{path.parent}: no {path.name} (the time series the figures need)") from None
    except (OSError, UnicodeDecodeError, csv.Error) as err:
        raise ReportInputError(f"{path}: cannot read ({err.__class__.__name__})") from None
    if not header:
        raise ReportInputError(f"{path}: empty file")
    missing = [c for c in REQUIRED_COLUMNS if c not in header]
    if missing:
        raise ReportInputError(f"{path}: missing column(s) {', '.join(missing)}")
    if not rows:
        raise ReportInputError(f"{path}: no rows")
    width = len(header)
    for number, row in enumerate(rows, start=2):
        if len(row) != width:
            raise ReportInputError(f"{path}: line {number} has {len(row)} cells, the header {width}")
    return header, rows


def read_estimates_csv(path: str | Path) -> dict[str, np.ndarray]:
    """The columns of an ``estimates.csv`` written by :func:`~.verify.write_verification` that the report reads.

    Raises
    ------
    ReportInputError
        The file is missing or unreadable, a column of :data:`REQUIRED_COLUMNS` is missing, a numeric cell is
        not a number, or there are no rows.
    """
    path = Path(path)
    header, rows = _read_csv_rows(path)
    columns = list(zip(*rows, strict=True))
    series: dict[str, np.ndarray] = {}
    for name in (*REQUIRED_COLUMNS, *(c for c in OPTIONAL_COLUMNS if c in header)):
        raw = columns[header.index(name)]
        if name in LABEL_COLUMNS:
            series[name] = np.asarray(raw, dtype=str)
            continue
        try:
            series[name] = np.asarray(raw, dtype=float)
        except ValueError:
            raise ReportInputError(f"{path}: column {name} has a value that is not a number") from None
    return series


def load_verification_dir(folder: str | Path, known_scenarios: Iterable[str] | None = None) -> ScenarioData:
    """A verification folder (``verification.json`` and ``estimates.csv``) as :class:`ScenarioData`.

    Parameters
    ----------
    folder
        A folder written by ``hybridcert verify`` (:func:`~.verify.write_verification`).
    known_scenarios
        Scenario names accepted (default: :data:`models.scenarios.SCENARIOS`).

    Raises
    ------
    ReportInputError
        The folder or a file is missing or malformed, or the scenario is unknown.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise ReportInputError(f"{folder}: --verification must be a folder written by 'hybridcert verify'")
    where = str(folder / "verification.json")
    summary = _read_json(folder / "verification.json", "a verification folder")
    if not isinstance(summary, dict):
        raise ReportInputError(f"{where}: not a verification summary")
    name = _require(summary, where, "scenario", "name", kind=str)
    if known_scenarios is None:
        from hybridcert.models.scenarios import SCENARIOS

        known_scenarios = SCENARIOS
    known = sorted(known_scenarios)
    if name not in known:
        raise ReportInputError(f"{where}: unknown scenario '{name}' (known: {', '.join(known)})")
    certificates = _require(summary, where, "certificates", kind=list)
    for entry in certificates:
        if not isinstance(entry, dict) or not {"id", "verdict"} <= set(entry):
            raise ReportInputError(f"{where}: a certificate entry has no 'id' or 'verdict'")
        if entry["verdict"] not in VERDICTS:
            raise ReportInputError(f"{where}: {entry['id']}: unknown verdict '{entry['verdict']}'")
    _require(summary, where, "metrics", kind=dict)
    _require(summary, where, "transitions", kind=list)
    _require(summary, where, "observer", "sigma", kind=dict)
    series = read_estimates_csv(folder / "estimates.csv")
    parameters = folder / "parameters.yaml"
    return ScenarioData(summary=summary, series=series, source=str(folder),
                        parameters_file=str(parameters) if parameters.is_file() else None)


def load_monte_carlo_dir(folder: str | Path) -> MonteCarloData:
    """A folder written by ``hybridcert verify ... --monte-carlo N`` as :class:`MonteCarloData`.

    Raises
    ------
    ReportInputError
        The folder, ``monte_carlo.json`` or a key the report needs is missing or malformed.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise ReportInputError(f"{folder}: --monte-carlo must be a folder written by 'hybridcert verify "
                               "--monte-carlo N'")
    where = str(folder / "monte_carlo.json")
    summary = _read_json(folder / "monte_carlo.json", "a Monte Carlo folder")
    if not isinstance(summary, dict):
        raise ReportInputError(f"{where}: not a Monte Carlo summary")
    runs = _require(summary, where, "per_run", kind=list)
    for run in runs:
        if not isinstance(run, dict) or "index" not in run:
            raise ReportInputError(f"{where}: a per_run entry has no 'index'")
        if "error" not in run:
            _require(run, where, "metrics", kind=dict)
    counts = _require(summary, where, "verdict_counts", kind=dict)
    if not all(isinstance(c, dict) for c in counts.values()):
        raise ReportInputError(f"{where}: 'verdict_counts' must map each certificate to its counts")
    _require(summary, where, "percentiles", kind=dict)
    worst = None
    if (folder / "worst_run" / "verification.json").exists():
        worst = load_verification_dir(folder / "worst_run")
    return MonteCarloData(summary=summary, source=str(folder), worst=worst)


def _compare_cell(key: str, value: Any) -> str:
    """One cell of a compare table: durations (keys ending in ``_s``) in ms, booleans as words."""
    if key.endswith("_s") and isinstance(value, int | float):
        return fmt_ms(value)
    if isinstance(value, bool):
        return "yes" if value else "no"
    return value if isinstance(value, str) else fmt_number(value)


def load_compare_dir(folder: str | Path) -> dict[str, Any]:
    """A folder written by ``hybridcert compare`` as a table for the report (its ``compare.json``).

    Returns
    -------
    dict
        ``title`` (scenario and noise), ``header`` (:data:`COMPARE_COLUMNS`), ``rows`` (one list of cell texts per
        estimator), ``source`` (the folder), and for the figure: ``scenario`` (name), ``settings``, ``noise``,
        ``seed``, ``startup_s`` (left out of its metrics) and ``estimators`` (``name``,
        ``compute_us_per_sample``, ``T_hs_rms_error_N_m``, ``T_hs_max_error_percent_of_peak``, None where the
        file has no number). ``traces`` is None until :func:`~.rerun.comparison_traces` re-runs the comparison for
        its per-sample errors.

    Raises
    ------
    ReportInputError
        No ``compare.json``, or it has no ``estimators`` list.
    """
    folder = Path(folder)
    data = _read_json(folder / "compare.json", "a compare folder")
    where = str(folder / "compare.json")
    rows = _require(data, where, "estimators", kind=list)
    table = [[_compare_cell(key, row.get(key) if isinstance(row, Mapping) else None) for key, _ in COMPARE_COLUMNS]
             for row in rows]
    noise = "noise seed " + str(data.get("seed")) if data.get("noise") else "no noise"
    scenario = data.get("scenario")
    name = scenario.get("name") if isinstance(scenario, Mapping) else scenario
    settings = scenario.get("settings") if isinstance(scenario, Mapping) else None

    def number(row: Any, key: str) -> float | None:
        value = row.get(key) if isinstance(row, Mapping) else None
        return float(value) if isinstance(value, int | float) and not isinstance(value, bool) else None

    estimators = [{"name": str(row.get("estimator", f"estimator {k + 1}")) if isinstance(row, Mapping)
                   else f"estimator {k + 1}",
                   **{key: number(row, key) for key in ("compute_us_per_sample", "T_hs_rms_error_N_m",
                                                        "T_hs_max_error_percent_of_peak")}}
                  for k, row in enumerate(rows)]
    return {"title": f"{name} ({noise})", "header": [h for _, h in COMPARE_COLUMNS], "rows": table,
            "source": str(folder), "scenario": name, "settings": dict(settings) if isinstance(settings, Mapping)
            else {}, "noise": bool(data.get("noise")), "seed": data.get("seed"), "estimators": estimators,
            "startup_s": (data.get("options") or {}).get("startup_s") if isinstance(data.get("options"), Mapping)
            else None, "traces": None, "traces_note": ""}
