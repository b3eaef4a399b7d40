"""Benchmark: the generated C observer step (``hybridcert codegen``) against the numpy observer.

The gain file is synthesised from the default parameters and spec; the log is the ``tip-out`` and ``sine``
scenarios measured with sensor noise (seed 0), concatenated (11 002 samples). Printed per sample:

- the C step (``gcc -std=c99 -O2``, double and float), timed inside the harness over ``--c-repeats`` passes of the
  log (:func:`observer.codegen.harness_source`; the state is re-initialised each pass);
- the numpy observer's :meth:`~observer.runtime.HybridStateObserver.step` and batch
  :meth:`~observer.runtime.HybridStateObserver.run` (median of ``--repeats``).

The target is <= 0.5 us per C step in double.

Usage::

    python scripts/bench_codegen.py [--repeats 3] [--c-repeats 200] [--workdir DIR]
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from hybridcert.models.parameters import load_params
from hybridcert.models.plant import build_plant
from hybridcert.models.scenarios import get_scenario
from hybridcert.models.sensors import measure
from hybridcert.models.simulate import simulate
from hybridcert.observer.codegen import SOURCE_FILE, harness_source, write_c_observer
from hybridcert.observer.packed import PackedObserver, pack
from hybridcert.observer.runtime import HybridStateObserver, ObserverOptions
from hybridcert.synthesis.gainfile import synthesize
from hybridcert.synthesis.spec import load_spec

COLUMNS = ("t_s", "T_m_ref_N_m", "T_m_N_m", "omega_m_rad_s", "omega_w_rad_s", "p_FW_Pa")
TARGET_US = 0.5


def _log() -> dict[str, np.ndarray]:
    params = load_params()
    plant = build_plant(params)
    parts = [measure(simulate(plant, get_scenario(s)), params.sensors, seed=0, noise=True).columns
             for s in ("tip-out", "sine")]
    return {c: np.concatenate([np.asarray(p[c], dtype=float) for p in parts]) for c in COLUMNS}


def _c_time_ns(packed: PackedObserver, workdir: Path, real: str, data: np.ndarray, repeats: int) -> float:
    out = workdir / real
    write_c_observer(packed, out, real=real)
    (out / "harness.c").write_text(harness_source(), encoding="utf-8")
    exe = out / "harness"
    subprocess.run(["gcc", "-std=c99", "-Wall", "-Wextra", "-Werror", "-O2", "-o", str(exe), str(out / SOURCE_FILE),
                    str(out / "harness.c"), "-lm"], check=True)
    res = subprocess.run([str(exe), "-1", str(repeats)], input=data.tobytes(), capture_output=True, check=True)
    return float(res.stderr.decode().strip().splitlines()[-1])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--c-repeats", type=int, default=200)
    parser.add_argument("--workdir", type=Path, default=None)
    args = parser.parse_args()
    if shutil.which("gcc") is None:
        print("gcc not found", file=sys.stderr)
        return 1
    gains = pack(synthesize(load_params(), load_spec()).gains, ObserverOptions())  # numpy and C run this value
    log = _log()
    data = np.ascontiguousarray(np.column_stack([log[c] for c in COLUMNS[1:]]), dtype=np.float64)
    n = data.shape[0]
    rows = data.tolist()

    def numpy_step() -> float:
        obs = HybridStateObserver(gains)
        step = obs.step
        t0 = time.perf_counter()
        for row in rows:
            step(*row)
        return time.perf_counter() - t0

    def numpy_run() -> float:
        obs = HybridStateObserver(gains)
        t0 = time.perf_counter()
        obs.run(log)
        return time.perf_counter() - t0

    step_us = 1e6 * statistics.median(numpy_step() for _ in range(args.repeats)) / n
    run_us = 1e6 * statistics.median(numpy_run() for _ in range(args.repeats)) / n
    with tempfile.TemporaryDirectory() as tmp:
        workdir = args.workdir or Path(tmp)
        c_double = 1e-3 * _c_time_ns(gains, workdir, "double", data, args.c_repeats)
        c_float = 1e-3 * _c_time_ns(gains, workdir, "float", data, args.c_repeats)
    print(f"samples per pass: {n}")
    print(f"{'C step, double (gcc -O2)':34s} {c_double:10.4f} us/sample   target <= {TARGET_US} us: "
          f"{'met' if c_double <= TARGET_US else 'NOT met'}")
    print(f"{'C step, float (gcc -O2)':34s} {c_float:10.4f} us/sample")
    print(f"{'numpy HybridStateObserver.step()':34s} {step_us:10.4f} us/sample   ({step_us / c_double:.0f}x C double)")
    print(f"{'numpy HybridStateObserver.run()':34s} {run_us:10.4f} us/sample   ({run_us / c_double:.0f}x C double)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
