"""Figures of simulated trajectories (matplotlib, Agg canvas: no display, no pyplot global state)."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from hybridcert.base import atomic_write
from hybridcert.models.automaton import MODES, Mode
from hybridcert.models.simulate import SimulationResult

MAX_POINTS_PER_LINE = 20_000
"""Default cap on the points drawn per curve: longer runs are thinned (switching instants always kept)."""
TRAVERSE_SHADE = {"color": "0.85", "alpha": 0.6, "linewidth": 0, "zorder": 0}
"""How the traverse intervals are shaded on every panel."""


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
    fig = Figure(figsize=(9.0, 9.0), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(4, 1, sharex=True, height_ratios=(1.0, 1.0, 1.0, 0.6))
    ax_speed, ax_torque, ax_backlash, ax_mode = axes

    ax_speed.plot(t, result.state("omega_m")[rows] / gear_ratio, label=r"$\omega_m / i$", linewidth=1.2)
    ax_speed.plot(t, result.state("omega_w")[rows], label=r"$\omega_w$", linewidth=1.2, linestyle="--")
    ax_speed.set_ylabel("speed [rad/s]")
    ax_speed.legend(loc="best", fontsize="small")

    ax_torque.plot(t, result.signal("T_hs")[rows], color="tab:red", linewidth=1.2)
    ax_torque.axhline(0.0, color="0.4", linewidth=0.6)
    ax_torque.set_ylabel(r"$T_{hs}$ [N m]")

    alpha = backlash_half_gap_rad
    ax_backlash.plot(t, result.state("theta_b")[rows], color="tab:green", linewidth=1.2, label=r"$\theta_b$")
    for level, text in ((alpha, r"$+\alpha$"), (-alpha, r"$-\alpha$")):
        ax_backlash.axhline(level, color="0.3", linestyle=":", linewidth=1.0)
        ax_backlash.annotate(text, xy=(1.0, level), xycoords=("axes fraction", "data"), xytext=(3, 0),
                             textcoords="offset points", va="center", fontsize="small")
    margin = 0.25 * alpha if alpha > 0 else 1e-3
    ax_backlash.set_ylim(-alpha - margin, alpha + margin)
    ax_backlash.set_ylabel(r"$\theta_b$ [rad]")

    edges = np.array([start for start, _, _ in timeline] + [timeline[-1][1]])
    values = np.array([int(mode) for _, _, mode in timeline], dtype=float)
    ax_mode.stairs(values, edges, baseline=None, color="tab:purple", linewidth=1.8)
    ax_mode.set_yticks([int(m) for m in MODES], [m.label for m in MODES])
    ax_mode.set_ylim(min(int(m) for m in MODES) - 0.5, max(int(m) for m in MODES) + 0.5)
    ax_mode.set_ylabel("mode")
    ax_mode.set_xlabel("time [s]")

    for ax in axes:
        _shade_traverses(ax, timeline)
        ax.grid(True, linewidth=0.4, alpha=0.6)
    ax_mode.set_xlim(float(t[0]), float(t[-1]))
    if title:
        fig.suptitle(title)
    return fig


def figure_png_bytes(fig: Figure, dpi: int = 120) -> bytes:
    """Render ``fig`` to PNG bytes (so a caller can render fully before writing anything)."""
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=dpi)
    return buffer.getvalue()


def save_figure(fig: Figure, path: str | Path, dpi: int = 120) -> None:
    """Write ``fig`` as a PNG atomically (temporary name, then rename)."""
    data = figure_png_bytes(fig, dpi=dpi)
    with atomic_write(path, "wb") as handle:
        handle.write(data)
