"""Benchmark: our fixed-step simulator against scipy's ``solve_ivp`` with events, at the same accuracy.

What is compared, and how (the fairness rules):

* **Same problem.** Both integrate the same scenario from the same initial state and mode
  (:func:`~hybridcert.models.simulate.initial_state`, computed once and handed to both, so neither pays the
  trim); the ``solve_ivp`` side is the independent numpy re-implementation
  :func:`~hybridcert.models.reference.simulate_reference` (one ``solve_ivp`` call per mode stay and per
  input-breakpoint interval, terminal events on the guards).
* **Same accuracy measure.** A tight reference is computed (``--ref-method``, ``--ref-rtol``). Every configuration
  is scored against it the same way: the largest state error on our grid points (the sensor samples), each state
  normalised by its range over the run, and the largest switching-time error (infinite if the mode sequence
  differs). ``solve_ivp`` is evaluated on that grid through its dense output.
* **Same accuracy, then time.** ``solve_ivp`` is run at a sweep of ``rtol`` values (``atol = rtol *
  STATE_SCALE``) per method; for each method the loosest ``rtol`` whose two errors are both no worse than ours is
  the one timed against ours. The decade sweep is refined between the loosest passing decade ``r`` and the failing
  ``10 r`` by ``5 r`` and ``2 r`` (``--no-refine`` to skip), so that the comparison is not flattered by the
  coarseness of the sweep.
* **Run time only.** Wall times are medians of ``--repeats`` runs (default 5); the headline ratio is timed once
  more head to head, ours and the fastest ``solve_ivp`` at our accuracy alternating for ``2 repeats + 1`` rounds,
  so that a change of machine load weighs on both alike (the headline times ``solve_ivp`` alone; evaluating its
  dense output on our grid, which the simulator's result contains, is printed as a second ratio). Building the
  plant is not counted:
  it is timed separately and printed (the first build with a cold cache compiles the native library; later builds
  load it; building another parameter set in the same process reuses it).
* Our row uses the default backend (native code); the SX virtual machine (``build_plant(compiled=False)``) is
  timed as well, for reference. Our RHS count is 4 per RK4 step (event location and stiffness checks not counted).

The comparison at *our* accuracy is the headline (target: 20x). For context the script also prints the fastest
``solve_ivp`` that meets the requirement of the reference-agreement tests (states within 0.5 % of their ranges,
switching instants within 10 us), which is far looser than what either integrator delivers at its cheapest.

Usage::

    python scripts/bench_simulate.py [--scenario tip-out] [--repeats 5] [--methods Radau,LSODA,RK45,DOP853]
"""

from __future__ import annotations

import argparse
import gc
import math
import os
import statistics
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from rich.console import Console
from rich.table import Table

from hybridcert.models.automaton import Mode
from hybridcert.models.compiled import CACHE_DIR_ENV
from hybridcert.models.parameters import PowertrainParams, load_params
from hybridcert.models.plant import Plant, build_plant, clear_function_cache
from hybridcert.models.reference import STATE_SCALE, ReferenceResult, ReferenceSwitch, simulate_reference
from hybridcert.models.scenarios import SCENARIOS, Scenario, get_scenario
from hybridcert.models.simulate import SimulationOptions, SimulationResult, Switch, initial_state, simulate

TARGET_RATIO = 20.0
RANGE_FLOOR = 1e-9  # times STATE_SCALE: the normaliser of a state that stays constant over the run
DEFAULT_RTOLS = (1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-9, 1e-10, 1e-11, 1e-12)
REQUIRED_STATE_ERROR = 0.005  # tests/test_reference_agreement.py: within 0.5 % of the range
REQUIRED_SWITCH_ERROR_S = 10e-6  # ... and switching instants within 10 us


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
    refined: bool = False
    method: str = ""

    @property
    def speed(self) -> float:
        return self.simulated_s / self.wall_s

    def no_worse_than(self, other: Row) -> bool:
        return self.max_state_error <= other.max_state_error and self.max_switch_error_s <= other.max_switch_error_s

    def meets_requirement(self) -> bool:
        return self.max_state_error <= REQUIRED_STATE_ERROR and self.max_switch_error_s <= REQUIRED_SWITCH_ERROR_S


def median_time(fn: Callable[[], object], repeats: int) -> tuple[float, object]:
    """Median wall time of ``repeats`` calls (after one untimed warm-up call), and the last result."""
    out = fn()
    times = []
    gc.collect()
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def interleaved(fns: Sequence[Callable[[], object]], rounds: int) -> list[float]:
    """Median wall times of ``fns`` timed in turn, round after round, so that a change of machine load during the
    measurement weighs on all of them alike."""
    for fn in fns:
        fn()
    gc.collect()
    times: list[list[float]] = [[] for _ in fns]
    for _ in range(rounds):
        for fn, out in zip(fns, times, strict=True):
            t0 = time.perf_counter()
            fn()
            out.append(time.perf_counter() - t0)
    return [statistics.median(t) for t in times]


def errors(x: np.ndarray, edges: Sequence[tuple[object, object, float]], ref: ReferenceResult,
           x_ref: np.ndarray, scale: np.ndarray) -> tuple[float, float]:
    """(max normalised state error on the grid, max switching-time error) against the reference."""
    state_error = float(np.max(np.abs(x - x_ref) / scale))
    ref_edges = [(s.source, s.target, s.time_s) for s in ref.switches]
    if [e[:2] for e in edges] != [e[:2] for e in ref_edges]:
        return state_error, math.inf
    switch_error = max((abs(a[2] - b[2]) for a, b in zip(edges, ref_edges, strict=True)), default=0.0)
    return state_error, float(switch_error)


def timed_builds(params, console: Console) -> tuple[object, str]:
    """Build the plant three ways and say how long each took: cold cache (compiles), cached (loads the library
    from disk), and another parameter set in the same process (reuses the loaded functions).

    The cold build uses a temporary cache folder, so the user's cache is neither used nor changed.
    """
    saved = os.environ.get(CACHE_DIR_ENV)
    with tempfile.TemporaryDirectory(prefix="hybridcert-bench-") as tmp:
        os.environ[CACHE_DIR_ENV] = tmp
        try:
            clear_function_cache()
            t0 = time.perf_counter()
            cold = build_plant(params)
            cold_s = time.perf_counter() - t0
            clear_function_cache()
            t0 = time.perf_counter()
            plant = build_plant(params)
            cached_s = time.perf_counter() - t0
            t0 = time.perf_counter()
            build_plant(params.with_overrides({"driveline": {"half_shaft_damping_N_m_s_per_rad": 0.0}}))
            other_s = time.perf_counter() - t0
        finally:
            if saved is None:
                os.environ.pop(CACHE_DIR_ENV, None)
            else:
                os.environ[CACHE_DIR_ENV] = saved
    b = cold.build
    if b.backend == "native":
        text = (f"build_plant (not counted): first build {cold_s:.2f} s (C code generation {b.codegen_s:.2f} s, "
                f"gcc {b.compile_s:.2f} s), cached library {cached_s * 1e3:.0f} ms "
                f"(load {plant.build.load_s * 1e3:.1f} ms), another parameter set in-process {other_s * 1e3:.0f} ms")
    else:
        text = f"build_plant (not counted): {cold_s:.2f} s; backend: SX virtual machine ({b.reason})"
    console.print(text)
    return plant, plant.backend


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """The command line of the benchmark.

    Parameters
    ----------
    argv
        The arguments (default: ``sys.argv[1:]``).

    Returns
    -------
    argparse.Namespace
        The options (``--help`` lists them).
    """
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="tip-out", choices=sorted(SCENARIOS))
    ap.add_argument("--params", default=None, help="parameter file (partial; merged onto the default)")
    ap.add_argument("--repeats", type=int, default=5, help="timed runs of each configuration (median; >= 5)")
    ap.add_argument("--max-step", type=float, default=SimulationOptions().max_step_s,
                    help="our simulator's max_step_s (SimulationOptions)")
    ap.add_argument("--ref-method", default="Radau")
    ap.add_argument("--ref-rtol", type=float, default=1e-12,
                    help="rtol of the tight reference (its own error must be well below ours: ~1e-12)")
    ap.add_argument("--methods", default="Radau,LSODA,RK45,DOP853", help="comma-separated solve_ivp methods")
    ap.add_argument("--rtols", default=",".join(f"{r:.0e}" for r in DEFAULT_RTOLS))
    ap.add_argument("--no-refine", action="store_true", help="do not refine the rtol sweep by 5x and 2x steps")
    ap.add_argument("--no-vm", action="store_true", help="do not time the SX virtual machine")
    return ap.parse_args(argv)


@dataclass(frozen=True)
class Problem:
    """What every configuration integrates (one scenario from one initial state and mode) and how it is timed."""

    params: PowertrainParams
    scenario: Scenario
    x0: np.ndarray
    mode0: Mode
    options: SimulationOptions
    repeats: int
    console: Console

    def run_ours(self, plant: Plant) -> SimulationResult:
        """Our simulator on ``plant``, from the shared initial state (no trim)."""
        return simulate(plant, self.scenario, options=self.options, initial=(self.x0, self.mode0))

    def run_ivp(self, method: str, rtol: float) -> ReferenceResult:
        """``solve_ivp`` with events (:func:`simulate_reference`) from the shared initial state."""
        return simulate_reference(self.params, self.scenario, self.x0, self.mode0, method=method, rtol=rtol)


@dataclass(frozen=True)
class Scorer:
    """The tight reference on our grid points, against which every configuration is scored."""

    ref: ReferenceResult
    t_grid: np.ndarray
    x_ref: np.ndarray  # the reference's states on t_grid
    scale: np.ndarray  # per state: its range over the run (at least RANGE_FLOOR * STATE_SCALE)

    def score(self, x: np.ndarray, switches: Sequence[Switch | ReferenceSwitch]) -> tuple[float, float]:
        """(max normalised state error, max switching-time error) of states ``x`` on the grid and ``switches``."""
        edges = [(s.source, s.target, s.time_s) for s in switches]
        return errors(x, edges, self.ref, self.x_ref, self.scale)


def set_up(args: argparse.Namespace, console: Console) -> tuple[Problem, Plant, str]:
    """Load the parameters and the scenario, build the plant (timed, printed) and trim the shared initial state.

    Parameters
    ----------
    args
        The options (see :func:`parse_args`).
    console
        Where the scenario, the build times and the initial state are printed.

    Returns
    -------
    problem : Problem
        The problem every configuration integrates.
    plant : Plant
        The default (native when possible) plant.
    backend : str
        Its backend name.
    """
    params = load_params(args.params)
    scenario = get_scenario(args.scenario)
    console.print(f"[bold]scenario[/] {scenario.name} ({scenario.duration_s:g} s), "
                  f"parameters {args.params or 'default'}")
    plant, backend = timed_builds(params, console)
    x0, mode0 = initial_state(plant, scenario)
    console.print(f"same initial state for every run (quasi-steady trim, computed once, not counted): "
                  f"mode {mode0.label}, v = {x0[5]:.4f} m/s, omega_m = {x0[1]:.4f} rad/s")
    problem = Problem(params, scenario, x0, mode0, SimulationOptions(max_step_s=args.max_step),
                      max(1, args.repeats), console)
    return problem, plant, backend


def tight_reference(problem: Problem, t_grid: np.ndarray, method: str, rtol: float) -> tuple[Scorer, float]:
    """Compute the tight reference once (timed) and sample it on our grid points.

    Parameters
    ----------
    problem
        The problem.
    t_grid
        Our simulator's grid points (the sensor samples).
    method, rtol
        ``solve_ivp`` method and relative tolerance of the reference.

    Returns
    -------
    scorer : Scorer
        The reference, its states on the grid and the states' normalisers.
    wall_s : float
        The reference's wall time.
    """
    with problem.console.status(f"tight reference ({method}, rtol {rtol:g})"):
        t0 = time.perf_counter()
        ref = simulate_reference(problem.params, problem.scenario, problem.x0, problem.mode0, method=method,
                                 rtol=rtol)
        wall_s = time.perf_counter() - t0
    x_ref = ref.sample(t_grid).x
    scale = np.maximum(np.ptp(x_ref, axis=0), RANGE_FLOOR * np.asarray(STATE_SCALE))
    return Scorer(ref, t_grid, x_ref, scale), wall_s


def our_rows(problem: Problem, scorer: Scorer, plant: Plant, backend: str, ours_s: float,
             ours: SimulationResult, vm: bool) -> tuple[Row, list[Row]]:
    """Our row (default backend, already timed) and, if asked and the default is native, the SX VM's row.

    Parameters
    ----------
    problem, scorer
        The problem and the reference.
    plant, backend
        The default plant and its backend.
    ours_s, ours
        Wall time and result of our simulator on ``plant``.
    vm
        Whether to time the SX virtual machine too (builds a second plant).

    Returns
    -------
    ours_row : Row
        Our headline row.
    extra_rows : list of Row
        The VM row, or nothing.
    """
    T = problem.scenario.duration_s

    def our_row(label: str, wall: float, result: SimulationResult) -> Row:
        es, ew = scorer.score(result.x[result.on_grid], result.switches)
        return Row(label, None, wall, T, es, ew, 4 * result.n_steps)

    h_min = ours.min_integration_step_s
    steps = f"h = {ours.step_s:.0e} s" + ("" if h_min == ours.step_s else f" .. {h_min:.1e} s")
    ours_row = our_row(f"ours (RK4, {steps}, {backend})", ours_s, ours)
    extra_rows: list[Row] = []
    if vm and backend == "native":
        vm_plant = build_plant(problem.params, compiled=False)
        with problem.console.status("our simulator on the SX virtual machine"):
            vm_s, vm_out = median_time(lambda: problem.run_ours(vm_plant), problem.repeats)
        extra_rows.append(our_row(f"ours (RK4, {steps}, vm)", vm_s, vm_out))  # type: ignore[arg-type]
    return ours_row, extra_rows


def ivp_row(problem: Problem, scorer: Scorer, method: str, rtol: float, refined: bool = False) -> Row:
    """Time ``solve_ivp`` (median of the repeats) at one method and ``rtol`` and score it.

    Parameters
    ----------
    problem, scorer
        The problem and the reference.
    method, rtol
        The configuration.
    refined
        Whether ``rtol`` refines the decade sweep (marked ``*`` in the table).

    Returns
    -------
    Row
        The timed, scored configuration.
    """
    with problem.console.status(f"solve_ivp {method} rtol {rtol:g}"):
        wall, out = median_time(lambda: problem.run_ivp(method, rtol), problem.repeats)
    res: ReferenceResult = out  # type: ignore[assignment]
    es, ew = scorer.score(res.sample(scorer.t_grid).x, res.switches)
    return Row(f"solve_ivp {method}", rtol, wall, problem.scenario.duration_s, es, ew, res.n_rhs_evaluations,
               refined, method)


def sweep_method(problem: Problem, scorer: Scorer, method: str, rtols: Sequence[float], ours_row: Row,
                 args: argparse.Namespace) -> tuple[list[Row], Row | None]:
    """Time one method at every ``rtol`` and pick the loosest whose errors are no worse than ours.

    The decade sweep is refined by ``5 r`` and ``2 r`` above the loosest passing decade ``r`` (unless
    ``--no-refine``); an ``rtol`` at or below the reference's, with the reference's method, is skipped.

    Parameters
    ----------
    problem, scorer
        The problem and the reference.
    method
        The ``solve_ivp`` method.
    rtols
        The sweep, loosest first.
    ours_row
        Our row, the accuracy to reach.
    args
        The options (``ref_method``, ``ref_rtol``, ``no_refine``).

    Returns
    -------
    rows : list of Row
        The sweep's rows (with refinements), loosest first.
    chosen : Row or None
        The loosest row as accurate as ours, if any.
    """
    sweep: list[Row] = []
    for rtol in rtols:
        if method == args.ref_method and rtol <= args.ref_rtol:
            continue  # would compare the reference with itself
        sweep.append(ivp_row(problem, scorer, method, rtol))
    passing = [r for r in sweep if r.no_worse_than(ours_row)]
    best: Row | None = None
    if passing:
        best = passing[0]  # loosest first
        looser = [r for r in sweep if r.rtol is not None and best.rtol is not None and r.rtol > best.rtol]
        if looser and not args.no_refine:
            for factor in (5.0, 2.0):
                assert best.rtol is not None
                trial = ivp_row(problem, scorer, method, best.rtol * factor, refined=True)
                sweep.append(trial)
                if trial.no_worse_than(ours_row):
                    best = trial
                    break
    return sorted(sweep, key=lambda r: -(r.rtol or 0.0)), best


def sweep_methods(problem: Problem, scorer: Scorer, methods: Sequence[str], rtols: Sequence[float],
                  ours_row: Row, args: argparse.Namespace) -> tuple[list[Row], dict[str, Row]]:
    """:func:`sweep_method` for every method, in order.

    Returns
    -------
    rows : list of Row
        All rows, method by method.
    chosen : dict
        Per method that reaches our accuracy, its chosen row.
    """
    rows: list[Row] = []
    chosen: dict[str, Row] = {}
    for method in methods:
        sweep, best = sweep_method(problem, scorer, method, rtols, ours_row, args)
        if best is not None:
            chosen[method] = best
        rows += sweep
    return rows, chosen


def head_to_head(problem: Problem, plant: Plant, best: Row, t_grid: np.ndarray) -> tuple[float, float, float, int]:
    """Time ours and the fastest ``solve_ivp`` at our accuracy in alternation, ``2 repeats + 1`` rounds.

    Parameters
    ----------
    problem
        The problem.
    plant
        Our default plant.
    best
        The fastest chosen ``solve_ivp`` row.
    t_grid
        Our grid points, on which the third timing also evaluates ``solve_ivp``'s dense output.

    Returns
    -------
    tuple
        Median wall times of ours, of ``solve_ivp``, and of ``solve_ivp`` with its dense output sampled on the
        grid; and the number of rounds.
    """
    rounds = 2 * problem.repeats + 1

    def ours_run() -> SimulationResult:
        return problem.run_ours(plant)

    def best_run() -> ReferenceResult:
        return problem.run_ivp(best.method, best.rtol)  # type: ignore[arg-type]

    with problem.console.status(f"head to head: ours and {best.label} rtol {best.rtol:g}, {rounds} alternating "
                                f"rounds"):
        ours_h2h, best_h2h, sampled_h2h = interleaved([ours_run, best_run, lambda: best_run().sample(t_grid)],
                                                      rounds)
    return ours_h2h, best_h2h, sampled_h2h, rounds


def print_reference(console: Console, ref: ReferenceResult, method: str, rtol: float, wall_s: float) -> None:
    """Print the tight reference's configuration, cost and switches."""
    console.print(f"tight reference: {method} rtol {rtol:g}, {wall_s:.2f} s, "
                  f"{ref.n_rhs_evaluations} RHS, switches "
                  + ", ".join(f"{s.source.label}->{s.target.label} {s.time_s:.9f} s" for s in ref.switches))


def print_table(console: Console, problem: Problem, ours_row: Row, extra_rows: Sequence[Row], rows: Sequence[Row],
                chosen: Mapping[str, Row], refine: bool) -> None:
    """Print the table of every configuration: ours (bold), the extra rows, then the sweeps (chosen in green).

    Parameters
    ----------
    console
        Where to print.
    problem
        The problem (its scenario and repeats are in the title).
    ours_row, extra_rows, rows
        The rows, in the order printed.
    chosen
        The rows printed in bold green.
    refine
        Whether to print the footnote on refined rows.
    """
    table = Table(title=f"{problem.scenario.name}: wall time (median of {problem.repeats}) at measured accuracy")
    for col in ("configuration", "rtol", "wall [s]", "sim s / wall s", "max norm. state err", "max switch err [s]",
                "RHS evals", "ratio to ours", "as accurate"):
        table.add_column(col, justify="right" if col != "configuration" else "left")

    def add(row: Row, style: str | None = None) -> None:
        table.add_row(
            row.label,
            "-" if row.rtol is None else f"{row.rtol:.0e}" + (" *" if row.refined else ""),
            f"{row.wall_s:.4f}",
            f"{row.speed:.1f}",
            f"{row.max_state_error:.2e}",
            "sequence differs" if math.isinf(row.max_switch_error_s) else f"{row.max_switch_error_s:.1e}",
            f"{row.n_rhs}",
            f"{row.wall_s / ours_row.wall_s:.2f}",
            "-" if row.rtol is None else ("yes" if row.no_worse_than(ours_row) else "no"),
            style=style,
        )

    add(ours_row, "bold")
    for row in extra_rows:
        add(row)
    for row in rows:
        add(row, "bold green" if row in chosen.values() else None)
    console.print(table)
    if refine:
        console.print("* a refinement of the decade sweep (5x or 2x the loosest passing decade)")


def print_our_accuracy(console: Console, ours_row: Row, ours: SimulationResult, T: float, methods: Sequence[str],
                       chosen: Mapping[str, Row]) -> None:
    """Print our cost, and per method the ``rtol`` and time at which ``solve_ivp`` reaches our accuracy."""
    console.print(f"[bold]ours[/]: {ours_row.wall_s * 1e3:.2f} ms for {T:g} s simulated = "
                  f"{ours_row.speed:.0f} simulated s per wall s; {ours.n_steps} RK4 steps, "
                  f"{ours.n_rejected_chunks} rejected chunks, {ours.n_exact_stiffness_checks} eigenvalue checks")
    console.print("[bold]at our accuracy[/] (loosest rtol of each method whose errors are no worse than ours):")
    for method in methods:
        row = chosen.get(method)
        if row is None:
            console.print(f"  {method:7s}: no rtol in the sweep reaches our accuracy")
        else:
            console.print(f"  {method:7s}: rtol {row.rtol:.0e}, {row.wall_s:.4f} s vs ours {ours_row.wall_s:.4f} s "
                          f"-> solve_ivp / ours = {row.wall_s / ours_row.wall_s:.1f}x")


def print_head_to_head(console: Console, best: Row, times: tuple[float, float, float, int], T: float) -> None:
    """Print the headline ratio of the head-to-head timing (see :func:`head_to_head`) and the target verdict."""
    ours_h2h, best_h2h, sampled_h2h, rounds = times
    ratio = best_h2h / ours_h2h
    verdict = "met" if ratio >= TARGET_RATIO else "NOT met"
    console.print(f"[bold]fastest solve_ivp at our accuracy[/]: {best.label} rtol {best.rtol:.0e}; timed head to "
                  f"head (medians of {rounds} alternating runs): {best_h2h * 1e3:.1f} ms vs ours "
                  f"{ours_h2h * 1e3:.2f} ms ({T / ours_h2h:.0f} simulated s per wall s): "
                  f"[bold]ratio {ratio:.1f}x[/] (target >= {TARGET_RATIO:.0f}x: {verdict})")
    console.print(f"  the same deliverable (the states at every sensor sample): solve_ivp's dense output on our "
                  f"grid adds {(sampled_h2h - best_h2h) * 1e3:.1f} ms -> {sampled_h2h * 1e3:.1f} ms, ratio "
                  f"{sampled_h2h / ours_h2h:.1f}x (ours also records the signals T_hs, T_hb, ... at every row)")


def print_context(console: Console, rows: Sequence[Row], ours_row: Row) -> None:
    """Print the fastest ``solve_ivp`` that meets the reference-agreement tests' requirement, if any."""
    meeting = [r for r in rows if r.meets_requirement()]
    if meeting:
        fastest = min(meeting, key=lambda r: r.wall_s)
        console.print(f"context: the fastest solve_ivp within the tests' requirement (0.5 % of range, 10 us) is "
                      f"{fastest.label} rtol {fastest.rtol:.0e} at {fastest.wall_s:.4f} s "
                      f"({fastest.wall_s / ours_row.wall_s:.1f}x ours); ours cannot be made looser than one RK4 "
                      f"step per sensor sample")


def main(argv: Sequence[str] | None = None) -> int:
    """Run the benchmark and print its table and summary (see the module docstring); returns the exit code 0."""
    args = parse_args(argv)
    console = Console(width=160)
    problem, plant, backend = set_up(args, console)

    with console.status("our simulator"):
        ours_s, ours_out = median_time(lambda: problem.run_ours(plant), problem.repeats)
    ours: SimulationResult = ours_out  # type: ignore[assignment]
    scorer, ref_s = tight_reference(problem, ours.t_s[ours.on_grid], args.ref_method, args.ref_rtol)
    print_reference(console, scorer.ref, args.ref_method, args.ref_rtol, ref_s)

    ours_row, extra_rows = our_rows(problem, scorer, plant, backend, ours_s, ours, vm=not args.no_vm)
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    rtols = sorted((float(r) for r in args.rtols.split(",")), reverse=True)
    rows, chosen = sweep_methods(problem, scorer, methods, rtols, ours_row, args)

    print_table(console, problem, ours_row, extra_rows, rows, chosen, refine=not args.no_refine)
    T = problem.scenario.duration_s
    print_our_accuracy(console, ours_row, ours, T, methods, chosen)
    if chosen:
        best = min(chosen.values(), key=lambda r: r.wall_s)
        print_head_to_head(console, best, head_to_head(problem, plant, best, scorer.t_grid), T)
    print_context(console, rows, ours_row)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
