"""The report (docs/design.md §6 ``report``): one self-contained HTML file an engineer can mail, and a Markdown summary.

The report gathers, for one gain file: the plant and its parameters, the design spec, the structural analysis, the
certificate records with an independent re-check (:func:`certificates.check.check_gain_file`), the verification of
one or more scenarios (:mod:`certificates.verification.verify`, run in memory or loaded from folders written by
:func:`~.verify.write_verification`), and optionally a Monte Carlo summary (a folder written by
``hybridcert verify ... --monte-carlo N``). Figures are matplotlib PNGs on an Agg canvas, embedded as base64
``data:`` URIs; the page has no external asset.

Everything here works on plain data (the JSON a verification folder holds and the columns of its estimates CSV),
so a report made from saved folders is the same as one made from in-memory results.
"""

from __future__ import annotations

import base64
import csv
import io
import json
import math
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from hybridcert.base import HybridcertInputError, atomic_write, missing_folders, read_mapping, remove_folders
from hybridcert.certificates.verification.verify import ASSUMPTION_NOT_MET, ESTIMATE_COLUMNS, HOLDS, VERDICTS, VIOLATED

if TYPE_CHECKING:
    from hybridcert.certificates.check import CheckResult
    from hybridcert.certificates.verification.verify import VerificationResult

MODE_ORDER = ("negative_contact", "traverse", "positive_contact")
"""Modes from bottom to top of the mode plots (q1, q2, q3 as in §III of the paper)."""
MODE_Q = {"negative_contact": "q1", "traverse": "q2", "positive_contact": "q3"}
GENERATORS = (("contact", "residual_contact", "contact generator (q1, q3)", "tab:blue"),
              ("traverse", "residual_traverse", "traverse generator (q2)", "tab:orange"))
"""Runtime residuals: key of the sigma, estimates column, legend label, colour."""

ZOOM_HALF_WINDOW_S = 0.060
"""Half width of the window drawn around each true transition."""
ZOOM_COLUMNS = 4
"""Transitions per zoom figure (one column each)."""
ZOOM_MAX_TRANSITIONS = 12
"""At most this many transitions are zoomed on per scenario; the table lists them all."""
MAX_POINTS_PER_LINE = 20_000
"""Overview curves are thinned to about this many points (mode changes always kept)."""
FIGURE_DPI = 100
"""Resolution of the embedded PNGs."""
MC_METRICS = (
    ("T_hs_max_error_fraction_of_peak", "T_hs max error [% of peak]", 100.0),
    ("T_hs_rms_error_N_m", "T_hs rms error [N m]", 1.0),
    ("theta_b_max_error_rad", "theta_b max error [rad]", 1.0),
    ("convergence_time_s", "T_hs convergence time [s]", 1.0),
)
"""Monte Carlo per-run metrics drawn as histograms: key, axis label, display factor."""

UNIT_SUFFIXES: tuple[tuple[str, str], ...] = (
    ("_N_m_s_per_rad", "N m s/rad"),
    ("_N_m_per_rad", "N m/rad"),
    ("_N_m_per_s", "N m/s"),
    ("_kg_per_m3", "kg/m³"),
    ("_N_per_m", "N/m"),
    ("_kg_m2", "kg m²"),
    ("_per_s", "1/s"),
    ("_rad_s", "rad/s"),
    ("_m_s", "m/s"),
    ("_N_m", "N m"),
    ("_m2", "m²"),
    ("_rad", "rad"),
    ("_Pa", "Pa"),
    ("_kg", "kg"),
    ("_W", "W"),
    ("_s", "s"),
    ("_m", "m"),
)
"""Unit suffixes of the key names (docs/design.md §7), longest first; a key without one is dimensionless."""

PLANT_GROUP_TITLES = {
    "motor": "electric motor (torque lag, inertia)",
    "driveline": "final drive, backlash, half-shafts",
    "wheel": "driven wheel",
    "vehicle": "vehicle (longitudinal)",
    "tyre": "tyre (Pacejka magic formula)",
    "brake": "hydraulic brake (Eqs. 8-9)",
    "sensors": "sensors (1 kHz, noise, quantisation)",
}


class ReportInputError(HybridcertInputError):
    """A report input (gain file, verification folder, Monte Carlo folder) is missing or malformed."""


# ---------------------------------------------------------------------------------------------------------------
# small helpers


def unit_of(key: str) -> str:
    """The unit a key name carries (``"omega_m_rad_s"`` -> ``"rad/s"``), ``"-"`` for a dimensionless key."""
    for suffix, unit in UNIT_SUFFIXES:
        if key.endswith(suffix) and len(key) > len(suffix):
            return unit
    return "-"


def fmt_number(value: Any, digits: int = 4) -> str:
    """A number with ``digits`` significant digits (``"-"`` for None, words for booleans, text as is)."""
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            return str(value)
        return f"{value:.{digits}g}"
    return str(value)


def fmt_ms(value: float | None) -> str:
    """A duration in seconds as ``"2.74 ms"``, or ``"1.854 s"`` from one second up (``"never"`` for None)."""
    if value is None:
        return "never"
    return f"{value:.4g} s" if abs(value) >= 1.0 else f"{1e3 * value:.3g} ms"


def fmt_percent(fraction: float | None) -> str:
    """A fraction as a percentage with 3 significant digits."""
    return "-" if fraction is None else f"{100 * fraction:.3g} %"


def _slug(text: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", text.lower()).strip("-") or "section"


def _flatten(mapping: Mapping[str, Any], prefix: str = "") -> list[tuple[str, Any]]:
    """Nested mappings as ``(dotted.key, value)`` pairs, in order."""
    rows: list[tuple[str, Any]] = []
    for key, value in mapping.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            rows.extend(_flatten(value, f"{name}."))
        else:
            rows.append((name, value))
    return rows


def _fmt_value(value: Any) -> str:
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_fmt_value(v) for v in value) + "]"
    return fmt_number(value, 6) if isinstance(value, float) else fmt_number(value)


def _complex_text(z: Mapping[str, Any]) -> str:
    re_, im = float(z.get("re", 0.0)), float(z.get("im", 0.0))
    if abs(im) <= 1e-12 * max(1.0, abs(re_)):
        return f"{re_:.4g}"
    return f"{re_:.4g} {'+' if im >= 0 else '-'} {abs(im):.4g}j"


# ---------------------------------------------------------------------------------------------------------------
# inputs: verifications (in memory or saved) and Monte Carlo folders


@dataclass(frozen=True)
class ScenarioData:
    """One verification as plain data: ``summary`` is what ``verification.json`` holds, ``series`` the columns of
    ``estimates.csv`` (:data:`~.verify.ESTIMATE_COLUMNS`), ``source`` where it came from."""

    summary: dict[str, Any]
    series: dict[str, np.ndarray] = field(repr=False)
    source: str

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


def scenario_from_result(result: VerificationResult, source: str = "run for this report") -> ScenarioData:
    """A :class:`ScenarioData` from an in-memory :class:`certificates.verification.verify.VerificationResult`.

    The summary is passed through JSON, exactly as :func:`~.verify.write_verification` writes it, so
    that a report from memory and one from the saved folder are the same.
    """
    summary = json.loads(json.dumps(result.to_dict(), allow_nan=False))
    series = {name: np.asarray(result.series[name]) for name in ESTIMATE_COLUMNS}
    return ScenarioData(summary=summary, series=series, source=source)


def _require(doc: Any, where: str, *path: str, kind: type | tuple[type, ...] = object) -> Any:
    node = doc
    for i, key in enumerate(path):
        if not isinstance(node, dict) or key not in node:
            raise ReportInputError(f"{where}: missing '{'.'.join(path[: i + 1])}'")
        node = node[key]
    if not isinstance(node, kind):
        raise ReportInputError(f"{where}: '{'.'.join(path)}' has the wrong type ({type(node).__name__})")
    return node


def _read_json(path: Path, what: str) -> Any:
    if not path.exists():
        raise ReportInputError(f"{path.parent}: no {path.name} (not {what})")
    return read_mapping(path, path.name, ReportInputError, empty_ok=False)


def read_estimates_csv(path: str | Path) -> dict[str, np.ndarray]:
    """The columns of an ``estimates.csv`` written by :func:`~.verify.write_verification`.

    Raises
    ------
    ReportInputError
        The file is missing or unreadable, a column of :data:`~.verify.ESTIMATE_COLUMNS` is missing, a
        numeric cell is not a number, or there are no rows.
    """
    path = Path(path)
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
    missing = [c for c in ESTIMATE_COLUMNS if c not in header]
    if missing:
        raise ReportInputError(f"{path}: missing column(s) {', '.join(missing)}")
    if not rows:
        raise ReportInputError(f"{path}: no rows")
    width = len(header)
    for number, row in enumerate(rows, start=2):
        if len(row) != width:
            raise ReportInputError(f"{path}: line {number} has {len(row)} cells, the header {width}")
    columns = list(zip(*rows, strict=True))
    series: dict[str, np.ndarray] = {}
    for name in ESTIMATE_COLUMNS:
        raw = columns[header.index(name)]
        if name in ("mode", "mode_hat"):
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
    return ScenarioData(summary=summary, series=series, source=str(folder))


@dataclass(frozen=True)
class MonteCarloData:
    """A Monte Carlo folder: ``monte_carlo.json`` (:meth:`~.montecarlo.MonteCarloResult.to_dict` plus
    wall time and executor) and, when saved, the worst run's verification."""

    summary: dict[str, Any]
    source: str
    worst: ScenarioData | None = None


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


# ---------------------------------------------------------------------------------------------------------------
# headline numbers (shared by the HTML, the Markdown and the terminal)


@dataclass(frozen=True)
class Headline:
    """The headline of one verification: verdict counts of the certified entries and the main errors."""

    title: str
    counts: dict[str, int]
    certified_total: int
    measured_only: dict[str, int]
    T_hs_max_error_fraction_of_peak: float | None
    T_hs_max_error_N_m: float | None
    T_hs_rms_error_N_m: float | None
    theta_b_max_error_rad: float | None
    worst_detection_delay_s: float | None
    never_identified: int
    transitions: int
    mode_sequence_exact: bool
    passed: bool

    def worst_delay_text(self) -> str:
        if self.transitions == 0:
            return "-"
        if self.never_identified:
            return f"never ({self.never_identified})"
        return fmt_ms(self.worst_detection_delay_s)

    def to_dict(self) -> dict[str, Any]:
        return {
            "title": self.title, "counts": dict(self.counts), "certified_total": self.certified_total,
            "measured_only": dict(self.measured_only),
            "T_hs_max_error_fraction_of_peak": self.T_hs_max_error_fraction_of_peak,
            "T_hs_max_error_N_m": self.T_hs_max_error_N_m, "T_hs_rms_error_N_m": self.T_hs_rms_error_N_m,
            "theta_b_max_error_rad": self.theta_b_max_error_rad,
            "worst_detection_delay_s": self.worst_detection_delay_s, "never_identified": self.never_identified,
            "transitions": self.transitions, "mode_sequence_exact": self.mode_sequence_exact, "passed": self.passed,
        }


def headline(data: ScenarioData) -> Headline:
    """The :class:`Headline` of one verification (distinguishability, measured only, is counted apart)."""
    entries = data.summary["certificates"]
    certified = [c for c in entries if c.get("certified", True)]
    measured = [c for c in entries if not c.get("certified", True)]
    m = data.summary["metrics"]
    delays = list(m.get("detection_delays_s") or [])
    known = [d for d in delays if d is not None]
    return Headline(
        title=data.title,
        counts={v: sum(1 for c in certified if c["verdict"] == v) for v in VERDICTS},
        certified_total=len(certified),
        measured_only={v: sum(1 for c in measured if c["verdict"] == v) for v in VERDICTS},
        T_hs_max_error_fraction_of_peak=m.get("T_hs_max_error_fraction_of_peak"),
        T_hs_max_error_N_m=m.get("T_hs_max_error_N_m"),
        T_hs_rms_error_N_m=m.get("T_hs_rms_error_N_m"),
        theta_b_max_error_rad=m.get("theta_b_max_error_rad"),
        worst_detection_delay_s=max(known) if known else None,
        never_identified=sum(1 for d in delays if d is None),
        transitions=len(delays),
        mode_sequence_exact=list(m.get("mode_sequence_true") or []) == list(m.get("mode_sequence_estimated") or []),
        passed=not any(c["verdict"] == VIOLATED for c in certified),
    )


# ---------------------------------------------------------------------------------------------------------------
# figures


def png_data_uri(fig: Figure, dpi: int = FIGURE_DPI) -> str:
    """``fig`` as a ``data:image/png;base64,...`` URI (the figure must be on an Agg canvas)."""
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=dpi)
    return "data:image/png;base64," + base64.b64encode(buffer.getvalue()).decode("ascii")


def embedded_image(fig: Figure, dpi: int = FIGURE_DPI) -> dict[str, Any]:
    """``{"src": data URI, "width": pixels}``: the page shows each figure at its own size (never upscaled)."""
    width = round(float(fig.get_size_inches()[0]) * dpi)
    return {"src": png_data_uri(fig, dpi), "width": width}


def _new_figure(width_in: float, height_in: float) -> Figure:
    fig = Figure(figsize=(width_in, height_in), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _mode_index(labels: np.ndarray) -> np.ndarray:
    lookup = {label: float(i) for i, label in enumerate(MODE_ORDER)}
    return np.array([lookup.get(str(label), np.nan) for label in labels], dtype=float)


def _stays(t: np.ndarray, labels: np.ndarray) -> list[tuple[float, float, str]]:
    """Runs of equal labels as ``(start, end, label)``; the last ends at the last sample."""
    if t.size == 0:
        return []
    change = np.flatnonzero(labels[1:] != labels[:-1]) + 1
    starts = np.concatenate(([0], change))
    ends = np.concatenate((change, [t.size - 1]))
    return [(float(t[s]), float(t[e]), str(labels[s])) for s, e in zip(starts, ends, strict=True)]


def _shade_traverse(ax: Axes, stays: Sequence[tuple[float, float, str]], offset: float = 0.0,
                    scale: float = 1.0) -> None:
    for start, end, label in stays:
        if label == "traverse":
            ax.axvspan((start - offset) * scale, (end - offset) * scale, color="0.88", linewidth=0, zorder=0)


def _thin(t: np.ndarray, labels: np.ndarray, max_points: int) -> np.ndarray:
    """Indices to draw: every k-th sample, every mode change (either side) and the last."""
    n = t.size
    stride = max(1, math.ceil(n / max_points))
    keep = np.zeros(n, dtype=bool)
    keep[::stride] = True
    if n:
        keep[-1] = True
        change = np.flatnonzero(labels[1:] != labels[:-1])
        keep[change] = True
        keep[change + 1] = True
    return np.flatnonzero(keep)


def _positive(values: np.ndarray) -> np.ndarray:
    """Values for a log axis: non-positive ones become NaN (not drawn)."""
    out = np.asarray(values, dtype=float).copy()
    out[~(out > 0)] = np.nan
    return out


def _residual_panel(ax: Axes, x: np.ndarray, series: Mapping[str, np.ndarray], rows: np.ndarray,
                    sigma: Mapping[str, Any], legend: bool = True) -> None:
    top = 0.0
    for key, column, label, colour in GENERATORS:
        values = _positive(series[column][rows])
        ax.plot(x, values, color=colour, linewidth=0.7, label=f"‖δ‖ {label}")
        if np.any(np.isfinite(values)):
            top = max(top, float(np.nanmax(values)))
        s = sigma.get(key)
        if s is not None:
            ax.axhline(float(s), color=colour, linestyle="--", linewidth=1.3, label=f"σ {key} = {float(s):.4g}")
            top = max(top, float(s))
    ax.set_yscale("log")
    if top > 0:
        ax.set_ylim(top=top * 12.0)  # an empty band above the curves for the legend
    ax.set_ylabel("residual norm\n(scaled)")
    if legend:
        ax.legend(loc="upper left", fontsize="x-small", ncol=4, framealpha=0.9)


def _mode_panel(ax: Axes, x: np.ndarray, true: np.ndarray, estimated: np.ndarray, legend: bool = True,
                names: bool = True) -> None:
    ax.step(x, _mode_index(true), where="post", color="0.2", linewidth=2.2, label="true mode")
    ax.step(x, _mode_index(estimated), where="post", color="tab:red", linewidth=1.2, linestyle="--",
            label="identified mode")
    ax.set_yticks(range(len(MODE_ORDER)))
    ax.set_yticklabels([f"{MODE_Q[m]} {m}" if names else MODE_Q[m] for m in MODE_ORDER], fontsize="small")
    ax.set_ylim(-0.4, len(MODE_ORDER) - 0.6)
    if legend:
        ax.legend(loc="best", fontsize="x-small", framealpha=0.85)


def overview_figure(data: ScenarioData, backlash_half_gap_rad: float | None,
                    max_points: int = MAX_POINTS_PER_LINE) -> Figure:
    """Residual norms against sigma, identified versus true mode, ``T_hs`` and ``theta_b`` (paper Fig. 11).

    Parameters
    ----------
    data
        One verification.
    backlash_half_gap_rad
        :math:`\\alpha`, drawn as the limits :math:`\\pm\\alpha` of :math:`\\theta_b` (None: not drawn).
    max_points
        Curves are thinned to about this many points.

    Returns
    -------
    matplotlib.figure.Figure
        Four stacked panels sharing the time axis, true traverses shaded, on an Agg canvas.
    """
    s = data.series
    rows = _thin(s["t_s"], s["mode"], max_points)
    t = s["t_s"][rows]
    stays = _stays(s["t_s"], s["mode"])
    fig = _new_figure(11.0, 10.0)
    axes = fig.subplots(4, 1, sharex=True, height_ratios=(1.3, 0.8, 1.0, 1.0))
    ax_res, ax_mode, ax_torque, ax_theta = axes
    _residual_panel(ax_res, t, s, rows, data.summary["observer"]["sigma"])
    _mode_panel(ax_mode, t, s["mode"][rows], s["mode_hat"][rows])

    ax_torque.plot(t, s["T_hs_hat_N_m"][rows], color="tab:red", linewidth=0.8, label="T_hs estimate")
    ax_torque.plot(t, s["T_hs_N_m"][rows], color="0.1", linewidth=1.1, label="T_hs (true)", zorder=3)
    ax_torque.axhline(0.0, color="0.5", linewidth=0.6)
    ax_torque.set_ylabel("half-shaft torque\nT_hs [N m]")
    ax_torque.legend(loc="best", fontsize="x-small", framealpha=0.85)

    ax_theta.plot(t, s["theta_b_hat_rad"][rows], color="tab:red", linewidth=1.6, label="θ_b estimate")
    ax_theta.plot(t, s["theta_b_rad"][rows], color="0.1", linewidth=1.0, linestyle="--", label="θ_b (true)",
                  zorder=3)
    if backlash_half_gap_rad is not None:
        for sign in (-1.0, 1.0):
            ax_theta.axhline(sign * backlash_half_gap_rad, color="0.45", linewidth=0.8, linestyle=":")
    ax_theta.set_ylabel("backlash position\nθ_b [rad]")
    ax_theta.set_xlabel("time [s]")
    ax_theta.legend(loc="best", fontsize="x-small", framealpha=0.85)
    for ax in axes:
        _shade_traverse(ax, stays)
        ax.grid(True, linewidth=0.3, alpha=0.6)
    if t.size:
        ax_theta.set_xlim(float(t[0]), float(t[-1]))
    fig.suptitle(f"{data.title}: residuals, mode, T_hs and θ_b (true traverses shaded)", fontsize="medium")
    return fig


def transition_figures(data: ScenarioData, half_window_s: float = ZOOM_HALF_WINDOW_S,
                       columns: int = ZOOM_COLUMNS, max_transitions: int = ZOOM_MAX_TRANSITIONS) -> list[Figure]:
    """A zoom of ``+-half_window_s`` on each true transition: residuals, mode and ``T_hs`` (paper Fig. 12).

    Parameters
    ----------
    data
        One verification; its ``transitions`` table gives the true transitions and when each was identified.
    half_window_s
        Half width of each window.
    columns
        Transitions per figure (one column each).
    max_transitions
        Only the first this many transitions are drawn.

    Returns
    -------
    list of matplotlib.figure.Figure
        One figure per ``columns`` transitions (empty without transitions).
    """
    s = data.series
    t_all = s["t_s"]
    stays = _stays(t_all, s["mode"])
    transitions = list(data.summary["transitions"])[:max_transitions]
    sigma = data.summary["observer"]["sigma"]
    figures = []
    for first in range(0, len(transitions), columns):
        chunk = transitions[first:first + columns]
        fig = _new_figure(min(11.0, 3.9 * len(chunk) + 1.6), 7.8)
        axes = fig.subplots(3, len(chunk), squeeze=False, height_ratios=(1.2, 0.8, 1.1))
        for j, tr in enumerate(chunk):
            t0 = float(tr["time_s"])
            rows = np.flatnonzero(np.abs(t_all - t0) <= half_window_s)
            x = 1e3 * (t_all[rows] - t0)
            ax_res, ax_mode, ax_torque = axes[0, j], axes[1, j], axes[2, j]
            _residual_panel(ax_res, x, s, rows, sigma, legend=False)
            _mode_panel(ax_mode, x, s["mode"][rows], s["mode_hat"][rows], legend=False, names=j == 0)
            ax_torque.plot(x, s["T_hs_N_m"][rows], color="0.1", linewidth=1.4, label="T_hs (true)")
            ax_torque.plot(x, s["T_hs_hat_N_m"][rows], color="tab:red", linewidth=1.0, linestyle="--",
                           label="T_hs estimate")
            ax_torque.axhline(0.0, color="0.5", linewidth=0.6)
            ax_torque.set_xlabel(f"t − {t0:.4f} s [ms]")
            if j == 0:
                ax_torque.set_ylabel("T_hs [N m]")
            else:
                ax_res.set_ylabel("")
            identified = tr.get("identified_at_s")
            delay = tr.get("identification_delay_s")
            ax_res.set_title(f"#{first + j + 1}: {tr.get('source')} → {tr.get('target')}\n"
                             f"at {t0:.4f} s, identified {'never' if delay is None else fmt_ms(delay)}",
                             fontsize="small")
            for ax in (ax_res, ax_mode, ax_torque):
                _shade_traverse(ax, stays, offset=t0, scale=1e3)
                ax.axvline(0.0, color="0.3", linewidth=0.8)
                if identified is not None:
                    ax.axvline(1e3 * (float(identified) - t0), color="tab:red", linewidth=0.8, linestyle=":")
                ax.set_xlim(-1e3 * half_window_s, 1e3 * half_window_s)
                ax.grid(True, linewidth=0.3, alpha=0.6)
        handles, labels = [], []
        for ax in axes[:, 0]:
            h, lab = ax.get_legend_handles_labels()
            handles += h
            labels += lab
        fig.legend(handles, labels, loc="outside lower center", ncol=4, fontsize="small", frameon=False)
        fig.suptitle(f"{data.title}: ±{1e3 * half_window_s:.0f} ms around each true transition "
                     "(solid vertical line: true switch, dotted: identified)", fontsize="medium")
        figures.append(fig)
    return figures


def monte_carlo_figure(mc: MonteCarloData) -> Figure:
    """Histograms of the per-run metrics, the identification delays, and whether the mode sequence was exact."""
    runs = [r for r in mc.summary["per_run"] if "error" not in r]
    fig = _new_figure(12.0, 6.6)
    axes = fig.subplots(2, 3).ravel()
    panels: list[tuple[str, list[float]]] = []
    for key, label, factor in MC_METRICS:
        values = [r["metrics"].get(key) for r in runs]
        panels.append((label, [factor * float(v) for v in values if v is not None and math.isfinite(float(v))]))
    delays = [1e3 * float(d) for r in runs for d in (r.get("detection_delays_s") or []) if d is not None]
    panels.append(("identification delay, every transition [ms]", delays))
    for ax, (label, values) in zip(axes, panels, strict=False):
        if values:
            bins = int(min(30, max(5, len(values) // 2)))
            ax.hist(values, bins=bins, color="tab:blue", edgecolor="white", linewidth=0.5)
            ax.axvline(float(np.percentile(values, 95)), color="tab:red", linestyle="--", linewidth=1.0,
                       label="p95")
            ax.legend(loc="upper right", fontsize="x-small")
        else:
            ax.text(0.5, 0.5, "no values", ha="center", va="center", transform=ax.transAxes)
        ax.set_xlabel(label, fontsize="small")
        ax.set_ylabel("runs" if "every transition" not in label else "transitions", fontsize="small")
        ax.yaxis.set_major_locator(MaxNLocator(integer=True))
        ax.grid(True, linewidth=0.3, alpha=0.6)
    ax = axes[len(panels)]
    exact = sum(1 for r in runs if r.get("mode_sequence_exact"))
    ax.bar(["exact", "not exact"], [exact, len(runs) - exact], color=["tab:green", "tab:red"])
    ax.set_ylabel("runs", fontsize="small")
    ax.set_xlabel("identified mode sequence", fontsize="small")
    ax.yaxis.set_major_locator(MaxNLocator(integer=True))
    n = mc.summary.get("runs", len(mc.summary["per_run"]))
    fig.suptitle(f"Monte Carlo: {n} runs of {mc.summary.get('scenario', '?')}, parameters "
                 f"±{100 * float(mc.summary.get('fraction', 0.0)):.0f} %, seed {mc.summary.get('seed', '?')}",
                 fontsize="medium")
    return fig


# ---------------------------------------------------------------------------------------------------------------
# sections as plain data for the templates


def parameter_groups(doc: Mapping[str, Any]) -> list[dict[str, Any]]:
    """The gain file's ``parameters`` as groups of ``{key, value, unit}`` rows (units from the key names)."""
    params = doc.get("parameters")
    if not isinstance(params, Mapping):
        return []
    groups = []
    for group, values in params.items():
        if isinstance(values, Mapping):
            rows = [{"key": k, "value": _fmt_value(v), "unit": unit_of(k.rsplit(".", 1)[-1])}
                    for k, v in _flatten(values)]
        else:
            rows = [{"key": group, "value": _fmt_value(values), "unit": unit_of(group)}]
        groups.append({"name": group, "title": PLANT_GROUP_TITLES.get(group, group), "rows": rows})
    return groups


def spec_rows(doc: Mapping[str, Any]) -> list[dict[str, str]]:
    """The gain file's ``spec`` (nested keys dotted), with the file's ``noise_radius`` and sample time."""
    rows = []
    spec = doc.get("spec")
    if isinstance(spec, Mapping):
        for key, value in _flatten(spec):
            unit = unit_of(key.rsplit(".", 1)[-1])
            if key.startswith("kalman.process_noise.") and unit not in ("", "-"):
                unit = f"({unit})^2/s"  # a white-noise intensity
            elif key == "kalman.loaded.T_load_process_noise":
                unit = "(N m)^2/s"
            rows.append({"key": key, "value": _fmt_value(value), "unit": unit})
    for key in ("noise_radius", "sample_time_s"):
        if key in doc and not isinstance(doc[key], Mapping):
            rows.append({"key": f"{key} (gain file)", "value": _fmt_value(doc[key]),
                         "unit": "scaled" if key == "noise_radius" else unit_of(key)})
    return rows


def structure_section(doc: Mapping[str, Any]) -> dict[str, Any]:
    """The gain file's structural ``analysis``: per coordinate set and mode, the PBH summary; the pairs."""
    analysis = doc.get("analysis")
    if not isinstance(analysis, Mapping):
        return {"present": False, "coordinates": [], "pairs": []}
    coordinates = []
    modes_doc = doc.get("modes") if isinstance(doc.get("modes"), Mapping) else {}
    for coords, per_mode in (analysis.get("coordinates") or {}).items():
        rows = []
        for label, entry in per_mode.items():
            pbh = entry.get("pbh", {})
            unobservable = []
            for e in pbh.get("unobservable", []):
                m, k = int(e.get("unobservable_multiplicity", 1)), int(e.get("pbh_nullity", 1))
                if m != k:
                    mult = f" (×{m}, {k} eigenvector{'s' if k != 1 else ''})"
                else:
                    mult = f" (×{m})" if m > 1 else ""
                on = ", ".join(f"{name} {float(w):.3g}" for name, w in (e.get("states") or {}).items())
                unobservable.append({"eigenvalue": _complex_text(e.get("eigenvalue", {})) + mult,
                                     "stable": bool(e.get("stable")), "states": on})
            observer_states = None
            if coords == "observer" and isinstance(modes_doc.get(label), Mapping):
                observer_states = modes_doc[label].get("observable_states")
            rows.append({
                "mode": label, "q": MODE_Q.get(label, ""),
                "rank": f"{pbh.get('observability_rank', '?')}/{pbh.get('n_x', '?')}",
                "observable": bool(pbh.get("observable")), "detectable": bool(pbh.get("detectable")),
                "unobservable": unobservable,
                "states": ", ".join(pbh.get("state_names", [])),
                "generator_states": ", ".join(observer_states) if observer_states else None,
            })
        coordinates.append({"name": coords, "rows": rows})
    pairs: list[dict[str, Any]] = []
    for coords, entries in (analysis.get("indistinguishable_pairs") or {}).items():
        for p in entries:
            modes, tie_break = " and ".join(p.get("modes", [])), p.get("tie_break", "")
            same = next((q for q in pairs if q["modes"] == modes and q["tie_break"] == tie_break), None)
            if same is not None:  # the same pair in another coordinate set: one entry
                same["coordinates"] += f" and {coords}"
                continue
            pairs.append({"coordinates": coords, "modes": modes,
                          "relative_difference": fmt_number(p.get("relative_difference")),
                          "same_F": bool(p.get("same_F")), "tie_break": tie_break})
    return {"present": True, "scaled": bool(analysis.get("scaled")), "coordinates": coordinates, "pairs": pairs}


def _assumption_text(assumptions: Any) -> str:
    if not isinstance(assumptions, Mapping):
        return fmt_number(assumptions)
    parts = []
    for key, value in assumptions.items():
        if isinstance(value, Mapping):
            parts.append(f"{key}: " + ", ".join(f"{k} {_fmt_value(v)}" for k, v in _flatten(value)))
        else:
            parts.append(f"{key} = {_fmt_value(value)}")
    return "; ".join(parts)


def certificate_section(doc: Mapping[str, Any], checks: Sequence[CheckResult]) -> dict[str, Any]:
    """The records with their stored ``lhs, rhs, margin, holds`` beside the independent re-check's."""
    by_id = {c.id: c for c in checks}
    rows = []
    for record in doc.get("certificates", []):
        rid = str(record.get("id"))
        check = by_id.get(rid)
        rows.append({
            "id": rid, "kind": record.get("kind"), "time": record.get("time"), "mode": record.get("mode") or "all",
            "statement": record.get("statement", ""),
            "lhs": fmt_number(record.get("lhs"), 6), "rhs": fmt_number(record.get("rhs"), 6),
            "margin": fmt_number(record.get("margin"), 4), "holds": bool(record.get("holds")),
            "assumptions": _assumption_text(record.get("assumptions")),
            "check_holds": None if check is None else check.holds,
            "check_margin": None if check is None else fmt_number(check.margin, 4),
            "check_note": "" if check is None else check.note,
        })
    ids = {r["id"] for r in rows}
    extra = [{"id": c.id, "kind": c.kind, "time": c.time, "mode": c.mode or "all", "lhs": fmt_number(c.lhs, 4),
              "rhs": fmt_number(c.rhs, 4), "margin": fmt_number(c.margin, 4), "holds": c.holds, "note": c.note}
             for c in checks if c.id not in ids]
    sigmas = []
    modes = doc.get("modes") if isinstance(doc.get("modes"), Mapping) else {}
    for label in MODE_ORDER:
        entry = modes.get(label)
        if not isinstance(entry, Mapping):
            continue
        for time, key, rate_key, rate_name in (("discrete", "detection_discrete", "contraction", "contraction r"),
                                               ("continuous", "detection_continuous", "rate_per_s", "rate β [1/s]")):
            det = entry.get(key)
            if isinstance(det, Mapping):
                sigmas.append({"mode": label, "q": MODE_Q[label], "time": time, "sigma": fmt_number(det.get("sigma")),
                               "noise_floor": fmt_number(det.get("noise_floor")),
                               "rate": f"{rate_name} = {fmt_number(det.get(rate_key))}",
                               "shortest_delay": fmt_ms(det.get("shortest_certified_delay_s"))})
    n_hold = sum(1 for r in rows if r["holds"])
    n_check = sum(1 for c in checks if c.holds)
    disagree = [r["id"] for r in rows if r["check_holds"] is not None and r["check_holds"] != r["holds"]]
    return {"rows": rows, "extra": extra, "sigmas": sigmas, "n_records": len(rows), "n_hold": n_hold,
            "n_checks": len(checks), "n_check_hold": n_check, "disagree": disagree}


def _assumption_rows(entry: Mapping[str, Any]) -> list[dict[str, Any]]:
    rows = []
    for a in entry.get("assumptions") or []:
        rows.append({"name": a.get("name"), "holds": bool(a.get("holds")), "measured": _fmt_value(a.get("measured")),
                     "bound": _fmt_value(a.get("bound")), "how": a.get("how", "")})
    return rows


def scenario_section(data: ScenarioData, index: int, backlash_half_gap_rad: float | None,
                     figures: bool = True) -> dict[str, Any]:
    """Everything the report shows of one verification, figures rendered to data URIs."""
    summary = data.summary
    m = summary["metrics"]
    head = headline(data)
    verdicts = []
    for c in summary["certificates"]:
        assumptions = _assumption_rows(c)
        verdicts.append({
            "id": c["id"], "verdict": c["verdict"], "certified": bool(c.get("certified", True)),
            "measured": fmt_number(c.get("measured")), "bound": fmt_number(c.get("bound")),
            "assumptions": assumptions, "n_met": sum(1 for a in assumptions if a["holds"]),
            "failed": [a for a in assumptions if not a["holds"]], "note": c.get("note", ""),
        })
    transitions = []
    for j, tr in enumerate(summary["transitions"], start=1):
        transitions.append({
            "n": j, "time_s": fmt_number(tr.get("time_s"), 6), "source": tr.get("source"), "target": tr.get("target"),
            "identified_at_s": fmt_number(tr.get("identified_at_s"), 6),
            "delay": fmt_ms(tr.get("identification_delay_s")),
            "flags": ", ".join(k.replace("_", " ") for k in ("early", "carried_over") if tr.get(k))
            + (f"wrong side {tr['wrong_side_samples']} samples" if tr.get("wrong_side_samples") else ""),
            "convergence": fmt_ms(tr.get("T_hs_convergence_time_s")),
            "decay_rate": fmt_number(tr.get("estimation_error_decay_rate_per_s")),
        })
    metric_rows = [
        ("T_hs max error", f"{fmt_number(m.get('T_hs_max_error_N_m'))} N m = "
                           f"{fmt_percent(m.get('T_hs_max_error_fraction_of_peak'))} of peak "
                           f"{fmt_number(m.get('T_hs_peak_N_m'))} N m "
                           f"(at {fmt_number(m.get('T_hs_max_error_time_s'), 6)} s)"),
        ("T_hs rms error", f"{fmt_number(m.get('T_hs_rms_error_N_m'))} N m"),
        ("θ_b max error", f"{fmt_number(m.get('theta_b_max_error_rad'))} rad"),
        ("T_hs convergence (to " + fmt_number(m.get("convergence_threshold_N_m")) + " N m)",
         ("not within every stay" if m.get("convergence_time_s") is None else fmt_ms(m.get("convergence_time_s")))
         + " (per transition: " + (", ".join(fmt_ms(c) for c in m.get("convergence_times_s") or []) or "-") + ")"),
        ("identification delays", ", ".join(fmt_ms(d) for d in m.get("detection_delays_s") or []) or "no transitions"),
        ("mode sequence (true)", " → ".join(m.get("mode_sequence_true") or [])),
        ("mode sequence (identified)", " → ".join(m.get("mode_sequence_estimated") or [])
         + ("  (exact)" if head.mode_sequence_exact else "  (differs)")),
        ("estimation error max (scaled, after start-up)", fmt_number(m.get("estimation_error_max_scaled"))),
        ("noise max (scaled)", fmt_number(m.get("noise_norm_max_scaled"))),
        ("load rate max", f"{fmt_number(m.get('load_rate_max_N_m_per_s'))} N m/s"),
        ("shortest dwell", fmt_ms(m.get("min_dwell_s"))),
    ]
    unmet = [v for v in verdicts if v["certified"] and v["verdict"] == ASSUMPTION_NOT_MET]
    unmet_assumptions = list(dict.fromkeys(f"{a['name']} (measured {a['measured']}, bound {a['bound']})"
                                           for v in unmet for a in v["failed"]))
    excluded = m.get("excluded_windows") or {}
    gain_file = summary.get("gain_file") or {}
    settings = (summary.get("scenario") or {}).get("settings") or {}
    section: dict[str, Any] = {
        "anchor": f"run-{index}-{_slug(data.title)}", "title": data.title, "source": data.source,
        "headline": head, "settings": [{"key": k, "value": _fmt_value(v), "unit": unit_of(k)}
                                       for k, v in settings.items()],
        "parameters_match": gain_file.get("plant_parameters_equal_gain_file"),
        "sigma": {k: fmt_number(v) for k, v in summary["observer"].get("sigma", {}).items()},
        "verdicts": verdicts, "transitions": transitions, "metrics": metric_rows,
        "violated": [v for v in verdicts if v["certified"] and v["verdict"] == VIOLATED],
        "unmet_ids": [v["id"] for v in unmet], "unmet_assumptions": unmet_assumptions,
        "excluded_note": excluded.get("note", ""), "not_verified": summary.get("not_verified") or [],
        "overview": None, "zooms": [], "zoom_omitted": max(0, len(summary["transitions"]) - ZOOM_MAX_TRANSITIONS),
    }
    if figures:
        section["overview"] = embedded_image(overview_figure(data, backlash_half_gap_rad))
        section["zooms"] = [embedded_image(f) for f in transition_figures(data)]
    return section


def monte_carlo_section(mc: MonteCarloData | None, backlash_half_gap_rad: float | None) -> dict[str, Any] | None:
    """Percentiles, verdict counts, histograms and the worst run of a Monte Carlo folder (None: not run)."""
    if mc is None:
        return None
    s = mc.summary
    p = s["percentiles"]
    percentiles = []
    for key, row in p.items():
        if isinstance(row, Mapping) and "p50" in row:
            percentiles.append({"metric": key, "unit": unit_of(key),
                                **{c: fmt_number(row.get(c)) for c in ("p5", "p50", "p95", "max", "n")}})
    counts = [{"id": cid, **{v: int(c.get(v, 0)) for v in VERDICTS}} for cid, c in sorted(s["verdict_counts"].items())]
    exact = (p.get("mode_sequence_exact_fraction") or {}).get("value")
    worst = s.get("worst_run") or {}
    worst_metrics = worst.get("metrics") or {}
    return {
        "source": mc.source, "runs": s.get("runs", len(s["per_run"])), "scenario": s.get("scenario"),
        "fraction": fmt_percent(s.get("fraction")), "seed": s.get("seed"),
        "perturbed": s.get("perturbed_parameters") or [], "percentiles": percentiles, "counts": counts,
        "exact": fmt_percent(exact), "never": (p.get("never_identified_transitions") or {}).get("count"),
        "wrong_side": s.get("wrong_side_samples_after_settled_traverse_total"),
        "failed": s.get("failed_runs") or [], "wall_time_s": fmt_number(s.get("wall_time_s"), 3),
        "executor": s.get("executor"), "figure": embedded_image(monte_carlo_figure(mc)),
        "worst_index": worst.get("index"),
        "worst_error": fmt_percent(worst_metrics.get("T_hs_max_error_fraction_of_peak")),
        "worst": None if mc.worst is None else scenario_section(mc.worst, 0, backlash_half_gap_rad),
    }


# ---------------------------------------------------------------------------------------------------------------
# the report


@dataclass(frozen=True)
class Report:
    """The rendered report: HTML and Markdown texts and the headlines the terminal summary prints."""

    html: str
    markdown: str
    headlines: tuple[Headline, ...]
    n_records: int
    n_hold: int
    n_checks: int
    n_check_hold: int
    monte_carlo: dict[str, Any] | None


def _environment(autoescape: bool) -> Any:
    import jinja2

    env = jinja2.Environment(loader=jinja2.PackageLoader("hybridcert.certificates", "templates"), autoescape=autoescape,
                             undefined=jinja2.StrictUndefined, trim_blocks=True, lstrip_blocks=True,
                             keep_trailing_newline=True)
    env.filters["num"] = fmt_number
    env.filters["ms"] = fmt_ms
    env.filters["percent"] = fmt_percent
    env.filters["unit"] = unit_of
    return env


def _package_version() -> str:
    from importlib import metadata

    try:
        return metadata.version("hybridcert")
    except metadata.PackageNotFoundError:
        return "0+unknown"


COMPARE_COLUMNS = (
    ("estimator", "estimator"), ("identification_delay_worst_s", "worst delay"),
    ("identification_delay_mean_s", "mean delay"), ("transitions_never_identified", "never identified"),
    ("T_hs_max_error_percent_of_peak", "T_hs max error [% of peak]"), ("T_hs_rms_error_N_m", "T_hs rms [N m]"),
    ("theta_b_max_error_rad", "theta_b max error [rad]"), ("mode_sequence_exact", "mode sequence exact"),
    ("compute_us_per_sample", "compute [us/sample]"),
)


def load_compare_dir(folder: str | Path) -> dict[str, Any]:
    """A folder written by ``hybridcert compare`` as a table for the report (its ``compare.json``)."""
    folder = Path(folder)
    data = _read_json(folder / "compare.json", "a compare folder")
    where = str(folder / "compare.json")
    rows = _require(data, where, "estimators", kind=list)
    table = []
    for row in rows:
        cells = []
        for key, _ in COMPARE_COLUMNS:
            value = row.get(key) if isinstance(row, Mapping) else None
            if key.endswith("_s") and isinstance(value, int | float):
                cells.append(fmt_ms(value))
            elif isinstance(value, bool):
                cells.append("yes" if value else "no")
            else:
                cells.append(value if isinstance(value, str) else fmt_number(value))
        table.append(cells)
    noise = "noise seed " + str(data.get("seed")) if data.get("noise") else "no noise"
    scenario = data.get("scenario")
    name = scenario.get("name") if isinstance(scenario, Mapping) else scenario
    return {"title": f"{name} ({noise})", "header": [h for _, h in COMPARE_COLUMNS], "rows": table,
            "source": str(folder)}


def build_report(doc: Mapping[str, Any], gain_file: str, scenarios: Sequence[ScenarioData],
                 checks: Sequence[CheckResult], monte_carlo: MonteCarloData | None = None,
                 generated_utc: str | None = None, comparisons: Sequence[dict[str, Any]] = ()) -> Report:
    """Render the HTML report and the Markdown summary.

    Parameters
    ----------
    doc
        The gain file (:func:`certificates.gain_io.read_gain_file`).
    gain_file
        Its path or name, as shown in the report.
    scenarios
        The verifications to show, in order.
    checks
        The independent re-check of ``doc`` (:func:`certificates.check.check_gain_file`).
    monte_carlo
        A Monte Carlo folder's data, or None (the report then says it was not run).
    generated_utc
        Time stamp shown in the report (default: now).

    Returns
    -------
    Report
    """
    runtime = doc.get("runtime") if isinstance(doc.get("runtime"), Mapping) else {}
    params = doc.get("parameters") if isinstance(doc.get("parameters"), Mapping) else {}
    alpha = runtime.get("backlash_half_gap_rad", (params.get("driveline") or {}).get("backlash_half_gap_rad"))
    alpha = None if alpha is None else float(alpha)
    certs = certificate_section(doc, checks)
    runs = [scenario_section(data, i, alpha) for i, data in enumerate(scenarios, start=1)]
    mc = monte_carlo_section(monte_carlo, alpha)
    provenance = doc.get("provenance") if isinstance(doc.get("provenance"), Mapping) else {}
    automaton = doc.get("automaton") if isinstance(doc.get("automaton"), Mapping) else {}
    driveline = params.get("driveline") or {}
    context = {
        "gain_file": gain_file,
        "generated_utc": generated_utc or datetime.now(UTC).strftime("%Y-%m-%d %H:%M:%S UTC"),
        "version": _package_version(),
        "provenance": [{"key": k, "value": _fmt_value(v)} for k, v in _flatten(provenance)],
        "git_revision": provenance.get("git_revision"),
        "parameters_sha256": provenance.get("parameters_sha256"),
        "plant": {
            "gear_ratio": fmt_number(driveline.get("gear_ratio")),
            "alpha": fmt_number(driveline.get("backlash_half_gap_rad")),
            "stiffness": fmt_number(driveline.get("half_shaft_stiffness_N_m_per_rad")),
            "damping": fmt_number(driveline.get("half_shaft_damping_N_m_s_per_rad")),
            "shafts": fmt_number(driveline.get("half_shaft_count")),
        },
        "parameter_groups": parameter_groups(doc),
        "automaton_modes": [{"label": k, **{f: v.get(f, "") for f in ("q", "invariant", "description")}}
                            for k, v in (automaton.get("modes") or {}).items()],
        "automaton_edges": list(automaton.get("edges") or []),
        "spec": spec_rows(doc),
        "scaling": [{"key": k, "value": fmt_number(v), "unit": unit_of(k)}
                    for k, v in ((doc.get("scaling") or {}).get("states") or {}).items()],
        "structure": structure_section(doc),
        "certificates": certs,
        "runs": runs,
        "monte_carlo": mc,
        "comparisons": list(comparisons),
        "headlines": [r["headline"] for r in runs],
        "verdicts": VERDICTS, "HOLDS": HOLDS, "VIOLATED": VIOLATED, "ASSUMPTION_NOT_MET": ASSUMPTION_NOT_MET,
    }
    html = _environment(True).get_template("report.html.j2").render(**context)
    markdown = _environment(False).get_template("report.md.j2").render(**context)
    return Report(html=html, markdown=markdown, headlines=tuple(r["headline"] for r in runs),
                  n_records=certs["n_records"], n_hold=certs["n_hold"], n_checks=certs["n_checks"],
                  n_check_hold=certs["n_check_hold"], monte_carlo=mc)


def markdown_path(html_path: str | Path) -> Path:
    """Where the Markdown summary goes: beside the HTML file, same stem (``report.html`` -> ``report.md``)."""
    return Path(html_path).with_suffix(".md")


def write_report(html_path: str | Path, report: Report) -> tuple[Path, Path]:
    """Write the HTML report and its Markdown summary (:func:`markdown_path`), both or neither, atomically.

    Returns
    -------
    (Path, Path)
        The HTML and Markdown paths.

    Raises
    ------
    ReportInputError
        The path is a folder, ends in ``.md``, or cannot be written (folders this call created are removed).
    """
    import os

    html_path = Path(html_path)
    md_path = markdown_path(html_path)
    if html_path.is_dir():
        raise ReportInputError(f"{html_path}: --out must be a file (e.g. report.html), not a folder")
    if md_path == html_path:
        raise ReportInputError(f"{html_path}: --out must not end in .md (the Markdown summary goes beside it)")
    if md_path.is_dir():
        raise ReportInputError(f"{md_path}: is a folder (the Markdown summary goes there)")
    folder = html_path.parent
    created = missing_folders(folder)
    umask = os.umask(0)
    os.umask(umask)
    try:
        with atomic_write(html_path, encoding="utf-8") as fh, atomic_write(md_path, encoding="utf-8") as fm:
            fh.write(report.html)
            fm.write(report.markdown)
        for path in (html_path, md_path):
            os.chmod(path, 0o666 & ~umask)  # temporaries are created 0600; a report is an ordinary file
    except OSError as err:
        remove_folders(created)
        raise ReportInputError(f"{html_path}: cannot write the report ({err.strerror or err})") from None
    return html_path, md_path
