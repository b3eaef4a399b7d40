"""Monte Carlo verification: parameter perturbations and sensor noise, run through a ``concurrent.futures.Executor``.

Each run draws every perturbed parameter uniformly within +-``fraction`` of its nominal value and a sensor-noise
seed, both from one :class:`numpy.random.SeedSequence` (so run k is the same whatever the executor or the number
of workers), verifies the gain file on that plant, and returns a small picklable summary.

The certificates are for the gain file's parameters only: on a perturbed plant every certified record is
``assumption not met`` (plant parameters differ, named with the relative change). What the measurement alone
said is kept per run (``measured_verdicts``) and counted (``measured_verdict_counts``) beside the verdicts; which
assumptions were not met is kept per run and record (``assumptions_not_met``: record id -> assumption names).

The default executor is a process pool; a Dask cluster is used when an address is given
(``Client(address).get_executor()``): :func:`hybridcert.executors.default_executor`, which the replay of a fleet
of logs uses too.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable
from concurrent.futures import Executor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hybridcert.executors import DaskExecutor, default_executor  # noqa: F401 - re-exported: cmd_verify's names
from hybridcert.models.parameters import PowertrainParams
from hybridcert.observer.gainfile import GainDocument, as_gain_document

PERTURBED: tuple[tuple[str, str], ...] = (
    ("motor", "time_constant_s"),
    ("motor", "inertia_kg_m2"),
    ("motor", "viscous_friction_N_m_s_per_rad"),
    ("driveline", "backlash_half_gap_rad"),
    ("driveline", "half_shaft_stiffness_N_m_per_rad"),
    ("driveline", "half_shaft_damping_N_m_s_per_rad"),
    ("wheel", "inertia_kg_m2"),
    ("wheel", "viscous_friction_N_m_s_per_rad"),
    ("vehicle", "mass_kg"),
    ("tyre", "B"),
    ("tyre", "D"),
    ("brake", "pad_friction_coefficient"),
)
"""The physical parameters a run perturbs (the sensors, ratio and geometry stay nominal)."""


@dataclass(frozen=True)
class RunSpec:
    """One run: its index, the parameter overrides and the noise seed (all picklable)."""

    index: int
    overrides: dict[str, dict[str, float]]
    noise_seed: int


@dataclass(frozen=True)
class MonteCarloResult:
    runs: tuple[dict[str, Any], ...]
    percentiles: dict[str, dict[str, float | None]]
    verdict_counts: dict[str, dict[str, int]]
    worst: dict[str, Any]
    seed: int
    fraction: float
    scenario: str
    wrong_side_after_settled_traverse: int
    failed_runs: tuple[dict[str, Any], ...] = field(default_factory=tuple)
    measured_verdict_counts: dict[str, dict[str, int]] = field(default_factory=dict)
    totals: dict[str, int] = field(default_factory=dict)
    error_band: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {
            "seed": self.seed, "fraction": self.fraction, "scenario": self.scenario, "runs": len(self.runs),
            "perturbed_parameters": [f"{g}.{k}" for g, k in PERTURBED],
            "percentiles": self.percentiles, "verdict_counts": self.verdict_counts,
            "measured_verdict_counts": self.measured_verdict_counts, "verdict_totals": self.totals,
            "worst_run": self.worst,
            "wrong_side_samples_after_settled_traverse_total": self.wrong_side_after_settled_traverse,
            "failed_runs": list(self.failed_runs),
            "error_band": self.error_band,
            "per_run": list(self.runs),
        }


def draw_runs(base: PowertrainParams, n: int, fraction: float, seed: int) -> list[RunSpec]:
    """The runs' perturbations and noise seeds, from ``SeedSequence(seed).spawn(n)``."""
    if not (0 <= fraction < 1):
        raise ValueError(f"perturbation fraction must be in [0, 1) (got {fraction})")
    nominal = base.to_dict()
    runs = []
    for k, child in enumerate(np.random.SeedSequence(seed).spawn(n)):
        rng = np.random.default_rng(child)
        overrides: dict[str, dict[str, float]] = {}
        for group, key in PERTURBED:
            value = float(nominal[group][key]) * (1.0 + fraction * rng.uniform(-1.0, 1.0))
            overrides.setdefault(group, {})[key] = value
        runs.append(RunSpec(k, overrides, int(rng.integers(0, 2**31 - 1))))
    return runs


def run_one(gain_doc: GainDocument, base_dict: dict[str, Any], scenario_name: str,
            scenario_settings: dict[str, float], run: RunSpec, noise: bool) -> dict[str, Any]:
    """Verify one perturbed plant; returns a JSON-able summary (executed in a worker)."""
    from hybridcert.certificates.verification.verify import verify
    from hybridcert.models.parameters import PowertrainParams
    from hybridcert.models.scenarios import get_scenario

    params = PowertrainParams.model_validate(base_dict).with_overrides(run.overrides, source=f"run {run.index}")
    scenario = get_scenario(scenario_name, **scenario_settings)
    try:
        result = verify(gain_doc, params, scenario, noise=noise, seed=run.noise_seed)
    except Exception as err:  # a run that cannot be completed is reported, not hidden
        return {"index": run.index, "noise_seed": run.noise_seed, "overrides": run.overrides,
                "error": f"{err.__class__.__name__}: {err}"}
    m = result.metrics
    band = next((c for c in result.certificates if c.id == "error_band/discrete"), None)
    band_summary = None
    samples: dict[str, Any] = {}
    if band is not None:
        d = band.details
        band_summary = {"verdict": band.verdict, "fraction_inside": d["coverage"]["band_fraction_inside"],
                        "certified_N_m": d["bounds"]["T_hs_error_N_m"]["certified"],
                        "measured_max_N_m": d["bounds"]["T_hs_error_N_m"]["measured_max"],
                        "std3_fraction_inside": d["coverage"].get("std3_fraction_inside")}
        s = result.series
        after = np.asarray(s["t_s"]) >= result.options.startup_s
        err = np.abs(np.asarray(s["T_hs_N_m"], dtype=float) - np.asarray(s["T_hs_hat_N_m"], dtype=float))[after]
        # pooled over the runs by summarise (then dropped): |error| and 3 std per sample after the start-up
        samples = {"_abs_error": err.astype(np.float32),
                   "_std3": (3.0 * np.asarray(s["T_hs_std_N_m"], dtype=float)[after]).astype(np.float32)}
    wrong_side = sum(int(t.get("wrong_side_samples") or 0) for t in result.transitions
                     if t.get("source") == "traverse")  # contact entered after a traverse: the side matters
    return {
        "index": run.index, "noise_seed": run.noise_seed, "overrides": run.overrides,
        "passed": result.passed,
        "verdicts": {c.id: c.verdict for c in result.certificates},
        "measured_verdicts": {c.id: c.details.get("measured_verdict", c.verdict) for c in result.certificates},
        "assumptions_not_met": {c.id: [a.name for a in c.failed_assumptions] for c in result.certificates
                                if c.verdict == "assumption not met"},
        "plant_parameter_differences": [d["name"] for d in result.preconditions.get("plant_parameter_differences", [])],
        "metrics": {k: m.get(k) for k in ("T_hs_max_error_fraction_of_peak", "T_hs_rms_error_N_m",
                                          "theta_b_max_error_rad", "convergence_time_s")},
        "detection_delays_s": m.get("detection_delays_s"),
        "mode_sequence_true": m.get("mode_sequence_true"),
        "mode_sequence_estimated": m.get("mode_sequence_estimated"),
        "mode_sequence_exact": m.get("mode_sequence_true") == m.get("mode_sequence_estimated"),
        "wrong_side_samples": wrong_side,
        "error_band": band_summary,
        **samples,
    }


def _percentiles(values: list[float]) -> dict[str, float | None]:
    finite = np.array([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    if finite.size == 0:
        return {"p5": None, "p50": None, "p95": None, "max": None, "n": 0}
    return {"p5": float(np.percentile(finite, 5)), "p50": float(np.percentile(finite, 50)),
            "p95": float(np.percentile(finite, 95)), "max": float(np.max(finite)), "n": int(finite.size)}


def summarise(runs: list[dict[str, Any]], seed: int, fraction: float, scenario: str) -> MonteCarloResult:
    ok = [r for r in runs if "error" not in r]
    failed = tuple(r for r in runs if "error" in r)
    keys = ("T_hs_max_error_fraction_of_peak", "T_hs_rms_error_N_m", "theta_b_max_error_rad", "convergence_time_s")
    percentiles = {k: _percentiles([r["metrics"][k] for r in ok]) for k in keys}
    delays = [d for r in ok for d in (r["detection_delays_s"] or [])]
    percentiles["detection_delay_s"] = _percentiles(delays)
    percentiles["never_identified_transitions"] = {"count": sum(1 for d in delays if d is None)}
    percentiles["mode_sequence_exact_fraction"] = {
        "value": (sum(1 for r in ok if r["mode_sequence_exact"]) / len(ok)) if ok else None}
    counts: dict[str, Counter] = {}
    measured: dict[str, Counter] = {}
    totals: Counter = Counter()
    for r in ok:
        for cid, verdict in r["verdicts"].items():
            counts.setdefault(cid, Counter())[verdict] += 1
            if not cid.startswith("distinguishability/"):
                totals[verdict] += 1
        for cid, verdict in (r.get("measured_verdicts") or r["verdicts"]).items():
            measured.setdefault(cid, Counter())[verdict] += 1
    worst = max(ok, key=lambda r: r["metrics"]["T_hs_max_error_fraction_of_peak"] or -1.0, default={})
    band = pooled_error_band(ok)
    runs = [{k: v for k, v in r.items() if not k.startswith("_")} for r in runs]
    worst = {k: v for k, v in worst.items() if not k.startswith("_")}
    return MonteCarloResult(
        runs=tuple(sorted(runs, key=lambda r: r["index"])), percentiles=percentiles,
        verdict_counts={k: dict(v) for k, v in counts.items()}, worst=worst, seed=seed, fraction=fraction,
        scenario=scenario, wrong_side_after_settled_traverse=sum(r["wrong_side_samples"] for r in ok),
        failed_runs=failed, measured_verdict_counts={k: dict(v) for k, v in measured.items()},
        totals=dict(totals), error_band=band,
    )


STD3_INSIDE_MIN = 0.995
"""The T_hs std is calibrated when at least this share of the pooled samples is within 3 std..."""
STD3_WIDTH_MAX = 2.0
"""...and the median 3-std half-width is at most this many times the pooled 99.7th percentile of |error|."""


def pooled_error_band(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """The T_hs error band and std over the runs: samples inside the band, the certified bound against the
    largest error of any run, and the std's calibration on the pooled samples after each run's start-up."""
    with_band = [r for r in runs if r.get("error_band") is not None and "_abs_error" in r]
    if not with_band:
        return {}
    err = np.concatenate([np.asarray(r["_abs_error"], dtype=float) for r in with_band])
    std3 = np.concatenate([np.asarray(r["_std3"], dtype=float) for r in with_band])
    certified = max(float(r["error_band"]["certified_N_m"]) for r in with_band)
    measured = max((r["error_band"]["measured_max_N_m"] or 0.0) for r in with_band)
    inside = [r["error_band"]["fraction_inside"] for r in with_band]
    p997 = float(np.percentile(err, 99.7)) if err.size else None
    finite = np.isfinite(std3)
    std_inside = float(np.mean(err[finite] <= std3[finite])) if np.any(finite) else None
    median3 = float(np.median(std3[finite])) if np.any(finite) else None
    verdicts = Counter(r["error_band"]["verdict"] for r in with_band)
    return {
        "runs": len(with_band), "verdicts": dict(verdicts),
        "bounds": {"T_hs_error_N_m": {"certified": certified, "measured_max": measured,
                                      "ratio": certified / measured if measured else None}},
        "coverage": {"band_fraction_inside": float(np.mean(inside)), "runs_all_inside": sum(1 for v in inside
                                                                                             if v == 1.0),
                     "std3_fraction_inside": std_inside, "std3_median_N_m": median3,
                     "abs_error_p99_7_N_m": p997,
                     "std3_calibrated": bool(std_inside is not None and median3 is not None and p997
                                             and std_inside >= STD3_INSIDE_MIN and median3 <= STD3_WIDTH_MAX * p997),
                     "calibration": f"at least {STD3_INSIDE_MIN:.1%} of the pooled samples within 3 std, and the "
                                    f"median 3 std at most {STD3_WIDTH_MAX:g} x the pooled 99.7th percentile of "
                                    "|error| (after each run's start-up)"},
    }


def monte_carlo(gain_doc: GainDocument | dict[str, Any], base: PowertrainParams, scenario_name: str, n: int, *,
                seed: int = 0, fraction: float = 0.10, noise: bool = True,
                scenario_settings: dict[str, float] | None = None, executor: Executor | None = None,
                progress: Callable[[int, int], None] | None = None) -> MonteCarloResult:
    """Run ``n`` perturbed verifications through ``executor`` (a process pool when None).

    The gain file is read through the schema once, here; each worker gets the typed document.
    """
    gain_doc = as_gain_document(gain_doc)
    runs = draw_runs(base, n, fraction, seed)
    settings = dict(scenario_settings or {})
    own = executor is None
    pool = executor or default_executor()
    base_dict = base.to_dict()
    try:
        futures = [pool.submit(run_one, gain_doc, base_dict, scenario_name, settings, r, noise) for r in runs]
        results = []
        from concurrent.futures import as_completed

        for done, fut in enumerate(as_completed(futures), start=1):
            results.append(fut.result())
            if progress is not None:
                progress(done, n)
    finally:
        if own:
            pool.shutdown()
    return summarise(results, seed, fraction, scenario_name)
