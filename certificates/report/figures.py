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
from matplotlib.ticker import MaxNLocator, NullLocator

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
    ("theta_b_max_error_rad", "θ_b max error [mrad]", 1e3),
    ("convergence_time_s", "T_hs convergence time [ms]", 1e3),
)
"""Monte Carlo per-run metrics drawn as histograms: key, axis label, display factor."""
TRAVERSE_SHADE = {"color": "0.85", "alpha": 0.6, "linewidth": 0, "zorder": 0}
"""How the traverse intervals are shaded on every panel of a simulated trajectory."""
LEGEND_PT = 9.0
"""Legend text of the report's figures [pt] (at the figure's own size: the page never upscales a figure)."""
TICK_PT = 9.0
"""Tick labels and panel titles [pt]."""
LABEL_PT = 9.5
"""Axis labels [pt]."""
TITLE_PT = 10.5
"""Figure titles [pt]."""
OVERVIEW_WIDTH_IN = 11.6
"""Width of the report's wide figures [in]: 1 160 px at :data:`FIGURE_DPI`, the page's column at 1 280 px."""
BAND_COLOUR = "tab:orange"
"""Fill of the certified band ``T_hs^ +- T_hs_band_N_m``."""
BAND_EDGE = "tab:orange"
"""Edges of the certified band on the error panel."""
STD_COLOUR = "tab:purple"
"""Fill of the narrower band ``T_hs^ +- 3 T_hs_std_N_m``."""
COMPARE_COLOURS = ("tab:red", "tab:green", "tab:blue", "0.35")
"""Colours of the compared estimators, in the order of ``compare.json``."""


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
# the report's panels: inputs, identified versus true mode, T_hs with its band, the error, theta_b, residuals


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
            ax.axvspan((start - offset) * scale, (end - offset) * scale, color="0.82", alpha=0.5, linewidth=0, zorder=0)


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


def _style(ax: Axes) -> None:
    """Tick labels of at least :data:`TICK_PT`, a light grid."""
    ax.tick_params(labelsize=TICK_PT)
    ax.grid(True, linewidth=0.3, alpha=0.6)


def _legend_right(ax: Axes, handles: list[Any] | None = None, labels: list[str] | None = None) -> None:
    """The panel's legend beside it, on the right (the curves stay clear), at :data:`LEGEND_PT`."""
    if handles is None or labels is None:
        handles, labels = ax.get_legend_handles_labels()
    if handles:
        ax.legend(handles, labels, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=LEGEND_PT,
                  frameon=False, borderaxespad=0.0)


def _inputs_panel(ax: Axes, x: np.ndarray, inputs: Mapping[str, np.ndarray], rows: np.ndarray,
                  legend: bool = True) -> None:
    """The measured torque command and motor torque [N m], and the brake pressure [bar] on a right axis."""
    ax.plot(x, inputs["T_m_ref_N_m"][rows], color="tab:blue", linewidth=1.0, linestyle="--",
            label="T_m,ref (command, limited)")
    ax.plot(x, inputs["T_m_N_m"][rows], color="tab:cyan", linewidth=0.7, label="T_m (measured)")
    ax.set_ylabel("motor torque\n[N m]", fontsize=LABEL_PT)
    right = ax.twinx()
    right.plot(x, 1e-5 * inputs["p_FW_Pa"][rows], color="tab:brown", linewidth=0.6, alpha=0.7,
               label="p_FW brake pressure (measured)")
    right.set_ylabel("brake [bar]", fontsize=LABEL_PT, color="tab:brown")
    ax.set_zorder(right.get_zorder() + 1)  # the torques above the (noisy) pressure
    ax.patch.set_visible(False)
    right.tick_params(labelsize=TICK_PT, colors="tab:brown", axis="y")
    if legend:
        h1, l1 = ax.get_legend_handles_labels()
        h2, l2 = right.get_legend_handles_labels()
        # beside the right axis' tick labels
        ax.legend(h1 + h2, l1 + l2, loc="upper left", bbox_to_anchor=(1.07, 1.0), fontsize=LEGEND_PT,
                  frameon=False, borderaxespad=0.0)


def _mode_panel(ax: Axes, x: np.ndarray, true: np.ndarray, estimated: np.ndarray, names: bool = True) -> None:
    ax.step(x, _mode_index(true), where="post", color="0.2", linewidth=2.2, label="true mode")
    ax.step(x, _mode_index(estimated), where="post", color="tab:red", linewidth=1.2, linestyle="--",
            label="identified mode")
    ax.set_yticks(range(len(MODE_LABELS)))
    ax.set_yticklabels([f"{MODE_Q[m]} {m.replace('_', ' ')}" if names else MODE_Q[m] for m in MODE_LABELS],
                       fontsize=TICK_PT)
    ax.set_ylim(-0.4, len(MODE_LABELS) - 0.6)


def _band_columns(series: Mapping[str, np.ndarray], rows: np.ndarray
                  ) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The certified band and 3 std at ``rows`` (None where the file has no such column, or no finite value)."""
    band = series.get("T_hs_band_N_m")
    std = series.get("T_hs_std_N_m")
    band = None if band is None else np.asarray(band, dtype=float)[rows]
    std3 = None if std is None else 3.0 * np.asarray(std, dtype=float)[rows]
    if band is not None and not np.any(np.isfinite(band)):
        band = None
    if std3 is not None and not np.any(np.isfinite(std3)):
        std3 = None
    return band, std3


def _linear_threshold(std3: np.ndarray | None) -> float:
    """The symlog error axis is linear up to a power of ten at or above the median 3 std (at least 1 N m)."""
    if std3 is None:
        return 10.0
    positive = std3[np.isfinite(std3) & (std3 > 0)]
    if positive.size == 0:
        return 10.0
    return float(10.0 ** math.ceil(math.log10(max(1.0, float(np.median(positive))))))


def _torque_panel(ax: Axes, x: np.ndarray, series: Mapping[str, np.ndarray], rows: np.ndarray,
                  fit_signals: bool = False) -> None:
    """``T_hs^`` against ``T_hs`` inside the certified band ``T_hs^ +- T_hs_band`` and the band of 3 std.

    With ``fit_signals`` the axis is fitted to the torques and the 3-std band (the certified band, tens of times
    wider, then shades the panel and its edges are read on the error panel).
    """
    T = np.asarray(series["T_hs_N_m"], dtype=float)[rows]
    T_hat = np.asarray(series["T_hs_hat_N_m"], dtype=float)[rows]
    band, std3 = _band_columns(series, rows)
    if band is not None:
        ax.fill_between(x, T_hat - band, T_hat + band, color=BAND_COLOUR, alpha=0.35, linewidth=0,
                        label="certified band T̂_hs ± T_hs_band_N_m")
    if std3 is not None:
        ax.fill_between(x, T_hat - std3, T_hat + std3, color=STD_COLOUR, alpha=0.55, linewidth=0,
                        label="T̂_hs ± 3 T_hs_std_N_m")
    ax.plot(x, T_hat, color="tab:red", linewidth=0.9, label="T̂_hs estimate")
    ax.plot(x, T, color="0.05", linewidth=1.0, linestyle="--", label="T_hs (true)", zorder=3)
    ax.axhline(0.0, color="0.5", linewidth=0.6)
    if fit_signals and T.size:
        parts = [T, T_hat] + ([T_hat - std3, T_hat + std3] if std3 is not None else [])
        low = float(np.nanmin([np.nanmin(p) for p in parts]))
        high = float(np.nanmax([np.nanmax(p) for p in parts]))
        pad = 0.12 * max(high - low, 1.0)
        ax.set_ylim(low - pad, high + pad)
    ax.set_ylabel("T_hs [N m]", fontsize=LABEL_PT)


def _error_panel(ax: Axes, x: np.ndarray, series: Mapping[str, np.ndarray], rows: np.ndarray,
                 label_bands: bool = True) -> None:
    """The error ``T_hs^ - T_hs`` between ``+-T_hs_band`` and ``+-3 std``, on a symmetric log axis (the bands
    unlabelled without ``label_bands``: a figure-wide legend names them once, from the torque panel)."""
    error = (np.asarray(series["T_hs_hat_N_m"], dtype=float) - np.asarray(series["T_hs_N_m"], dtype=float))[rows]
    band, std3 = _band_columns(series, rows)
    if band is not None:
        ax.fill_between(x, -band, band, color=BAND_COLOUR, alpha=0.35, linewidth=0,
                        label="± T_hs_band_N_m" if label_bands else None)
        ax.plot(x, band, color=BAND_EDGE, linewidth=0.7)
        ax.plot(x, -band, color=BAND_EDGE, linewidth=0.7)
    if std3 is not None:
        ax.fill_between(x, -std3, std3, color=STD_COLOUR, alpha=0.55, linewidth=0,
                        label="± 3 T_hs_std_N_m" if label_bands else None)
    ax.plot(x, error, color="tab:red", linewidth=0.7, label="error T̂_hs − T_hs")
    ax.axhline(0.0, color="0.5", linewidth=0.6)
    ax.set_yscale("symlog", linthresh=_linear_threshold(std3), linscale=0.8)
    ax.yaxis.set_minor_locator(NullLocator())  # decades only: minor ticks cost drawing time and show nothing
    ax.set_ylabel("error [N m]\n(symlog)", fontsize=LABEL_PT)


def _theta_panel(ax: Axes, x: np.ndarray, series: Mapping[str, np.ndarray], rows: np.ndarray,
                 backlash_half_gap_rad: float | None) -> None:
    ax.plot(x, series["theta_b_hat_rad"][rows], color="tab:red", linewidth=1.4, label="θ̂_b estimate")
    ax.plot(x, series["theta_b_rad"][rows], color="0.05", linewidth=1.0, linestyle="--", label="θ_b (true)",
            zorder=3)
    if backlash_half_gap_rad is not None:
        for sign in (-1.0, 1.0):
            ax.axhline(sign * backlash_half_gap_rad, color="0.45", linewidth=0.8, linestyle=":")
    ax.set_ylabel("θ_b [rad]", fontsize=LABEL_PT)


def _residual_panel(ax: Axes, x: np.ndarray, series: Mapping[str, np.ndarray], rows: np.ndarray,
                    sigma: Mapping[str, Any]) -> None:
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
    ax.yaxis.set_minor_locator(NullLocator())
    if top > 0:
        ax.set_ylim(top=top * 3.0)
    ax.set_ylabel("residual\n(scaled)", fontsize=LABEL_PT)


def legend_labels(fig: Figure) -> list[str]:
    """Every legend entry of ``fig`` (its axes' and its own), in order, once each: what the figure draws, for its
    alt text."""
    labels: list[str] = []
    legends = [ax.get_legend() for ax in fig.axes] + list(fig.legends)
    for legend in legends:
        if legend is None:
            continue
        for text in legend.get_texts():
            if text.get_text() not in labels:
                labels.append(text.get_text())
    return labels


# ---------------------------------------------------------------------------------------------------------------
# the report's figures: overview of a run, zooms on its transitions, the comparison, Monte Carlo histograms


def overview_figure(data: ScenarioData, backlash_half_gap_rad: float | None,
                    max_points: int = MAX_POINTS_PER_LINE) -> Figure:
    """One run, panels sharing the time axis: inputs, mode, ``T_hs`` in its band, the error, ``theta_b``, residuals.

    Parameters
    ----------
    data
        One verification; its ``inputs`` (when known) give the top panel, its ``T_hs_band_N_m`` and
        ``T_hs_std_N_m`` columns (when the file has them) the certified band and the 3-std band.
    backlash_half_gap_rad
        :math:`\\alpha`, drawn as the limits :math:`\\pm\\alpha` of :math:`\\theta_b` (None: not drawn).
    max_points
        Curves are thinned to about this many points.

    Returns
    -------
    matplotlib.figure.Figure
        Stacked panels (the paper's Fig. 11 and more), true traverses shaded, legends on the right, on an Agg
        canvas.
    """
    s = data.series
    rows = _thin(s["t_s"], s["mode"], max_points)
    t = s["t_s"][rows]
    stays = _stays(s["t_s"], s["mode"])
    inputs = data.inputs
    ratios = ((0.9,) if inputs is not None else ()) + (0.6, 1.25, 1.0, 0.75, 0.95)
    fig = _new_figure(OVERVIEW_WIDTH_IN, 1.5 * sum(ratios) + 0.6)
    axes = list(fig.subplots(len(ratios), 1, sharex=True, height_ratios=ratios))
    stacked = list(axes)  # without the brake pressure's twin axis, which must not shade over the torques
    if inputs is not None:
        _inputs_panel(axes.pop(0), t, inputs, rows)
    ax_mode, ax_torque, ax_error, ax_theta, ax_res = axes
    _mode_panel(ax_mode, t, s["mode"][rows], s["mode_hat"][rows])
    _torque_panel(ax_torque, t, s, rows)
    _error_panel(ax_error, t, s, rows)
    _theta_panel(ax_theta, t, s, rows, backlash_half_gap_rad)
    _residual_panel(ax_res, t, s, rows, data.summary["observer"]["sigma"])
    for ax in stacked:
        _shade_traverse(ax, stays)
        _style(ax)
    for ax in axes:
        _legend_right(ax)
    ax_res.set_xlabel("time [s]", fontsize=LABEL_PT)
    if t.size:
        ax_res.set_xlim(float(t[0]), float(t[-1]))
    fig.suptitle(f"{data.title} (true traverses shaded)", fontsize=TITLE_PT)
    return fig


def _transition_column(axes: np.ndarray, j: int, number: int, tr: Mapping[str, Any], data: ScenarioData,
                       stays: Sequence[tuple[float, float, str]], half_window_s: float) -> None:
    """Column ``j`` of a zoom figure around transition ``tr`` (the ``number``-th): mode, ``T_hs`` in its bands,
    the error, residuals."""
    s = data.series
    t_all = s["t_s"]
    t0 = float(tr["time_s"])
    rows = np.flatnonzero(np.abs(t_all - t0) <= half_window_s)
    x = 1e3 * (t_all[rows] - t0)
    ax_mode, ax_torque, ax_error, ax_res = axes[:, j]
    _mode_panel(ax_mode, x, s["mode"][rows], s["mode_hat"][rows], names=j == 0)
    _torque_panel(ax_torque, x, s, rows, fit_signals=True)
    _error_panel(ax_error, x, s, rows, label_bands=False)
    _residual_panel(ax_res, x, s, rows, data.summary["observer"]["sigma"])
    ax_res.set_xlabel(f"t − {t0:.4f} s [ms]", fontsize=LABEL_PT)
    if j > 0:
        for ax in (ax_torque, ax_error, ax_res):
            ax.set_ylabel("")
    identified = tr.get("identified_at_s")
    delay = tr.get("identification_delay_s")
    ax_mode.set_title(f"#{number}: {tr.get('source')} → {tr.get('target')}\n"
                      f"at {t0:.4f} s, identified {'never' if delay is None else 'after ' + fmt_ms(delay)}",
                      fontsize=TICK_PT)
    for ax in (ax_mode, ax_torque, ax_error, ax_res):
        _shade_traverse(ax, stays, offset=t0, scale=1e3)
        ax.axvline(0.0, color="0.3", linewidth=0.8)
        if identified is not None:
            ax.axvline(1e3 * (float(identified) - t0), color="tab:red", linewidth=0.8, linestyle=":")
        ax.set_xlim(-1e3 * half_window_s, 1e3 * half_window_s)
        _style(ax)


def transition_figures(data: ScenarioData, half_window_s: float = ZOOM_HALF_WINDOW_S,
                       columns: int = ZOOM_COLUMNS, max_transitions: int = ZOOM_MAX_TRANSITIONS) -> list[Figure]:
    """A zoom of ``+-half_window_s`` on each true transition: mode, ``T_hs`` in its bands, the error with the
    certified band and 3 std, residuals (the paper's Fig. 12 and more).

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
        One figure per ``columns`` transitions (empty without transitions), one legend below each.
    """
    stays = _stays(data.series["t_s"], data.series["mode"])
    transitions = list(data.summary["transitions"])[:max_transitions]
    figures = []
    for first in range(0, len(transitions), columns):
        chunk = transitions[first:first + columns]
        fig = _new_figure(OVERVIEW_WIDTH_IN, 7.4)
        axes = fig.subplots(4, len(chunk), squeeze=False, height_ratios=(0.7, 1.1, 1.0, 0.9))
        for j, tr in enumerate(chunk):
            _transition_column(axes, j, first + j + 1, tr, data, stays, half_window_s)
        handles, labels = [], []
        for ax in axes[:, 0]:
            h, lab = ax.get_legend_handles_labels()
            for handle, label in zip(h, lab, strict=True):
                if label not in labels:
                    handles.append(handle)
                    labels.append(label)
        fig.legend(handles, labels, loc="outside lower center", ncol=min(4, len(labels)), fontsize=LEGEND_PT,
                   frameon=False)
        fig.suptitle(f"{data.title}: ±{1e3 * half_window_s:.0f} ms around each true transition "
                     "(solid line: true switch; dotted: identified)", fontsize=TITLE_PT)
        figures.append(fig)
    return figures


ESTIMATOR_NAMES = {
    "certified_observer": "certified observer (this gain file)",
    "place_lqe_observer": "same observer, place/dlqe gains",
    "imm": "IMM over per-mode Kalman filters",
    "kf_contact": "Kalman filter ignoring the backlash",
}
"""How the comparison's estimators are named in its figure."""


def comparison_figure(table: Mapping[str, Any]) -> Figure:
    """The comparison of one compare folder: each estimator's ``T_hs`` error on one axis (the whole run, and the
    transitions), and each one's compute time per sample.

    Parameters
    ----------
    table
        A compare folder (:func:`~.inputs.load_compare_dir`) with its ``traces`` (:func:`~.rerun.comparison_traces`);
        without them only the compute times are drawn.

    Returns
    -------
    matplotlib.figure.Figure
    """
    traces = table.get("traces")
    estimators = list(table.get("estimators") or [])
    if traces is not None:
        fig = _new_figure(OVERVIEW_WIDTH_IN, 3.9)
        ax_run, ax_zoom, ax_cpu = fig.subplots(1, 3, width_ratios=(1.5, 1.0, 0.8))
        t = np.asarray(traces["t_s"], dtype=float)
        mode = np.asarray(traces["mode"]).astype(str)
        change = np.flatnonzero(mode[1:] != mode[:-1]) + 1
        stays = _stays(t, mode)
        for k, (name, error) in enumerate(traces["errors"].items()):
            colour = COMPARE_COLOURS[k % len(COMPARE_COLOURS)]
            width = 1.1 if name == "certified_observer" else 0.7
            for ax in (ax_run, ax_zoom):
                ax.plot(t, error, color=colour, linewidth=width, label=ESTIMATOR_NAMES.get(name, name),
                        zorder=3 if name == "certified_observer" else 2)
        for ax in (ax_run, ax_zoom):
            _shade_traverse(ax, stays)
            ax.axhline(0.0, color="0.5", linewidth=0.6)
            _style(ax)
            ax.set_xlabel("time [s]", fontsize=LABEL_PT)
        ax_run.set_ylabel("T̂_hs − T_hs [N m]", fontsize=LABEL_PT)
        startup = float(table.get("startup_s") or 0.0)
        after = t >= startup
        if after.any() and t.size:
            ax_run.set_xlim(float(t[after][0]), float(t[-1]))
            values = np.concatenate([e[after] for e in traces["errors"].values()])
            pad = 0.08 * max(float(np.ptp(values)), 1.0)
            ax_run.set_ylim(float(np.min(values)) - pad, float(np.max(values)) + pad)
        ax_run.set_title(f"the whole run after the {fmt_ms(startup)} start-up" if startup > 0 else "the whole run",
                         fontsize=TICK_PT)
        if change.size and t.size:
            low, high = float(t[change[0]]) - 0.05, float(t[change[-1]]) + 0.15
            ax_zoom.set_xlim(max(float(t[0]), low), min(float(t[-1]), high))
            inside = (t >= low) & (t <= high)
            values = np.concatenate([e[inside] for e in traces["errors"].values()]) if inside.any() else []
            if len(values):
                pad = 0.08 * max(float(np.ptp(values)), 1.0)
                ax_zoom.set_ylim(float(np.min(values)) - pad, float(np.max(values)) + pad)
            ax_zoom.set_title("around the transitions", fontsize=TICK_PT)
        else:
            ax_zoom.set_title("no transition", fontsize=TICK_PT)
        handles, labels = ax_run.get_legend_handles_labels()
        fig.legend(handles, labels, loc="outside lower center", ncol=4, fontsize=LEGEND_PT, frameon=False)
    else:
        fig = _new_figure(6.5, 2.6)
        ax_cpu = fig.subplots(1, 1)
    names = [ESTIMATOR_NAMES.get(e["name"], e["name"]) for e in estimators]
    values = [e.get("compute_us_per_sample") for e in estimators]
    y = np.arange(len(names))
    ax_cpu.barh(y, [v if v is not None else 0.0 for v in values],
                color=[COMPARE_COLOURS[k % len(COMPARE_COLOURS)] for k in range(len(names))])
    for k, v in enumerate(values):
        ax_cpu.annotate("-" if v is None else f"{v:.3g} µs", xy=(0.0 if v is None else v, k), xytext=(3, 0),
                        textcoords="offset points", va="center", fontsize=TICK_PT)
    ax_cpu.set_yticks(y, [n.split(" (")[0] if traces is not None else n for n in names] if names else [])
    ax_cpu.yaxis.set_visible(traces is None)
    ax_cpu.invert_yaxis()
    finite = [v for v in values if v is not None]
    if finite:
        ax_cpu.set_xlim(0.0, 1.35 * max(finite))
    ax_cpu.set_xlabel("compute [µs per sample]", fontsize=LABEL_PT)
    ax_cpu.set_title("compute time (same colours)" if traces is not None else "compute time", fontsize=TICK_PT)
    _style(ax_cpu)
    fig.suptitle(f"compare: {table.get('title', '')}", fontsize=TITLE_PT)
    return fig


def _histogram_panel(ax: Axes, label: str, values: Sequence[float]) -> None:
    """A histogram of ``values`` with its 95th percentile (or "no values")."""
    if values:
        bins = int(min(30, max(5, len(values) // 2)))
        ax.hist(values, bins=bins, color="tab:blue", edgecolor="white", linewidth=0.5)
        ax.axvline(float(np.percentile(values, 95)), color="tab:red", linestyle="--", linewidth=1.0,
                   label="p95")
        ax.legend(loc="upper right", fontsize=LEGEND_PT)
    else:
        ax.text(0.5, 0.5, "no values", ha="center", va="center", transform=ax.transAxes, fontsize=TICK_PT)
    ax.set_xlabel(label, fontsize=LABEL_PT)
    ax.set_ylabel("runs" if "every transition" not in label else "transitions", fontsize=LABEL_PT)
    ax.yaxis.set_major_locator(MaxNLocator(integer=True))
    _style(ax)


def monte_carlo_figure(mc: MonteCarloData) -> Figure:
    """Histograms of the per-run metrics, of the identification delays, and of each run's share of samples within
    3 std of ``T_hs^`` (whether the mode sequence was exact, when the runs carry no ``error_band``)."""
    runs = [r for r in mc.summary["per_run"] if "error" not in r]
    fig = _new_figure(OVERVIEW_WIDTH_IN, 5.4)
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
    coverage = [100.0 * float(r["error_band"]["std3_fraction_inside"]) for r in runs
                if isinstance(r.get("error_band"), Mapping)
                and isinstance(r["error_band"].get("std3_fraction_inside"), int | float)]
    if coverage:  # the band's calibration, run by run
        _histogram_panel(ax, "samples within ±3 T_hs_std_N_m [% of the run]", coverage)
        ax.axvline(99.73, color="0.2", linestyle=":", linewidth=1.2, label="99.73 % (Gaussian)")
        ax.legend(loc="upper left", fontsize=LEGEND_PT)
    else:
        exact = sum(1 for r in runs if r.get("mode_sequence_exact"))
        ax.bar(["exact", "not exact"], [exact, len(runs) - exact], color=["tab:green", "tab:red"])
        ax.set_ylabel("runs", fontsize=LABEL_PT)
        ax.set_xlabel("identified mode sequence", fontsize=LABEL_PT)
        ax.yaxis.set_major_locator(MaxNLocator(integer=True))
        _style(ax)
    n = mc.summary.get("runs", len(mc.summary["per_run"]))
    fraction = mc.summary.get("fraction")
    draw = mc.summary.get("draw")
    if isinstance(fraction, int | float) and fraction == 0:
        plant = "the nominal plant"
    elif isinstance(draw, Mapping) and draw.get("source"):
        plant = f"plants drawn from {draw['source']}"
    else:
        plant = f"parameters ±{100 * float(fraction or 0.0):.0f} %"
    fig.suptitle(f"Monte Carlo: {n} runs of {mc.summary.get('scenario', 'the scenario')} on {plant}, noise seeds "
                 f"from master seed {mc.summary.get('seed', '-')}", fontsize=TITLE_PT)
    return fig
