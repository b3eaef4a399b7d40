"""Benchmark: ``hybridcert replay`` over a fleet of 1 kHz logs, in hours of log replayed per minute of wall time.

The fleet is simulated, not copied: the ``tip-in-out`` scenario (repeated tip-in/out about zero torque: the
backlash is crossed twice a period) is run once for ``--duration-s`` seconds, and sampled with sensor noise
``--logs`` times with different seeds (``SeedSequence``-seeded, as ``hybridcert simulate --seed``), each written as
a measurements CSV into ``logs/<k % 4>/run_<k>.csv`` (four folders, so stems repeat across folders as in a real
fleet). The gain file is synthesised from the default parameters and spec.

Timed, each as the median of ``--repeats`` runs: the whole command
``hybridcert replay GAINS --log WORK/logs -o OUT --engine E --estimates-format F`` in a subprocess (interpreter
start, imports, the C build from its cache, the process pool of ``--workers`` processes: all of it), for both
engines (``c``, the generated C step, and ``numpy``, the reference) side by side, and for Parquet and CSV
estimates. Printed: the wall time, the fleet's own time (``wall_time_s`` of fleet_summary.json: from the first
submission to the last file written), hours of log per minute of wall time, and the ratio to the target of 2 hours
of 1 kHz log per minute on this machine (>= 1 meets it). Every run must report every log ``ok`` with the same
sample count.

Usage::

    python scripts/bench_fleet.py [--logs 24] [--duration-s 60] [--repeats 3] [--workers N] [--workdir DIR]
                                  [--gains FILE] [--formats parquet,csv] [--engines c,numpy]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

from rich.console import Console
from rich.markup import escape
from rich.table import Table

TARGET_HOURS_PER_MINUTE = 2.0
"""Target: at least this many hours of 1 kHz log replayed per minute of wall time (C engine, this machine)."""


def make_gains(path: Path) -> None:
    """Synthesize the default design and write its gain file to ``path``."""
    from hybridcert.models.parameters import load_params
    from hybridcert.synthesis.gainfile import synthesize, write_gain_file
    from hybridcert.synthesis.spec import load_spec

    result = synthesize(load_params(), load_spec())
    if result.failures:
        raise SystemExit("synthesis failed: " + " | ".join(result.failures))
    write_gain_file(path, result.gains)


def make_fleet(folder: Path, scenario_name: str, n_logs: int, duration_s: float, console: Console) -> int:
    """Simulate ``scenario_name`` once and write ``n_logs`` noisy measurement CSVs of it; the samples per log."""
    from hybridcert.models.parameters import load_params
    from hybridcert.models.plant import build_plant
    from hybridcert.models.scenarios import get_scenario
    from hybridcert.models.sensors import measure
    from hybridcert.models.simulate import simulate
    from hybridcert.models.trajectory_io import write_measurements_csv

    params = load_params()
    t0 = time.perf_counter()
    result = simulate(build_plant(params), get_scenario(scenario_name, duration_s=duration_s))
    sim_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    n = 0
    for k in range(n_logs):
        measurements = measure(result, params.sensors, seed=k, noise=True)
        path = folder / f"{k % 4}" / f"run_{k // 4:03d}.csv"
        path.parent.mkdir(parents=True, exist_ok=True)
        write_measurements_csv(path, measurements)
        n = measurements.t_s.size
    console.print(f"simulated {scenario_name} for {duration_s:g} s in {sim_s:.1f} s; wrote {n_logs} logs of {n} "
                  f"samples ({n_logs * duration_s / 3600:.3f} h of log) in {time.perf_counter() - t0:.1f} s",
                  markup=False, soft_wrap=True)
    return n


def fleet_command(gains: Path, logs: Path, out: Path, engine: str, fmt: str, workers: int | None) -> list[str]:
    """The ``hybridcert replay`` command line of one fleet run, with this interpreter."""
    command = [sys.executable, "-m", "hybridcert", "replay", str(gains), "--log", str(logs), "-o", str(out),
               "--engine", engine, "--estimates-format", fmt]
    return command + (["--workers", str(workers)] if workers else [])


def run_fleet(command: Sequence[str], out: Path) -> tuple[float, dict]:
    """Run one fleet replay; its wall time and fleet_summary.json (exit if it fails or a log fails)."""
    t0 = time.perf_counter()
    done = subprocess.run(list(command), capture_output=True, text=True)
    wall_s = time.perf_counter() - t0
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(command)} failed ({done.returncode}): {done.stdout.strip()} "
                         f"{done.stderr.strip()[-2000:]}")
    return wall_s, json.loads((out / "fleet_summary.json").read_text(encoding="utf-8"))


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--logs", type=int, default=24, help="logs in the fleet (default 24)")
    parser.add_argument("--duration-s", type=float, default=60.0, help="seconds of 1 kHz log each (default 60)")
    parser.add_argument("--scenario", default="tip-in-out", help="scenario to simulate (default tip-in-out)")
    parser.add_argument("--repeats", type=int, default=3, help="timed runs per engine and format (median; default 3)")
    parser.add_argument("--workers", type=int, default=None, help="replay --workers (default: all cores)")
    parser.add_argument("--formats", default="parquet,csv", help="estimates formats to time (default parquet,csv)")
    parser.add_argument("--engines", default="c,numpy", help="engines to time (default c,numpy)")
    parser.add_argument("--workdir", type=Path, default=None, help="keep the fleet, gains and outputs here")
    parser.add_argument("--gains", type=Path, default=None, help="use this gain file instead of synthesising")
    parser.add_argument("--strict", action="store_true", help="exit 1 if the C engine misses the target")
    args = parser.parse_args(argv)
    console = Console(highlight=False)
    if not console.is_terminal:
        console = Console(highlight=False, width=150)
    engines = [e.strip() for e in args.engines.split(",") if e.strip()]
    formats = [f.strip() for f in args.formats.split(",") if f.strip()]

    with tempfile.TemporaryDirectory(prefix="bench_fleet.") as scratch:
        work = args.workdir or Path(scratch)
        work.mkdir(parents=True, exist_ok=True)
        gains = args.gains or work / "gains.yaml"
        if args.gains is None and not gains.exists():
            make_gains(gains)
        logs = work / "logs"
        expected = {"logs": args.logs, "duration_s": args.duration_s, "scenario": args.scenario}
        stamp = work / "fleet.json"
        made = json.loads(stamp.read_text()) if stamp.exists() else {}
        if {key: made.get(key) for key in expected} != expected or not logs.is_dir():
            n_samples = make_fleet(logs, args.scenario, args.logs, args.duration_s, console)
            stamp.write_text(json.dumps({**expected, "samples": n_samples}))
        n_samples = json.loads(stamp.read_text())["samples"]

        results: dict[tuple[str, str], dict] = {}
        for fmt in formats:
            for engine in engines:
                out = work / f"out_{engine}_{fmt}"
                walls, fleets, summary = [], [], {}
                for _ in range(max(1, args.repeats)):
                    wall_s, summary = run_fleet(fleet_command(gains, logs, out, engine, fmt, args.workers), out)
                    if summary["ok"] != args.logs or any(r["samples"] != n_samples for r in summary["rows"]):
                        raise SystemExit(f"{engine}/{fmt}: not every log was replayed whole: {summary['failed']} "
                                         f"failed")
                    walls.append(wall_s)
                    fleets.append(summary["wall_time_s"])
                hours = summary["log_duration_s"] / 3600
                wall = statistics.median(walls)
                results[(engine, fmt)] = {"wall_s": wall, "fleet_s": statistics.median(fleets), "hours": hours,
                                          "per_minute": hours / (wall / 60), "executor": summary["executor"],
                                          "engine_text": summary["rows"][0]["engine"]}

        any_result = next(iter(results.values()))
        table = Table(title=f"fleet replay: {args.logs} logs x {args.duration_s:g} s at 1 kHz "
                            f"({any_result['hours']:.3f} h of log), {any_result['executor']}, "
                            f"median of {args.repeats}")
        table.add_column("estimates")
        for engine in engines:
            for column in (escape(f"{engine} wall [s]"), escape(f"{engine} fleet [s]"), f"{engine} h of log / min"):
                table.add_column(column, justify="right")
        if len(engines) == 2:
            table.add_column(f"{engines[1]} / {engines[0]} wall", justify="right")
        for fmt in formats:
            cells = [fmt]
            for engine in engines:
                r = results[(engine, fmt)]
                cells += [f"{r['wall_s']:.2f}", f"{r['fleet_s']:.2f}", f"{r['per_minute']:.2f}"]
            if len(engines) == 2:
                cells.append(f"{results[(engines[1], fmt)]['wall_s'] / results[(engines[0], fmt)]['wall_s']:.1f}")
            table.add_row(*cells)
        console.print(table)
        ratios = []
        for (engine, fmt), r in results.items():
            ratio = r["per_minute"] / TARGET_HOURS_PER_MINUTE
            if engine == "c":
                ratios.append(ratio)
            console.print(f"--engine {engine} ({r['engine_text']}), {fmt}: {r['per_minute']:.2f} h of 1 kHz log per "
                          f"minute (wall {r['wall_s']:.2f} s, of which the fleet {r['fleet_s']:.2f} s) = "
                          f"{ratio:.2f} x the {TARGET_HOURS_PER_MINUTE:g} h/min target "
                          f"({'meets' if ratio >= 1 else 'misses'} it)", markup=False, soft_wrap=True)
        console.print(f"machine: {os.cpu_count()} cores; load average {os.getloadavg()[0]:.2f} at the end",
                      markup=False, soft_wrap=True)
    return 1 if args.strict and ratios and max(ratios) < 1 else 0


if __name__ == "__main__":
    raise SystemExit(main())
