"""Every matplotlib figure of the toolkit: the report's and the simulated trajectories of ``hybridcert simulate``.

Figures are drawn on an Agg canvas (no display, no pyplot global state) and rendered to PNG bytes: the report embeds
them as base64 ``data:`` URIs (:func:`embedded_image`), ``hybridcert simulate`` writes ``trajectory.png``
(:func:`figure_png_bytes`, :func:`save_figure`).

The report's figures work on plain data (:class:`~.inputs.ScenarioData`, :class:`~.inputs.MonteCarloData`): the
columns of an ``estimates.csv`` and the JSON of a verification or Monte Carlo folder.
"""

from __future__ import annotations

import base64
import io
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from hybridcert.base import atomic_write
from hybridcert.certificates.report.formatting import fmt_ms
from hybridcert.models.automaton import MODES, Mode
from hybridcert.observer.gainfile import MODE_LABELS

if TYPE_CHECKING:
    from hybridcert.certificates.report.inputs import MonteCarloData, ScenarioData
    from hybridcert.models.simulate import SimulationResult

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
"""Default cap on the points drawn per curve: longer runs are thinned (mode changes and switching instants always
kept; rendering 10^5+ points per curve costs seconds and shows nothing more)."""
FIGURE_DPI = 100
"""Resolution of the PNGs the report embeds."""
TRAJECTORY_DPI = 120
"""Resolution of ``trajectory.png`` (``hybridcert simulate``)."""
MC_METRICS = (
    ("T_hs_max_error_fraction_of_peak", "T_hs max error [% of peak]", 100.0),
    ("T_hs_rms_error_N_m", "T_hs rms error [N m]", 1.0),
    ("theta_b_max_error_rad", "theta_b max error [rad]", 1.0),
    ("convergence_time_s", "T_hs convergence time [s]", 1.0),
)
"""Monte Carlo per-run metrics drawn as histograms: key, axis label, display factor."""
TRAVERSE_SHADE = {"color": "0.85", "alpha": 0.6, "linewidth": 0, "zorder": 0}
"""How the traverse intervals are shaded on every panel of a simulated trajectory."""


# ---------------------------------------------------------------------------------------------------------------
# canvas and PNG output


def _new_figure(width_in: float, height_in: float) -> Figure:
    """An empty figure with constrained layout on an Agg canvas."""
    fig = Figure(figsize=(width_in, height_in), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def figure_png_bytes(fig: Figure, dpi: int = TRAJECTORY_DPI) -> bytes:
    """Render ``fig`` to PNG bytes (so a caller can render fully before writing anything)."""
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=dpi)
    return buffer.getvalue()


def save_figure(fig: Figure, path: str | Path, dpi: int = TRAJECTORY_DPI) -> None:
    """Write ``fig`` as a PNG atomically (temporary name, then rename)."""
    data = figure_png_bytes(fig, dpi=dpi)
    with atomic_write(path, "wb") as handle:
        handle.write(data)


def png_data_uri(fig: Figure, dpi: int = FIGURE_DPI) -> str:
    """``fig`` as a ``data:image/png;base64,...`` URI (the figure must be on an Agg canvas)."""
    return "data:image/png;base64," + base64.b64encode(figure_png_bytes(fig, dpi)).decode("ascii")


def embedded_image(fig: Figure, dpi: int = FIGURE_DPI) -> dict[str, Any]:
    """``{"src": data URI, "width": pixels}``: the page shows each figure at its own size (never upscaled)."""
    width = round(float(fig.get_size_inches()[0]) * dpi)
    return {"src": png_data_uri(fig, dpi), "width": width}


# ---------------------------------------------------------------------------------------------------------------
# simulated trajectories (``hybridcert simulate``)


def _shade_traverses(ax: Axes, timeline: list[tuple[float, float, Mode]]) -> None:
    for start_s, end_s, mode in timeline:
        if mode == Mode.TRAVERSE:
            ax.axvspan(start_s, end_s, **TRAVERSE_SHADE)


def plotted_rows(result: SimulationResult, max_points: int = MAX_POINTS_PER_LINE) -> np.ndarray:
    """Rows of ``result`` to draw: every ``k``-th grid point so that about ``max_points`` remain, plus every
    switching instant and the last row (rendering 10^5+ points per curve costs seconds and shows nothing more)."""
    n = result.t_s.size
    stride = max(1, int(np.ceil(n / max_points)))
    keep = np.zeros(n, dtype=bool)
    keep[::stride] = True
    keep[~result.on_grid] = True
    keep[-1] = True
    return np.flatnonzero(keep)


def _backlash_panel(ax: Axes, t: np.ndarray, theta_b: np.ndarray, alpha: float) -> None:
    """:math:`\\theta_b` between its dashed limits :math:`\\pm\\alpha`."""
    ax.plot(t, theta_b, color="tab:green", linewidth=1.2, label=r"$\theta_b$")
    for level, text in ((alpha, r"$+\alpha$"), (-alpha, r"$-\alpha$")):
        ax.axhline(level, color="0.3", linestyle=":", linewidth=1.0)
        ax.annotate(text, xy=(1.0, level), xycoords=("axes fraction", "data"), xytext=(3, 0),
                    textcoords="offset points", va="center", fontsize="small")
    margin = 0.25 * alpha if alpha > 0 else 1e-3
    ax.set_ylim(-alpha - margin, alpha + margin)
    ax.set_ylabel(r"$\theta_b$ [rad]")


def _timeline_panel(ax: Axes, timeline: list[tuple[float, float, Mode]]) -> None:
    """The mode as a staircase over the stays of ``timeline``."""
    edges = np.array([start for start, _, _ in timeline] + [timeline[-1][1]])
    values = np.array([int(mode) for _, _, mode in timeline], dtype=float)
    ax.stairs(values, edges, baseline=None, color="tab:purple", linewidth=1.8)
    ax.set_yticks([int(m) for m in MODES], [m.label for m in MODES])
    ax.set_ylim(min(int(m) for m in MODES) - 0.5, max(int(m) for m in MODES) + 0.5)
    ax.set_ylabel("mode")
    ax.set_xlabel("time [s]")


def trajectory_figure(result: SimulationResult, backlash_half_gap_rad: float, gear_ratio: float,
                      title: str | None = None, max_points: int = MAX_POINTS_PER_LINE) -> Figure:
    """Four stacked panels sharing the time axis: speeds, half-shaft torque, backlash position, mode.

    Parameters
    ----------
    result
        The simulated truth; its rows are thinned to about ``max_points`` (see :func:`plotted_rows`).
    backlash_half_gap_rad
        :math:`\\alpha`, drawn as the dashed limits :math:`\\pm\\alpha` of :math:`\\theta_b`.
    gear_ratio
        :math:`i`: the motor speed is drawn as :math:`\\omega_m / i` so it overlays the wheel speed.
    title
        Figure title (e.g. the scenario name).
    max_points
        Cap on the points drawn per curve.

    Returns
    -------
    matplotlib.figure.Figure
        A figure on an Agg canvas, ready for :func:`save_figure`.
    """
    rows = plotted_rows(result, max_points)
    t = result.t_s[rows]
    timeline = result.mode_timeline()
    fig = _new_figure(9.0, 9.0)
    axes = fig.subplots(4, 1, sharex=True, height_ratios=(1.0, 1.0, 1.0, 0.6))
    ax_speed, ax_torque, ax_backlash, ax_mode = axes

    ax_speed.plot(t, result.state("omega_m")[rows] / gear_ratio, label=r"$\omega_m / i$", linewidth=1.2)
    ax_speed.plot(t, result.state("omega_w")[rows], label=r"$\omega_w$", linewidth=1.2, linestyle="--")
    ax_speed.set_ylabel("speed [rad/s]")
    ax_speed.legend(loc="best", fontsize="small")

    ax_torque.plot(t, result.signal("T_hs")[rows], color="tab:red", linewidth=1.2)
    ax_torque.axhline(0.0, color="0.4", linewidth=0.6)
    ax_torque.set_ylabel(r"$T_{hs}$ [N m]")

    _backlash_panel(ax_backlash, t, result.state("theta_b")[rows], backlash_half_gap_rad)
    _timeline_panel(ax_mode, timeline)

    for ax in axes:
        _shade_traverses(ax, timeline)
        ax.grid(True, linewidth=0.4, alpha=0.6)
    ax_mode.set_xlim(float(t[0]), float(t[-1]))
    if title:
        fig.suptitle(title)
    return fig


# ---------------------------------------------------------------------------------------------------------------
# the report's panels: residuals against sigma, identified versus true mode


def _mode_index(labels: np.ndarray) -> np.ndarray:
    lookup = {label: float(i) for i, label in enumerate(MODE_LABELS)}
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
    ax.set_yticks(range(len(MODE_LABELS)))
    ax.set_yticklabels([f"{MODE_Q[m]} {m}" if names else MODE_Q[m] for m in MODE_LABELS], fontsize="small")
    ax.set_ylim(-0.4, len(MODE_LABELS) - 0.6)
    if legend:
        ax.legend(loc="best", fontsize="x-small", framealpha=0.85)


# ---------------------------------------------------------------------------------------------------------------
# the report's figures: overview of a run, zooms on its transitions, Monte Carlo histograms


def _estimate_panels(ax_torque: Axes, ax_theta: Axes, t: np.ndarray, series: Mapping[str, np.ndarray],
                     rows: np.ndarray, backlash_half_gap_rad: float | None) -> None:
    """``T_hs`` and ``theta_b``, estimated against true, the latter between :math:`\\pm\\alpha`."""
    ax_torque.plot(t, series["T_hs_hat_N_m"][rows], color="tab:red", linewidth=0.8, label="T_hs estimate")
    ax_torque.plot(t, series["T_hs_N_m"][rows], color="0.1", linewidth=1.1, label="T_hs (true)", zorder=3)
    ax_torque.axhline(0.0, color="0.5", linewidth=0.6)
    ax_torque.set_ylabel("half-shaft torque\nT_hs [N m]")
    ax_torque.legend(loc="best", fontsize="x-small", framealpha=0.85)

    ax_theta.plot(t, series["theta_b_hat_rad"][rows], color="tab:red", linewidth=1.6, label="θ_b estimate")
    ax_theta.plot(t, series["theta_b_rad"][rows], color="0.1", linewidth=1.0, linestyle="--", label="θ_b (true)",
                  zorder=3)
    if backlash_half_gap_rad is not None:
        for sign in (-1.0, 1.0):
            ax_theta.axhline(sign * backlash_half_gap_rad, color="0.45", linewidth=0.8, linestyle=":")
    ax_theta.set_ylabel("backlash position\nθ_b [rad]")
    ax_theta.set_xlabel("time [s]")
    ax_theta.legend(loc="best", fontsize="x-small", framealpha=0.85)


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
    _estimate_panels(ax_torque, ax_theta, t, s, rows, backlash_half_gap_rad)
    for ax in axes:
        _shade_traverse(ax, stays)
        ax.grid(True, linewidth=0.3, alpha=0.6)
    if t.size:
        ax_theta.set_xlim(float(t[0]), float(t[-1]))
    fig.suptitle(f"{data.title}: residuals, mode, T_hs and θ_b (true traverses shaded)", fontsize="medium")
    return fig


def _transition_column(axes: np.ndarray, j: int, number: int, tr: Mapping[str, Any], data: ScenarioData,
                       stays: Sequence[tuple[float, float, str]], half_window_s: float) -> None:
    """Column ``j`` of a zoom figure: residuals, mode and ``T_hs`` around transition ``tr`` (the ``number``-th)."""
    s = data.series
    t_all = s["t_s"]
    t0 = float(tr["time_s"])
    rows = np.flatnonzero(np.abs(t_all - t0) <= half_window_s)
    x = 1e3 * (t_all[rows] - t0)
    ax_res, ax_mode, ax_torque = axes[0, j], axes[1, j], axes[2, j]
    _residual_panel(ax_res, x, s, rows, data.summary["observer"]["sigma"], legend=False)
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
    ax_res.set_title(f"#{number}: {tr.get('source')} → {tr.get('target')}\n"
                     f"at {t0:.4f} s, identified {'never' if delay is None else fmt_ms(delay)}",
                     fontsize="small")
    for ax in (ax_res, ax_mode, ax_torque):
        _shade_traverse(ax, stays, offset=t0, scale=1e3)
        ax.axvline(0.0, color="0.3", linewidth=0.8)
        if identified is not None:
            ax.axvline(1e3 * (float(identified) - t0), color="tab:red", linewidth=0.8, linestyle=":")
        ax.set_xlim(-1e3 * half_window_s, 1e3 * half_window_s)
        ax.grid(True, linewidth=0.3, alpha=0.6)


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
    stays = _stays(data.series["t_s"], data.series["mode"])
    transitions = list(data.summary["transitions"])[:max_transitions]
    figures = []
    for first in range(0, len(transitions), columns):
        chunk = transitions[first:first + columns]
        fig = _new_figure(min(11.0, 3.9 * len(chunk) + 1.6), 7.8)
        axes = fig.subplots(3, len(chunk), squeeze=False, height_ratios=(1.2, 0.8, 1.1))
        for j, tr in enumerate(chunk):
            _transition_column(axes, j, first + j + 1, tr, data, stays, half_window_s)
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


def _histogram_panel(ax: Axes, label: str, values: Sequence[float]) -> None:
    """A histogram of ``values`` with its 95th percentile (or "no values")."""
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
        _histogram_panel(ax, label, values)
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
