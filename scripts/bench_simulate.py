"""Benchmark: our fixed-step simulator against scipy's ``solve_ivp`` with events, at the same accuracy.

Both integrate the same scenario from the same initial state (:func:`models.simulate.initial_state`); the
``solve_ivp`` side is the independent numpy re-implementation :func:`models.reference.simulate_reference` (one
``solve_ivp`` call per mode stay and per input-breakpoint interval, terminal events on the guards).

"Same accuracy" is measured, not assumed:

1. a tight reference is computed (``--ref-method``, ``--ref-rtol``);
2. our simulator's error against it: the largest state error on our grid points, each state normalised by its
   range over the run, and the largest switching-time error;
3. ``solve_ivp`` is run at a sequence of ``rtol`` values (``--methods``, ``--rtols``; ``atol = rtol *
   STATE_SCALE``) and its errors measured the same way, on the same grid (dense output);
4. for each method, the loosest ``rtol`` whose errors are both no worse than ours is the one timed against ours.

Rows with the reference's own method at or below its ``rtol`` are skipped (they would compare the reference with
itself). Wall times are medians of ``--repeats`` runs; the one-time ``build_plant`` is timed separately and left
out. Our RHS count is 4 per RK4 step of the grid (the few re-steps of event location are not counted).

Usage::

    python scripts/bench_simulate.py [--scenario tip-out] [--repeats 5] [--methods Radau,LSODA,RK45,DOP853]
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from models.parameters import load_params
from models.plant import build_plant
from models.reference import STATE_SCALE, ReferenceResult, simulate_reference
from models.scenarios import SCENARIOS, get_scenario
from models.simulate import SimulationOptions, SimulationResult, initial_state, simulate

TARGET_RATIO = 20.0
RANGE_FLOOR = 1e-9  # times STATE_SCALE: the normaliser of a state that stays constant over the run
DEFAULT_RTOLS = (1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-9, 1e-10, 1e-11, 1e-12)


@dataclass(frozen=True)
class Row:
    """One timed configuration."""

    label: str
    rtol: float | None
    wall_s: float
    simulated_s: float
    max_state_error: float  # max over states and grid points of |x - x_ref| / range(x_ref)
    max_switch_error_s: float  # inf if the mode sequence differs
    n_rhs: int

    @property
    def speed(self) -> float:
        return self.simulated_s / self.wall_s

    def no_worse_than(self, other: Row) -> bool:
        return self.max_state_error <= other.max_state_error and self.max_switch_error_s <= other.max_switch_error_s


def median_time(fn: Callable[[], object], repeats: int) -> tuple[float, object]:
    """Median wall time of ``repeats`` calls, and the last result."""
    times = []
    out = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def errors(t_grid: np.ndarray, x: np.ndarray, edges: Sequence[tuple[object, object, float]],
           ref: ReferenceResult, x_ref: np.ndarray, scale: np.ndarray) -> tuple[float, float]:
    """(max normalised state error on the grid, max switching-time error) against the reference."""
    state_error = float(np.max(np.abs(x - x_ref) / scale))
    ref_edges = [(s.source, s.target, s.time_s) for s in ref.switches]
    if [e[:2] for e in edges] != [e[:2] for e in ref_edges]:
        return state_error, math.inf
    switch_error = max((abs(a[2] - b[2]) for a, b in zip(edges, ref_edges, strict=True)), default=0.0)
    return state_error, float(switch_error)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="tip-out", choices=sorted(SCENARIOS))
    ap.add_argument("--params", default=None, help="parameter file (partial; merged onto the default)")
    ap.add_argument("--repeats", type=int, default=5, help="timed runs of each configuration (median)")
    ap.add_argument("--max-step", type=float, default=SimulationOptions().max_step_s,
                    help="our simulator's max_step_s (SimulationOptions)")
    ap.add_argument("--ref-method", default="Radau")
    ap.add_argument("--ref-rtol", type=float, default=1e-12,
                    help="rtol of the tight reference (its own error must be well below ours: ~1e-12)")
    ap.add_argument("--methods", default="Radau,LSODA,RK45,DOP853", help="comma-separated solve_ivp methods")
    ap.add_argument("--rtols", default=",".join(f"{r:.0e}" for r in DEFAULT_RTOLS))
    args = ap.parse_args(argv)
    console = Console(width=150)

    params = load_params(args.params)
    scenario = get_scenario(args.scenario)
    t0 = time.perf_counter()
    plant = build_plant(params)
    build_s = time.perf_counter() - t0
    x0, mode0 = initial_state(plant, scenario)
    T = scenario.duration_s

    console.print(f"[bold]scenario[/] {scenario.name} ({T:g} s), parameters {args.params or 'default'}, "
                  f"initial mode {mode0.label}; build_plant {build_s * 1e3:.1f} ms (one-time, not counted)")

    with console.status("our simulator"):
        options = SimulationOptions(max_step_s=args.max_step)
        ours_s, ours_out = median_time(lambda: simulate(plant, scenario, options=options), args.repeats)
    ours: SimulationResult = ours_out  # type: ignore[assignment]
    t_grid = ours.t_s[ours.on_grid]

    with console.status(f"tight reference ({args.ref_method}, rtol {args.ref_rtol:g})"):
        t0 = time.perf_counter()
        ref = simulate_reference(params, scenario, x0, mode0, method=args.ref_method, rtol=args.ref_rtol)
        ref_s = time.perf_counter() - t0
    x_ref = ref.sample(t_grid).x
    scale = np.maximum(np.ptp(x_ref, axis=0), RANGE_FLOOR * np.asarray(STATE_SCALE))
    console.print(f"tight reference: {args.ref_method} rtol {args.ref_rtol:g}, {ref_s:.2f} s, "
                  f"{ref.n_rhs_evaluations} RHS, switches "
                  + ", ".join(f"{s.source.label}->{s.target.label} {s.time_s:.9f} s" for s in ref.switches))

    e_state, e_switch = errors(t_grid, ours.x[ours.on_grid], [(s.source, s.target, s.time_s) for s in ours.switches],
                               ref, x_ref, scale)
    n_steps = round(T / ours.step_s)
    ours_row = Row(f"ours (RK4, h = {ours.step_s:.0e} s)", None, ours_s, T, e_state, e_switch, 4 * n_steps)

    rows: list[Row] = []
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    rtols = sorted((float(r) for r in args.rtols.split(",")), reverse=True)
    for method in methods:
        for rtol in rtols:
            if method == args.ref_method and rtol <= args.ref_rtol:
                continue
            with console.status(f"solve_ivp {method} rtol {rtol:g}"):
                wall, out = median_time(
                    lambda method=method, rtol=rtol: simulate_reference(params, scenario, x0, mode0, method=method,
                                                                        rtol=rtol),
                    max(1, min(args.repeats, 3)),
                )
            res: ReferenceResult = out  # type: ignore[assignment]
            es, ew = errors(t_grid, res.sample(t_grid).x, [(s.source, s.target, s.time_s) for s in res.switches],
                            ref, x_ref, scale)
            rows.append(Row(f"solve_ivp {method}", rtol, wall, T, es, ew, res.n_rhs_evaluations))

    chosen: dict[str, Row] = {}
    for method in methods:
        for row in rows:  # loosest first
            if row.label == f"solve_ivp {method}" and row.no_worse_than(ours_row):
                chosen[method] = row
                break

    table = Table(title=f"{scenario.name}: wall time (median) at measured accuracy")
    for col in ("configuration", "rtol", "wall [s]", "sim s / wall s", "max norm. state err", "max switch err [s]",
                "RHS evals", "ratio to ours", "as accurate"):
        table.add_column(col, justify="right" if col != "configuration" else "left")

    def add(row: Row, style: str | None = None) -> None:
        table.add_row(
            row.label,
            "-" if row.rtol is None else f"{row.rtol:.0e}",
            f"{row.wall_s:.3f}",
            f"{row.speed:.1f}",
            f"{row.max_state_error:.2e}",
            "sequence differs" if math.isinf(row.max_switch_error_s) else f"{row.max_switch_error_s:.1e}",
            f"{row.n_rhs}",
            f"{row.wall_s / ours_row.wall_s:.2f}",
            "-" if row.rtol is None else ("yes" if row.no_worse_than(ours_row) else "no"),
            style=style,
        )

    add(ours_row, "bold")
    for row in rows:
        add(row, "bold green" if row in chosen.values() else None)
    console.print(table)

    console.print("[bold]at our accuracy[/] (loosest rtol of each method whose errors are no worse than ours):")
    for method in methods:
        row = chosen.get(method)
        if row is None:
            console.print(f"  {method:7s}: no rtol in the sweep reaches our accuracy")
        else:
            console.print(f"  {method:7s}: rtol {row.rtol:.0e}, {row.wall_s:.3f} s vs ours {ours_row.wall_s:.3f} s "
                          f"-> solve_ivp / ours = {row.wall_s / ours_row.wall_s:.1f}x")
    if chosen:
        best = min(chosen.values(), key=lambda r: r.wall_s)
        ratio = best.wall_s / ours_row.wall_s
        verdict = "met" if ratio >= TARGET_RATIO else "NOT met"
        console.print(f"[bold]fastest solve_ivp at our accuracy[/]: {best.label} rtol {best.rtol:.0e}: "
                      f"ratio {ratio:.1f}x (target >= {TARGET_RATIO:.0f}x: {verdict})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
