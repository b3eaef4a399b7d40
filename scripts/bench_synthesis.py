"""Synthesis and check times, and the LMI detection gains against control.place / control.lqe baselines.

For each mode's deviation generator (continuous and discrete), the baselines get poles (place) or a noise
intensity (lqe) that gives the same decay rate as ours; every gain is then certified the same way — the analysis
LMI for P under the same cond(P) bound, the same envelope, noise and threshold rule — and the table shows the
certified rate, the overshoot constant M = ||C P^-1/2|| ||P^1/2||, sigma and the shortest Delta each can certify.

The start-up figures (``--startup``, also printed first by default) time the commands as a user runs them, each
a median of ``--repeats`` fresh processes beside the load average: ``hybridcert check GAINS`` (its table and
``--json``) on the plain path and through the Typer program (which parses the command line, and converts every
parameter through pydantic), the floor of any check (the interpreter, numpy and PyYAML, reading the file), and
``hybridcert synthesize`` on the default car beside the floor of its imports (cvxpy, python-control, CasADi,
pydantic). The subprocesses keep their byte code in a temporary folder (``PYTHONPYCACHEPREFIX``), as an installed
package has it, also when ``PYTHONDONTWRITEBYTECODE`` is set here.

    .venv/bin/python scripts/bench_synthesis.py [--repeats 5] [--startup]
"""

from __future__ import annotations

import argparse
import copy
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import control
import numpy as np

from hybridcert.certificates import bounds
from hybridcert.certificates.check import check_gain_file
from hybridcert.models.automaton import Mode
from hybridcert.models.parameters import load_params
from hybridcert.observer.gainfile import read_gain_document
from hybridcert.synthesis import design as dz
from hybridcert.synthesis.errors import SynthesisError
from hybridcert.synthesis.gainfile import synthesize, write_gain_file
from hybridcert.synthesis.spec import load_spec

CHECK_COMMAND_TARGET_S = 0.4
"""Target wall time of ``hybridcert check GAINS`` as a command (interpreter start-up and imports included)."""
SYNTHESIZE_COMMAND_TARGET_S = 1.0
"""Target wall time of ``hybridcert synthesize`` on the default car as a command."""


def _median_time(fn, repeats: int) -> tuple[float, list[float]]:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), times


def _load() -> str:
    return "load average {:.2f} {:.2f} {:.2f}".format(*os.getloadavg())


def _subprocess_env(cache: Path) -> dict[str, str]:
    """The environment of a timed command: byte code cached in ``cache`` (an installed package has it)."""
    env = dict(os.environ)
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    env["PYTHONPYCACHEPREFIX"] = str(cache)
    return env


def _command_times(argv: list[str], repeats: int, env: dict[str, str], ok_codes: tuple[int, ...] = (0,)
                   ) -> tuple[list[float], list[float]]:
    """Wall and CPU (user + system) times of ``repeats`` runs of ``argv`` (after one untimed run that writes the
    byte code)."""
    import resource

    subprocess.run(argv, capture_output=True, env=env)
    walls, cpus = [], []
    for _ in range(repeats):
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        done = subprocess.run(argv, capture_output=True, env=env)
        walls.append(time.perf_counter() - t0)
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpus.append(after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime)
        if done.returncode not in ok_codes:
            raise RuntimeError(f"{' '.join(argv)} exited {done.returncode}: {done.stderr.decode()[-400:]}")
    return walls, cpus


def _row(label: str, times: tuple[list[float], list[float]], target: float | None = None) -> str:
    walls, cpus = times
    aim = f"; target < {target:g} s" if target is not None else ""
    return (f"  {label:62s} {statistics.median(walls):6.3f} s wall, {statistics.median(cpus):6.3f} s CPU  "
            f"(medians of {len(walls)}; wall {min(walls):.2f}-{max(walls):.2f}{aim})")


TYPER_PATH = "import sys; from hybridcert.cli import app; sys.argv[0] = 'hybridcert'; app()"
"""The Typer program run as such (``python -c TYPER_PATH check ...``): the command line parsed by Typer."""


def startup_figures(repeats: int) -> None:
    """The start-up figures of the module docstring, printed."""
    py = sys.executable
    exe = str(Path(py).with_name("hybridcert"))
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        env = _subprocess_env(root / "pycache")
        gains = root / "gains.yaml"
        subprocess.run([exe, "synthesize", "-o", str(gains)], capture_output=True, check=True, env=env)
        where = repr(str(gains))
        floor_read = f"import numpy, yaml; yaml.load(open({where}).read(), Loader=yaml.CSafeLoader)"
        schema_read = f"from hybridcert.observer.gainfile import read_gain_document; read_gain_document({where})"
        print(f"Start-up (commands as run by a user; {_load()} before)")
        rows = [
            ("hybridcert check GAINS", [exe, "check", str(gains)], CHECK_COMMAND_TARGET_S),
            ("hybridcert check GAINS --json", [exe, "check", str(gains), "--json"], CHECK_COMMAND_TARGET_S),
            ("  the same through Typer (the old path): check GAINS", [py, "-c", TYPER_PATH, "check", str(gains)],
             None),
            ("  the same through Typer: check GAINS --json", [py, "-c", TYPER_PATH, "check", str(gains), "--json"],
             None),
            ("floor: python -c pass", [py, "-c", "pass"], None),
            ("floor: import numpy, yaml; load the file (CSafeLoader)", [py, "-c", floor_read], None),
            ("floor: ... and read it through the schema (read_gain_document)", [py, "-c", schema_read], None),
        ]
        for label, argv, target in rows:
            print(_row(label, _command_times(argv, repeats, env), target))
        no_cache = {**env, "PYTHONDONTWRITEBYTECODE": "1"}
        no_cache.pop("PYTHONPYCACHEPREFIX")
        print(_row("check GAINS --json, every module compiled (PYTHONDONTWRITEBYTECODE=1)",
                   _command_times([exe, "check", str(gains), "--json"], repeats, no_cache), None))
        out = root / "again.yaml"
        syn = _command_times([exe, "synthesize", "-o", str(out)], max(3, repeats // 2), env)
        print(_row("hybridcert synthesize -o FILE (default car)", syn, SYNTHESIZE_COMMAND_TARGET_S))
        floor_imports = ("import numpy, cvxpy, control, casadi, pydantic, hybridcert.synthesis.gainfile, "
                         "hybridcert.models.parameters")
        print(_row("floor: its imports (cvxpy, python-control, CasADi, pydantic, ...)",
                   _command_times([py, "-c", floor_imports], max(3, repeats // 2), env), None))
        print(f"  ({_load()} after)")
    print()


def _place_gain(A, C, time_kind, rate, Ts):
    n = A.shape[0]
    factors = np.linspace(1.0, 1.6, n)
    poles = -rate * factors if time_kind == "continuous" else np.exp(-rate * factors * Ts)
    return np.asarray(control.place(A.T, C.T, poles)).T


def _lqe_gain(A, C, time_kind, rate):
    """Kalman gain with process noise q I and unit measurement noise, q chosen so the decay rate matches."""
    n = A.shape[0]

    def gain(log_q):
        q = 10.0**log_q
        fn = control.lqe if time_kind == "continuous" else control.dlqe
        L, _, E = fn(A, np.eye(n), C, q * np.eye(n), np.eye(C.shape[0]))
        return np.asarray(L), np.asarray(E)

    def achieved(log_q):
        _, E = gain(log_q)
        if time_kind == "continuous":
            return -float(np.max(E.real))
        return float(np.max(np.abs(E)))

    lo, hi = -6.0, 16.0
    best = achieved(hi)
    reachable = best >= rate if time_kind == "continuous" else best <= rate
    if not reachable:  # the Kalman poles stop at the transmission zeros: take 99 % of the fastest reachable
        rate = 0.99 * best if time_kind == "continuous" else best ** 0.99
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        a = achieved(mid)
        faster = a >= rate if time_kind == "continuous" else a <= rate
        lo, hi = (lo, mid) if faster else (mid, hi)
    return gain(hi)[0]


def baseline_table(params, spec) -> list[dict]:
    modes, scaling, _ = dz.scaled_modes(params, spec)
    rows = []
    for time_kind in dz.TIMES:
        for mode in (Mode.POSITIVE_CONTACT, Mode.TRAVERSE):
            ours = dz.certify_detection_gain(params, spec, modes, scaling, time_kind, mode, None)
            A, _, _, C = modes[mode].restricted(time_kind)
            rate_per_s = ours.rate if time_kind == "continuous" else -math.log(ours.rate) / spec.sample_time_s
            target = ours.rate
            candidates = {"LMI (ours)": None,
                          "control.place": _place_gain(A, C, time_kind, rate_per_s, spec.sample_time_s),
                          "control.lqe" if time_kind == "continuous" else "control.dlqe":
                              _lqe_gain(A, C, time_kind, target)}
            common = spec.model_copy(update={"threshold": ours.sigma})  # every gain judged at our sigma too
            for name, L in candidates.items():
                t0 = time.perf_counter()
                try:
                    d = ours if L is None else dz.certify_detection_gain(params, spec, modes, scaling, time_kind,
                                                                         mode, L)
                    at_ours = dz.certify_detection_gain(params, common, modes, scaling, time_kind, mode, d.L)
                except SynthesisError as err:
                    rows.append({"time": time_kind, "mode": mode.label, "gain": name, "error": str(err)})
                    continue
                Acl = d.A - d.L @ d.C
                spectral = (-float(np.max(np.linalg.eigvals(Acl).real)) if time_kind == "continuous"
                            else -math.log(float(np.max(np.abs(np.linalg.eigvals(Acl))))) / spec.sample_time_s)
                certified = d.rate if time_kind == "continuous" else -math.log(d.rate) / spec.sample_time_s
                rows.append({
                    "time": time_kind, "mode": mode.label, "gain": name, "spectral_rate": spectral,
                    "certified_rate": certified, "M": bounds.overshoot_constant(d.C, d.P),
                    "gain_norm": float(np.linalg.norm(d.L, 2)), "sigma": d.sigma,
                    "shortest_delay_ms": d.shortest_delay_s * 1e3, "holds_at_spec": d.lhs <= d.sigma,
                    "shortest_delay_at_our_sigma_ms": at_ours.shortest_delay_s * 1e3,
                    "certify_s": time.perf_counter() - t0 if L is not None else d.lmi.solve_time_s,
                })
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--startup", action="store_true", help="Print the start-up figures only.")
    args = parser.parse_args()
    startup_figures(args.repeats)
    if args.startup:
        return
    params, spec = load_params(), load_spec()

    synthesize(params, spec)  # warm-up: cvxpy's first canonicalisation, lazy imports
    t_syn, all_syn = _median_time(lambda: synthesize(params, spec), args.repeats)
    result = synthesize(params, spec)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "gains.yaml"
        write_gain_file(path, result.document)
        t_check, _ = _median_time(lambda: check_gain_file(read_gain_document(path)), args.repeats)
        t_check_only, _ = _median_time(lambda: check_gain_file(copy.deepcopy(result.document)), args.repeats)
        cli = []
        for _ in range(max(args.repeats, 1)):
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-m", "hybridcert", "check", str(path)], capture_output=True, check=True)
            cli.append(time.perf_counter() - t0)
    n_records = len(result.document["certificates"])
    print("Synthesis and check (default EV powertrain, default spec; medians)")
    print(f"  synthesize, all modes, L and G, continuous + discrete, {n_records} records: {t_syn:.3f} s "
          f"(runs: {', '.join(f'{t:.3f}' for t in all_syn)}; target < 2 s)")
    print(f"  check in process (read YAML + recheck): {t_check:.3f} s; recheck alone {t_check_only:.3f} s "
          f"(target < 0.5 s)")
    print(f"  `hybridcert check GAINS` as a subprocess, including interpreter start-up and imports: "
          f"{statistics.median(cli):.3f} s (median of {len(cli)}; target < {CHECK_COMMAND_TARGET_S:g} s)")
    print()
    rows = baseline_table(params, spec)
    header = (f"{'time':10s} {'mode':17s} {'gain':14s} {'spectral':>9s} {'certified':>9s} {'M':>8s} {'||L||':>10s} "
              f"{'own sigma':>9s} {'Delta_min':>10s} {'at spec':>7s} {'Delta_min @ our sigma':>22s}")
    print("Detection gains at comparable decay rates (rates in 1/s; Delta_min in ms; same cond(P) <= "
          f"{spec.lmi.detection_cond_max:g}, envelope, noise and threshold rule)")
    print(header)
    for r in rows:
        if "error" in r:
            print(f"{r['time']:10s} {r['mode']:17s} {r['gain']:14s} not certifiable: {r['error']}")
            continue
        print(f"{r['time']:10s} {r['mode']:17s} {r['gain']:14s} {r['spectral_rate']:9.1f} {r['certified_rate']:9.1f} "
              f"{r['M']:8.2f} {r['gain_norm']:10.4g} {r['sigma']:9.4g} {r['shortest_delay_ms']:10.3g} "
              f"{'yes' if r['holds_at_spec'] else 'no':>7s} {r['shortest_delay_at_our_sigma_ms']:22.3g}")
    by = {}
    for r in rows:
        if "error" not in r:
            by.setdefault((r["time"], r["mode"]), {})[r["gain"]] = r["shortest_delay_at_our_sigma_ms"]
    print()
    print("Shortest Delta each gain certifies at the same sigma (ours), relative to ours (inf: its noise floor alone")
    print("exceeds that sigma, so no Delta can be certified):")
    for (t, m), d in by.items():
        ours = d.pop("LMI (ours)")
        others = ", ".join(f"{k} {v / ours:.2f}x" if ours > 0 and math.isfinite(v) else f"{k} {v:.3g} ms"
                           for k, v in d.items())
        print(f"  {t:10s} {m:17s}: ours {ours:.3g} ms; {others}")


if __name__ == "__main__":
    main()
