"""Mutants of the certificate code that the test suite must kill: each is run against the tests that should catch
it, and must make at least one of them fail.

Each mutant replaces one function of the package by a broken version at the start of the pytest session (this file
is also the pytest plugin that does it, selected by the ``HYBRIDCERT_MUTANT`` environment variable), so the tests
run against the mutated package in-process; tests that start a subprocess run the real package and cannot kill a
mutant. A mutant survives when its tests all pass: this script then exits 1.

    .venv/bin/python scripts/mutants.py [--only NAME ...] [--list] [--baseline]

``--baseline`` first runs every mutant's tests on the real package: they must all pass there, or a kill means
nothing.

Mutants:

``Z_without_jump``
    the dwell-time ultimate bound leaves out the plant's T_hs at contact entry (``J_P = 0``; with windows of any
    length ``J_W = 0``);
``check_skips_loaded_decay``
    ``check`` holds every ``decay/estimation_loaded`` record without recomputing it;
``dwell_verdict_always_kept``
    ``verify`` keeps the dwell-time promise whatever it measured;
``check_reads_record_gain``
    ``check`` rebuilds each record from the record's own copy of the gain instead of the gain the runtime runs;
``decay_copies_always_kept``
    ``verify`` keeps every decay promise of the two observer copies whatever their step ratios;
``band_verdict_always_kept``
    ``verify`` keeps the T_hs error band whatever samples fall outside it.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ENV = "HYBRIDCERT_MUTANT"


def _z_without_jump() -> None:
    from hybridcert.certificates import bounds

    original = bounds.dwell_time_bound

    def mutant(**kw):
        windows = kw.get("windows")  # windows of any length: the plant's T_hs at the identification into contact
        return original(**{**kw, "J_P": 0.0, "windows": None if windows is None else (*windows[:2], 0.0, windows[3])})

    bounds.dwell_time_bound = mutant


def _check_skips_loaded_decay() -> None:
    from hybridcert.certificates import check

    original = check.check_document_record

    def mutant(*args, **kw):
        result = original(*args, **kw)
        if str(result.id).startswith("decay/estimation_loaded/"):
            return dataclasses.replace(result, holds=True)
        return result

    check.check_document_record = mutant


def _dwell_verdict_always_kept() -> None:
    from hybridcert.certificates.verification import verify

    original = verify._Evaluation.dwell_time

    def mutant(self, record):
        v = original(self, record)
        return dataclasses.replace(v, verdict=verify.HOLDS) if v.verdict == verify.VIOLATED else v

    verify._Evaluation.dwell_time = mutant
    verify.JUDGES["dwell_time"] = mutant


def _check_reads_record_gain() -> None:
    from hybridcert.certificates import check

    original = check.rebuild_record

    def mutant(doc, expected, stored, models=None):
        data, assumptions = original(doc, expected, stored, models)
        if "gain" in data and "gain" in stored.data:
            data = {**data, "gain": stored.data["gain"]}
        return data, assumptions

    check.rebuild_record = mutant


def _decay_copies_always_kept() -> None:
    from hybridcert.certificates.verification import verify

    original = verify._Evaluation.twin_summary

    def mutant(ratios, contraction, Ts):
        out = original(ratios, contraction, Ts)
        if out.get("twin_judged"):
            out["twin_kept"] = True
        return out

    verify._Evaluation.twin_summary = staticmethod(mutant)


def _band_verdict_always_kept() -> None:
    from hybridcert.certificates.verification import verify

    original = verify._Evaluation.error_band

    def mutant(self):
        v = original(self)
        if v is not None and v.verdict == verify.VIOLATED:
            return dataclasses.replace(v, verdict=verify.HOLDS)
        return v

    verify._Evaluation.error_band = mutant


MUTANTS = {
    "Z_without_jump": (_z_without_jump, ["tests/unit/test_bounds_properties.py", "tests/unit/test_dwell_resets.py",
                                         "tests/integration/test_tamper.py"]),
    "check_skips_loaded_decay": (_check_skips_loaded_decay, ["tests/integration/test_tamper.py",
                                                             "tests/system/test_tyre_load.py"]),
    "dwell_verdict_always_kept": (_dwell_verdict_always_kept, ["tests/system/test_verify.py"]),
    "check_reads_record_gain": (_check_reads_record_gain, ["tests/integration/test_tamper.py"]),
    "decay_copies_always_kept": (_decay_copies_always_kept, ["tests/system/test_verify_twin.py"]),
    "band_verdict_always_kept": (_band_verdict_always_kept, ["tests/unit/test_band.py",
                                                             "tests/system/test_error_band.py"]),
}
"""name: (the patch, the test files that must kill it)."""


def pytest_configure(config) -> None:
    """pytest plugin hook: apply the mutant named by ``HYBRIDCERT_MUTANT`` before any test runs."""
    name = os.environ.get(ENV)
    if name:
        MUTANTS[name][0]()


def run(name: str | None) -> tuple[bool, float, str]:
    """Run the mutant's tests (``None``: every mutant's tests, unmutated); (failed, wall seconds, pytest's last
    line)."""
    env = {**os.environ, ENV: name or "", "PYTHONPATH": os.pathsep.join([str(ROOT), str(ROOT / "scripts")])}
    tests = MUTANTS[name][1] if name else sorted({t for _, files in MUTANTS.values() for t in files})
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-x", "-p", "mutants", "-m", "not slow",
                           "-p", "no:cacheprovider", *tests], cwd=ROOT, env=env, capture_output=True, text=True)
    lines = [ln for ln in proc.stdout.splitlines() if ln.strip()]
    failed = [ln.split()[1] for ln in lines if ln.startswith("FAILED ")]
    last = lines[-1] if lines else proc.stderr[-200:]
    return proc.returncode != 0, time.perf_counter() - t0, f"{last}{' by ' + failed[0] if failed else ''}"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--only", nargs="*", choices=sorted(MUTANTS), help="run these mutants only")
    parser.add_argument("--list", action="store_true", help="list the mutants and their tests")
    parser.add_argument("--baseline", action="store_true", help="first run the tests on the real package")
    args = parser.parse_args()
    if args.list:
        for name, (_, tests) in MUTANTS.items():
            print(f"{name}: {' '.join(tests)}")
        return 0
    if args.baseline:
        failed, wall, last = run(None)
        print(f"{'baseline (no mutant)':28s} {'FAILED' if failed else 'passed':9s} {wall:6.1f} s  {last}", flush=True)
        if failed:
            return 2
    survivors = []
    for name in args.only or MUTANTS:
        killed, wall, last = run(name)
        print(f"{name:28s} {'killed' if killed else 'SURVIVED':9s} {wall:6.1f} s  {last}", flush=True)
        if not killed:
            survivors.append(name)
    print(f"{len(survivors)} of {len(args.only or MUTANTS)} mutants survived" if survivors
          else f"all {len(args.only or MUTANTS)} mutants killed")
    return 1 if survivors else 0


if __name__ == "__main__":
    sys.exit(main())
