"""Benchmark: the runtime observer and ``hybridcert replay`` on a 10-minute, 1 kHz log (600 000 samples).

The log is simulated, not tiled: the ``tip-in-out`` scenario (repeated tip-in/out, a square-wave torque command
about zero, so the backlash is crossed twice a period) is run for ``(n - 1) * T_s`` seconds, giving exactly
``n = duration * 1 kHz`` samples, sampled with sensor noise (seed 0) and written with
:func:`models.trajectory_io.write_measurements_csv`, like ``hybridcert simulate``'s measurements.csv. The gain
file is synthesised from the default parameters and spec.

Timed, each as the median of ``--repeats`` runs:

- reading the log (:func:`observer.logs.read_measurement_log`, with all its checks);
- :meth:`observer.runtime.HybridStateObserver.run` over it (a fresh observer each time), and over the same log
  with one missing sample (NaN in the middle: the hold path);
- writing the estimates as CSV (:func:`observer.logs.write_estimates_csv`, pyarrow's formatter when it is
  installed) and as Parquet (:func:`observer.logs.write_estimates_parquet`, needs pyarrow); for reference, the
  numpy-only reader (``np.loadtxt``) and CSV writer (``repr``) of a machine without pyarrow;
- the whole ``hybridcert replay`` command in a subprocess (interpreter start and imports included), and, for
  reference, the same interpreter start with ``hybridcert --help``.

Each observer stage is timed for both engines side by side: numpy (``HybridStateObserver.run``, the reference) and
C (:class:`observer.c_engine.CObserverEngine`: the generated C step compiled once per gain file, the whole log in
one call; ``replay --engine c``), with the ratio numpy / C, and "read + run + write" for CSV and for Parquet
estimates (the sum of the three medians: the replay's work without interpreter start and imports). The C engine's
estimates are checked against numpy's (max abs difference per column, modes identical) and its build is timed
cold (compiling into an empty cache) and warm (from the cache). The C engine's target is read + run + write of
600 000 samples within 0.5 s; it is printed for both estimate formats.

The target is the whole replay of 600 000 samples within 10 s; the ratio printed is replay time / 10 s (<= 1
meets it; for a shorter ``--duration-s`` the replay time is projected: interpreter start once, the rest per
sample). ``--profile-samples N`` adds a cProfile of ``run`` over the first N samples.

Then the Monte Carlo: ``hybridcert verify GAINS --scenario tip-out --monte-carlo N --seed 0`` (``N = 200`` by
default, ``--monte-carlo 0`` skips it) in a subprocess on the default process pool, with ``--engine numpy`` and
``--engine c`` side by side (C when a compiler exists), each timed once (``--mc-repeats`` for a median; the engines
alternate, so that both see the same load, and the load average is printed with each run), against its target of
200 runs within 120 s on 2 cores: the ratio printed is wall time / 120 s, projected linearly in the runs for another
``N``, and numpy / C. Its percentiles come from the command's monte_carlo.json; the two engines' percentiles and
verdict counts are compared (equal to 1e-9 relative).

Usage::

    python scripts/bench_observer.py [--duration-s 600] [--repeats 3] [--workdir DIR] [--log FILE] [--gains FILE]
                                     [--monte-carlo 200] [--mc-repeats 1]
"""

from __future__ import annotations

import argparse
import cProfile
import io
import math
import pstats
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from hybridcert.cmd_replay import unknown_truth
from hybridcert.observer import logs
from hybridcert.observer.c_engine import CObserverEngine
from hybridcert.observer.gainfile import read_gain_document
from hybridcert.observer.logs import (
    mode_timeline,
    parquet_available,
    read_measurement_log,
    write_estimates_csv,
    write_estimates_parquet,
)
from hybridcert.observer.runtime import HybridStateObserver

TARGET_SAMPLES = 600_000
TARGET_S = 10.0
"""Target: ``hybridcert replay`` of :data:`TARGET_SAMPLES` samples within this wall time."""
TARGET_MC_RUNS = 200
TARGET_MC_S = 120.0
"""Target: a Monte Carlo of :data:`TARGET_MC_RUNS` tip-out runs within this wall time (2 cores)."""
TARGET_C_IO_S = 0.5
"""Target: the C engine's read + run + write of :data:`TARGET_SAMPLES` samples within this wall time."""
COMPARED_COLUMNS = ("T_hs_hat_N_m", "theta_b_hat_rad", "residual_contact", "residual_traverse", "x_hat")


def median_time(fn: Callable[[], Any], repeats: int) -> tuple[float, Any]:
    """Median wall time of ``repeats`` calls of ``fn``, and the last call's result."""
    times = []
    out = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def without_pyarrow(fn: Callable[[], Any]) -> Callable[[], Any]:
    """``fn`` as on a machine without pyarrow (the numpy-only reader and writer of :mod:`observer.logs`)."""

    def call() -> Any:
        saved = logs.pyarrow_modules
        logs.pyarrow_modules = lambda: None  # type: ignore[assignment]
        try:
            return fn()
        finally:
            logs.pyarrow_modules = saved  # type: ignore[assignment]

    return call


def make_gains(path: Path) -> None:
    """Synthesize the default design and write its gain file to ``path``."""
    from hybridcert.models.parameters import load_params
    from hybridcert.synthesis.gainfile import synthesize, write_gain_file
    from hybridcert.synthesis.spec import load_spec

    result = synthesize(load_params(), load_spec())
    if result.failures:
        raise SystemExit("synthesis failed: " + " | ".join(result.failures))
    write_gain_file(path, result.gains)


def make_log(path: Path, scenario_name: str, n_samples: int, seed: int, console: Console) -> None:
    """Simulate ``scenario_name`` for ``n_samples`` sensor samples and write its measurements.csv to ``path``."""
    from hybridcert.models.parameters import load_params
    from hybridcert.models.plant import build_plant
    from hybridcert.models.scenarios import get_scenario
    from hybridcert.models.sensors import measure
    from hybridcert.models.simulate import simulate
    from hybridcert.models.trajectory_io import write_measurements_csv

    params = load_params()
    Ts = params.sensors.sample_time_s
    duration_s = (n_samples - 1) * Ts
    t0 = time.perf_counter()
    result = simulate(build_plant(params), get_scenario(scenario_name, duration_s=duration_s))
    sim_s = time.perf_counter() - t0
    measurements = measure(result, params.sensors, seed=seed, noise=True)
    if measurements.t_s.size != n_samples:
        raise SystemExit(f"expected {n_samples} samples, the simulation gave {measurements.t_s.size}")
    t0 = time.perf_counter()
    write_measurements_csv(path, measurements)
    console.print(f"simulated {scenario_name} for {duration_s:.3f} s ({len(result.switches)} plant switches) in "
                  f"{sim_s:.1f} s; wrote {n_samples} samples to {path} in {time.perf_counter() - t0:.1f} s",
                  markup=False, soft_wrap=True)


def replay_command(gains: Path, log: Path, out: Path, engine: str = "numpy") -> list[str]:
    """The ``hybridcert replay`` command line, run with this interpreter."""
    return [sys.executable, "-m", "hybridcert", "replay", str(gains), "--log", str(log), "--out", str(out),
            "--engine", engine]


def engine_differences(ref: dict[str, np.ndarray], got: dict[str, np.ndarray]) -> tuple[bool, dict[str, float]]:
    """Whether the modes are identical at every sample, and the max abs difference of each compared column."""
    same = bool(np.array_equal(ref["mode_hat"], got["mode_hat"]) and np.array_equal(ref["held"], got["held"]))
    return same, {name: float(np.max(np.abs(got[name] - ref[name]), initial=0.0)) for name in COMPARED_COLUMNS}


def run_checked(command: Sequence[str]) -> str:
    """Run ``command``; its stdout, or exit with its stderr if it fails."""
    done = subprocess.run(list(command), capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(command)} failed ({done.returncode}): {done.stderr.strip()}")
    return done.stdout


def monte_carlo_command(gains: Path, runs: int, out: Path, engine: str = "numpy") -> list[str]:
    """The ``hybridcert verify --monte-carlo`` command line of the benchmark (tip-out, seed 0)."""
    return [sys.executable, "-m", "hybridcert", "verify", str(gains), "--scenario", "tip-out", "--monte-carlo",
            str(runs), "--seed", "0", "--out", str(out), "--engine", engine]


def _close(a: Any, b: Any, rtol: float = 1e-9) -> bool:
    """Two JSON values equal, numbers to ``rtol`` relative (at least 1 absolute)."""
    if isinstance(a, dict) and isinstance(b, dict):
        return set(a) == set(b) and all(_close(a[k], b[k], rtol) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_close(x, y, rtol) for x, y in zip(a, b, strict=True))
    if isinstance(a, float) or isinstance(b, float):
        return a is not None and b is not None and abs(a - b) <= rtol * max(1.0, abs(a), abs(b))
    return a == b


def bench_monte_carlo(gains: Path, runs: int, repeats: int, work: Path, console: Console) -> float:
    """Time the Monte Carlo command with each engine; print the throughput, percentiles, the ratio to its target
    and numpy / C. Returns the ratio to the target of the faster engine."""
    import json
    import os

    from hybridcert.observer.c_engine import unavailable_reason

    reason = unavailable_reason()
    engines = ("numpy", "c") if reason is None else ("numpy",)
    if reason is not None:
        console.print(f"Monte Carlo with the C engine: not measured ({reason})", markup=False, soft_wrap=True)
    times: dict[str, list[float]] = {engine: [] for engine in engines}
    loads: dict[str, list[str]] = {engine: [] for engine in engines}
    for _ in range(repeats):
        for engine in engines:  # alternating: both engines see the same load
            before = os.getloadavg()[0]
            t0 = time.perf_counter()
            run_checked(monte_carlo_command(gains, runs, work / f"monte_carlo_{engine}", engine))
            times[engine].append(time.perf_counter() - t0)
            loads[engine].append(f"{before:.1f}-{os.getloadavg()[0]:.1f}")
    summaries = {engine: json.loads((work / f"monte_carlo_{engine}" / "monte_carlo.json").read_text(encoding="utf-8"))
                 for engine in engines}
    wall = {engine: statistics.median(t) for engine, t in times.items()}
    ratios = {}
    how = "take" if runs == TARGET_MC_RUNS else f"would take (projected from {runs})"
    for engine in engines:
        summary = summaries[engine]
        p = summary["percentiles"]["T_hs_max_error_fraction_of_peak"]
        projected_s = wall[engine] * TARGET_MC_RUNS / runs
        ratios[engine] = ratio = projected_s / TARGET_MC_S
        shown = ", ".join(f"{t:.1f}" for t in times[engine])
        executor = summary.get("executor", "process pool")
        console.print(f"Monte Carlo --engine {summary.get('engine', engine)} ({executor}): "
                      f"{runs} tip-out runs in {wall[engine]:.1f} s (median of {repeats}: {shown} s; load average "
                      f"{', '.join(loads[engine])} on {os.cpu_count()} cores) = {runs / wall[engine]:.2f} runs/s; "
                      f"T_hs max error p50 {100 * p['p50']:.2f} %, p95 {100 * p['p95']:.2f} % of peak; "
                      f"{TARGET_MC_RUNS} runs {how} {projected_s:.1f} s = {ratio:.2f} x the {TARGET_MC_S:g} s target "
                      f"({'meets' if ratio <= 1 else 'misses'} it)", markup=False, soft_wrap=True)
    if "c" in engines:
        keys = ("percentiles", "verdict_counts", "measured_verdict_counts", "verdict_totals", "error_band")
        same = all(_close(summaries["numpy"][k], summaries["c"][k]) for k in keys)
        console.print(f"Monte Carlo numpy / C: {wall['numpy'] / wall['c']:.2f} ({wall['numpy']:.1f} s against "
                      f"{wall['c']:.1f} s); the same percentiles, verdict counts and error band: {same}",
                      markup=False, soft_wrap=True)
    return min(ratios.values())


def profile_run(gains_path: Path, columns: dict[str, np.ndarray], n: int, top: int = 15) -> str:
    """cProfile of ``HybridStateObserver.run`` over the first ``n`` samples, sorted by own time."""
    head = {name: values[:n] for name, values in columns.items()}
    observer = HybridStateObserver.from_gain_file(gains_path)
    profiler = cProfile.Profile()
    profiler.runcall(observer.run, head)
    text = io.StringIO()
    pstats.Stats(profiler, stream=text).sort_stats("tottime").print_stats(top)
    return text.getvalue()


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--duration-s", type=float, default=TARGET_SAMPLES / 1000,
                        help="log length in seconds of 1 kHz samples (default 600: 600 000 samples)")
    parser.add_argument("--scenario", default="tip-in-out", help="scenario to simulate (default tip-in-out)")
    parser.add_argument("--repeats", type=int, default=3, help="timed runs per stage (median; default 3)")
    parser.add_argument("--workdir", type=Path, default=None, help="keep the log, gains and estimates here")
    parser.add_argument("--log", type=Path, default=None, help="use this measurement CSV instead of simulating")
    parser.add_argument("--gains", type=Path, default=None, help="use this gain file instead of synthesising")
    parser.add_argument("--seed", type=int, default=0, help="sensor-noise seed of the simulated log")
    parser.add_argument("--profile-samples", type=int, default=0,
                        help="also profile run() over this many samples (cProfile; 0: off)")
    parser.add_argument("--monte-carlo", type=int, default=TARGET_MC_RUNS, metavar="N",
                        help=f"also time a Monte Carlo of N tip-out runs (default {TARGET_MC_RUNS}; 0: skip)")
    parser.add_argument("--mc-repeats", type=int, default=1,
                        help="timed Monte Carlo runs per engine (median; default 1)")
    parser.add_argument("--strict", action="store_true",
                        help="exit 1 if the replay, the C engine's read + run + write (in the faster format) or the "
                             "Monte Carlo (with the faster engine) misses its target")
    args = parser.parse_args(argv)
    console = Console(highlight=False)

    with tempfile.TemporaryDirectory(prefix="bench_observer.") as scratch:
        work = args.workdir or Path(scratch)
        work.mkdir(parents=True, exist_ok=True)
        gains_path = args.gains or work / "gains.yaml"
        if args.gains is None:
            make_gains(gains_path)
        log_path = args.log or work / "measurements.csv"
        if args.log is None:
            make_log(log_path, args.scenario, round(args.duration_s * 1000), args.seed, console)

        gains = read_gain_document(gains_path)
        parquet = parquet_available()
        read_s, log = median_time(lambda: read_measurement_log(log_path, gains.sample_time_s), args.repeats)
        read_np_s, log_np = median_time(without_pyarrow(lambda: read_measurement_log(log_path, gains.sample_time_s)),
                                        args.repeats)
        n = log.n_samples
        if not all(np.array_equal(log.columns[k].view(np.int64), log_np.columns[k].view(np.int64))
                   for k in log.columns):
            raise SystemExit("the pyarrow and np.loadtxt readers disagree")
        gapped = {name: values.copy() for name, values in log.columns.items()}
        gapped["p_FW_Pa"][n // 2] = np.nan  # one missing sample: the observer holds it

        def writes(estimates: dict[str, np.ndarray], tag: str) -> tuple[float, float]:
            csv_s, _ = median_time(lambda: write_estimates_csv(work / f"estimates_{tag}.csv", estimates), args.repeats)
            pq_s = median_time(lambda: write_estimates_parquet(work / f"estimates_{tag}.parquet", estimates),
                               args.repeats)[0] if parquet else math.nan
            return csv_s, pq_s

        # numpy, the reference
        build_np_s, _ = median_time(lambda: HybridStateObserver(gains), args.repeats)
        run_s, estimates = median_time(lambda: HybridStateObserver(gains).run(log.columns), args.repeats)
        held_s, held_estimates = median_time(lambda: HybridStateObserver(gains).run(gapped), args.repeats)
        if int(np.count_nonzero(held_estimates["held"])) != 1:
            raise SystemExit("the missing sample was not flagged as held")
        estimates.update(unknown_truth(n))
        write_s, write_pq_s = writes(estimates, "numpy")

        # the C engine: cold build into an empty cache, then from the cache
        with tempfile.TemporaryDirectory(prefix="bench_observer_cache.") as empty:
            t0 = time.perf_counter()
            CObserverEngine(gains, directory=Path(empty))
            cold_s = time.perf_counter() - t0
        CObserverEngine(gains)  # the user cache, as replay uses it
        build_c_s, engine = median_time(lambda: CObserverEngine(gains), args.repeats)
        c_run_s, c_estimates = median_time(lambda: engine.run(log.columns), args.repeats)
        c_held_s, c_held = median_time(lambda: engine.run(gapped), args.repeats)
        c_estimates.update(unknown_truth(n))
        c_write_s, c_write_pq_s = writes(c_estimates, "c")
        repr_write_s, _ = median_time(without_pyarrow(lambda: write_estimates_csv(work / "estimates_repr.csv",
                                                                                  c_estimates)), args.repeats)
        same, diffs = engine_differences(estimates, c_estimates)
        same_held, diffs_held = engine_differences(held_estimates, c_held)

        start_s, _ = median_time(lambda: run_checked([sys.executable, "-m", "hybridcert", "--help"]), args.repeats)
        out = work / "replay"
        replay_s, stdout = median_time(lambda: run_checked(replay_command(gains_path, log_path, out)),
                                       args.repeats)
        c_replay_s, c_stdout = median_time(lambda: run_checked(replay_command(gains_path, log_path, work / "replay_c",
                                                                              "c")), args.repeats)

        stays = mode_timeline(estimates["t_s"], estimates["mode_hat"])
        finite = all(np.all(np.isfinite(estimates[k])) for k in ("T_hs_hat_N_m", "theta_b_hat_rad"))
        console.print(f"log {log_path}: {n} samples, {log.t_s[-1] - log.t_s[0]:.3f} s; estimate: {len(stays)} mode "
                      f"stays, estimates finite: {finite}", markup=False, soft_wrap=True)
        for what, ok, d in (("", same, diffs), (" (1 missing sample)", same_held, diffs_held)):
            shown = ", ".join(f"{name} {value:.2e}" for name, value in d.items())
            console.print(f"C engine vs numpy{what}: modes identical: {ok}; max abs difference: {shown}",
                          markup=False, soft_wrap=True)
        for name, text in (("numpy", stdout), ("c", c_stdout)):
            summary = [line for line in text.splitlines() if line.startswith("wall time")]
            if summary:
                console.print(f"replay --engine {name}, its own report: {summary[-1]}", markup=False, soft_wrap=True)

        def cell(seconds: float, digits: str = ".3f") -> str:
            return "-" if math.isnan(seconds) else format(seconds, digits)

        def ratio_cell(a: float, b: float) -> str:
            return "-" if math.isnan(a) or math.isnan(b) or b <= 0 else f"{a / b:.1f}"

        table = Table(title=f"observer benchmark, numpy vs C engine, median of {args.repeats} ({n} samples)")
        for column in (escape("stage"), escape("numpy [s]"), escape("C [s]"), "numpy / C", escape("C [µs/sample]")):
            table.add_column(column, justify="left" if column == "stage" else "right")
        io_np, io_c = read_s + run_s + write_s, read_s + c_run_s + c_write_s
        io_np_pq, io_c_pq = read_s + run_s + write_pq_s, read_s + c_run_s + c_write_pq_s
        reader = "pyarrow" if parquet else "np.loadtxt"
        for stage, a, b in ((f"read_measurement_log ({reader}; shared)", read_s, read_s),
                            ("  for reference: the reader without pyarrow (np.loadtxt)", read_np_s, read_np_s),
                            ("observer build (C: from the cache)", build_np_s, build_c_s),
                            ("run", run_s, c_run_s), ("run, 1 missing sample", held_s, c_held_s),
                            ("write_estimates_csv", write_s, c_write_s),
                            ("  for reference: the CSV writer without pyarrow (repr)", math.nan, repr_write_s),
                            ("write_estimates_parquet", write_pq_s, c_write_pq_s),
                            ("read + run + write, CSV", io_np, io_c),
                            ("read + run + write, Parquet", io_np_pq, io_c_pq),
                            ("interpreter + imports (hybridcert --help)", start_s, start_s),
                            ("hybridcert replay --engine (subprocess, all of it; CSV)", replay_s, c_replay_s)):
            table.add_row(stage, cell(a), cell(b), ratio_cell(a, b), cell(1e6 * b / n, ".2f"))
        console.print(table)
        csv_s = read_s + c_write_s
        console.print(f"C engine: cold build (generate + compile + load) {cold_s:.2f} s, cached {build_c_s:.3f} s; "
                      f"read + run + write {io_c:.3f} s with CSV, of which the CSV read and write are {csv_s:.3f} s "
                      f"({100 * csv_s / io_c:.0f} %) and the C run {c_run_s:.3f} s", markup=False, soft_wrap=True)

        def projected(seconds: float, fixed: float = 0.0) -> float:
            return seconds if n == TARGET_SAMPLES else fixed + (seconds - fixed) * TARGET_SAMPLES / n

        how = "take" if n == TARGET_SAMPLES else f"would take (projected from {n})"
        projected_s = projected(replay_s, start_s)  # the interpreter start is paid once; the rest grows
        ratio = projected_s / TARGET_S
        verdict = "meets" if ratio <= 1 else "misses"
        console.print(f"replay: {n / replay_s:,.0f} samples/s; {TARGET_SAMPLES} samples {how} {projected_s:.2f} s = "
                      f"{ratio:.2f} x the {TARGET_S:g} s target ({verdict} it)", markup=False, soft_wrap=True)
        c_ratios = []
        for fmt, total in (("CSV", io_c), ("Parquet", io_c_pq)):
            if math.isnan(total):
                console.print(f"C engine read + run + write, {fmt}: not measured (pyarrow is not installed)",
                              markup=False, soft_wrap=True)
                continue
            c_ratio = projected(total) / TARGET_C_IO_S
            c_ratios.append(c_ratio)
            console.print(f"C engine read + run + write, {fmt} estimates: {TARGET_SAMPLES} samples {how} "
                          f"{projected(total):.3f} s = {c_ratio:.2f} x the {TARGET_C_IO_S:g} s target "
                          f"({'meets' if c_ratio <= 1 else 'misses'} it); the run alone {projected(c_run_s):.3f} s",
                          markup=False, soft_wrap=True)
        if args.profile_samples > 0:
            sys.stdout.write(profile_run(gains_path, log.columns, args.profile_samples))
        mc_ratio = bench_monte_carlo(gains_path, args.monte_carlo, max(1, args.mc_repeats), work, console) \
            if args.monte_carlo > 0 else 0.0
    return 1 if args.strict and (ratio > 1 or mc_ratio > 1 or min(c_ratios, default=0.0) > 1) else 0


if __name__ == "__main__":
    raise SystemExit(main())
