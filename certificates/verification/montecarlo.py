"""Monte Carlo verification: parameter perturbations and sensor noise, run through a ``concurrent.futures.Executor``.

Each run draws every parameter of the draw's intervals uniformly within its interval and a sensor-noise seed, both
from one :class:`numpy.random.SeedSequence` (so run k is the same whatever the executor or the number of workers),
verifies the gain file on that plant, and returns a small picklable summary. The intervals are the gain file's
parameter box (``parameter_box.box``; a parameter given as a fraction is drawn as ``p (1 + f u)``, as before the
box) by default, or +-``fraction`` of the twelve :data:`PERTURBED` parameters when a fraction is given or the file
has no box. ``outside = F`` places a share F of the runs beyond the intervals: in run k when ``floor((k + 1) F) >
floor(k F)`` (evenly spread, and run k's draw does not depend on the number of runs), one parameter, chosen at random,
is set to ``center +- OUTSIDE_FACTOR x half-width`` (the side at random; the other side when the first is not a
valid parameter). Every run says whether its plant was inside the gain file's box (``inside_box``) and which
parameters were outside (``outside_parameters``; ``drawn_outside``: the one placed outside on purpose).

The certificates are for the gain file's parameters only: on a perturbed plant every certified record is
``assumption not met`` (plant parameters differ, named with the relative change). What the measurement alone
said is kept per run (``measured_verdicts``) and counted (``measured_verdict_counts``) beside the verdicts; which
assumptions were not met is kept per run and record (``assumptions_not_met``: record id -> assumption names).

The default executor is a process pool; a Dask cluster is used when an address is given
(``Client(address).get_executor()``): :func:`hybridcert.executors.default_executor`, which the replay of a fleet
of logs uses too. ``engine="c"`` (or ``auto`` with a compiler) runs every run's observer through the C engine
(:mod:`hybridcert.observer.c_engine`): it is compiled once, here, before any run is submitted, and each worker
loads it from the on-disk cache (a forked worker finds it loaded already).
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable
from concurrent.futures import Executor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hybridcert.base import HybridcertInputError
from hybridcert.certificates.parameter_box import BoxInterval, box_excursions, stored_box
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
"""The physical parameters a run perturbs by +-``fraction`` (the sensors, ratio and geometry stay nominal); the
parameter box of the default spec is +-10 % on these."""

DEFAULT_FRACTION = 0.10
"""The fraction drawn when no fraction is given and the gain file has no parameter box."""

OUTSIDE_FACTOR = 1.5
"""A run drawn outside sets one parameter this many half-widths from its interval's center."""


@dataclass(frozen=True)
class RunSpec:
    """One run: its index, the parameter overrides and the noise seed (all picklable)."""

    index: int
    overrides: dict[str, dict[str, float]]
    noise_seed: int
    outside_parameter: str | None = None


@dataclass(frozen=True)
class MonteCarloResult:
    runs: tuple[dict[str, Any], ...]
    percentiles: dict[str, dict[str, float | None]]
    verdict_counts: dict[str, dict[str, int]]
    worst: dict[str, Any]
    seed: int
    fraction: float | None  # the fraction drawn (the box's common or largest relative half-width: effective_fraction)
    scenario: str
    wrong_side_after_settled_traverse: int
    failed_runs: tuple[dict[str, Any], ...] = field(default_factory=tuple)
    measured_verdict_counts: dict[str, dict[str, int]] = field(default_factory=dict)
    totals: dict[str, int] = field(default_factory=dict)
    error_band: dict[str, Any] = field(default_factory=dict)
    draw: dict[str, Any] = field(default_factory=dict)
    box: dict[str, Any] = field(default_factory=dict)
    engine: str = "numpy"  # what ran the observer in every run: numpy or c
    engine_note: str | None = None  # engine "auto" without a C engine: why numpy ran

    def to_dict(self) -> dict[str, Any]:
        return {
            "seed": self.seed, "fraction": self.fraction, "scenario": self.scenario, "runs": len(self.runs),
            "engine": self.engine, **({"engine_note": self.engine_note} if self.engine_note is not None else {}),
            "perturbed_parameters": list(self.draw.get("intervals", {})) or [f"{g}.{k}" for g, k in PERTURBED],
            "draw": self.draw, "parameter_box": self.box,
            "percentiles": self.percentiles, "verdict_counts": self.verdict_counts,
            "measured_verdict_counts": self.measured_verdict_counts, "verdict_totals": self.totals,
            "worst_run": self.worst,
            "wrong_side_samples_after_settled_traverse_total": self.wrong_side_after_settled_traverse,
            "failed_runs": list(self.failed_runs),
            "error_band": self.error_band,
            "per_run": list(self.runs),
        }


def fraction_intervals(base: PowertrainParams, fraction: float) -> tuple[BoxInterval, ...]:
    """+-``fraction`` of ``base``'s value on each of the :data:`PERTURBED` parameters."""
    if not (0 <= fraction < 1):
        raise ValueError(f"perturbation fraction must be in [0, 1) (got {fraction})")
    nominal = base.to_dict()
    return tuple(BoxInterval(f"{g}.{k}", float(nominal[g][k]), float(nominal[g][k]) * (1 - fraction),
                             float(nominal[g][k]) * (1 + fraction), fraction) for g, k in PERTURBED)


def draw_intervals(gain_doc: GainDocument, base: PowertrainParams, fraction: float | None = None
                   ) -> tuple[tuple[BoxInterval, ...], str]:
    """The intervals a Monte Carlo draws in, and where they come from.

    ``fraction`` given: +-fraction on :data:`PERTURBED` around ``base`` (the override); else the gain file's
    parameter box (a parameter the spec gave as a fraction keeps it, so that it is drawn as ``p (1 + f u)``); else
    +-:data:`DEFAULT_FRACTION` on :data:`PERTURBED`.
    """
    if fraction is not None:
        return fraction_intervals(base, fraction), f"+-{fraction:g} of the {len(PERTURBED)} perturbed parameters"
    box = stored_box(gain_doc)
    if box is None:
        return (fraction_intervals(base, DEFAULT_FRACTION),
                f"+-{DEFAULT_FRACTION:g} of the {len(PERTURBED)} perturbed parameters (the gain file has no box)")
    given = gain_doc.parameter_box.uncertainty if gain_doc.parameter_box is not None else {}
    out = []
    for b in box:
        f = (given.get(b.group) or {}).get(b.key)
        exact = isinstance(f, int | float) and not isinstance(f, bool) and \
            (b.nominal * (1 - f), b.nominal * (1 + f)) == (b.lower, b.upper)
        out.append(BoxInterval(b.name, b.nominal, b.lower, b.upper, float(f) if exact else None))
    return tuple(out), f"the gain file's parameter box ({len(out)} parameters)"


def draw_runs(base: PowertrainParams, n: int, fraction: float | None, seed: int, *,
              intervals: tuple[BoxInterval, ...] | None = None, outside: float = 0.0) -> list[RunSpec]:
    """The runs' perturbations and noise seeds, from ``SeedSequence(seed).spawn(n)``.

    Parameters
    ----------
    base : PowertrainParams
        The plant the overrides apply to.
    n : int
        Runs.
    fraction : float or None
        +-fraction on :data:`PERTURBED` (used when ``intervals`` is None).
    seed : int
        The Monte Carlo's seed.
    intervals : tuple of BoxInterval, optional
        The intervals to draw in (:func:`draw_intervals`).
    outside : float
        The share of runs with one parameter beyond its interval (module docstring), in [0, 1].
    """
    if intervals is None:
        intervals = fraction_intervals(base, DEFAULT_FRACTION if fraction is None else fraction)
    if not (0 <= outside <= 1):
        raise ValueError(f"the share of runs outside must be in [0, 1] (got {outside})")
    drawn = [b for b in intervals if b.upper > b.lower]
    if outside > 0 and not drawn:
        raise HybridcertInputError("--outside: no parameter interval of positive width to draw beyond")
    runs = []
    for k, child in enumerate(np.random.SeedSequence(seed).spawn(n)):
        rng = np.random.default_rng(child)
        overrides: dict[str, dict[str, float]] = {}
        for b in drawn:
            u = rng.uniform(-1.0, 1.0)
            value = b.nominal * (1.0 + b.fraction * u) if b.fraction is not None else b.center + b.half_width * u
            overrides.setdefault(b.group, {})[b.key] = float(value)
        noise_seed = int(rng.integers(0, 2**31 - 1))
        name = None
        if math.floor((k + 1) * outside) > math.floor(k * outside):
            out_rng = np.random.default_rng(child.spawn(1)[0])
            b = drawn[int(out_rng.integers(len(drawn)))]
            side = 1.0 if out_rng.uniform() < 0.5 else -1.0
            for sign in (side, -side):
                value = b.center + sign * OUTSIDE_FACTOR * b.half_width
                trial = {**overrides, b.group: {**overrides.get(b.group, {}), b.key: float(value)}}
                try:
                    base.with_overrides(trial, source=f"run {k}")
                except ValueError:
                    continue
                overrides, name = trial, b.name
                break
            else:
                raise HybridcertInputError(f"--outside: {b.name} cannot be placed {OUTSIDE_FACTOR:g} half-widths "
                                           f"beyond [{b.lower:.6g}, {b.upper:.6g}] on either side (not a valid "
                                           "parameter)")
        runs.append(RunSpec(k, overrides, noise_seed, name))
    return runs


def _box_flags(gain_doc: GainDocument, params: dict[str, Any]) -> dict[str, Any]:
    """Whether a plant is inside the gain file's box, and which parameters are not."""
    excursions = box_excursions(stored_box(gain_doc) or (), gain_doc.parameters.to_dict(), params)
    worst = max((e["excursion"] for e in excursions), default=0.0)
    return {"inside_box": all(e["inside"] for e in excursions),
            "outside_parameters": [e["name"] for e in excursions if not e["inside"]],
            "box_excursion": worst if math.isfinite(worst) else None}


def run_one(gain_doc: GainDocument, base_dict: dict[str, Any], scenario_name: str,
            scenario_settings: dict[str, float], run: RunSpec, noise: bool, engine: str = "numpy") -> dict[str, Any]:
    """Verify one perturbed plant (the observer run by ``engine``, ``numpy`` or ``c``); returns a JSON-able summary
    (executed in a worker)."""
    from hybridcert.certificates.verification.verify import verify
    from hybridcert.models.parameters import PowertrainParams
    from hybridcert.models.scenarios import get_scenario

    params = PowertrainParams.model_validate(base_dict).with_overrides(run.overrides, source=f"run {run.index}")
    scenario = get_scenario(scenario_name, **scenario_settings)
    flags = {**_box_flags(gain_doc, params.to_dict()), "drawn_outside": run.outside_parameter}
    try:
        result = verify(gain_doc, params, scenario, noise=noise, seed=run.noise_seed, engine=engine)
    except Exception as err:  # a run that cannot be completed is reported, not hidden
        return {"index": run.index, "noise_seed": run.noise_seed, "overrides": run.overrides, **flags,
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
    robust = next((c for c in result.certificates if c.id == "error_band/robust"), None)
    robust_summary = None if robust is None else {
        "verdict": robust.verdict, "fraction_inside": robust.details["coverage"]["band_fraction_inside"],
        "certified_N_m": robust.details["bounds"]["T_hs_error_N_m"]["certified"],
        "measured_max_N_m": robust.details["bounds"]["T_hs_error_N_m"]["measured_max"]}
    wrong_side = sum(int(t.get("wrong_side_samples") or 0) for t in result.transitions
                     if t.get("source") == "traverse")  # contact entered after a traverse: the side matters
    return {
        "index": run.index, "noise_seed": run.noise_seed, "overrides": run.overrides, **flags,
        "engine": result.engine, "passed": result.passed,
        "verdicts": {c.id: c.verdict for c in result.certificates},
        "measured_verdicts": {c.id: c.details.get("measured_verdict", c.verdict) for c in result.certificates},
        "assumptions_not_met": {c.id: [a.name for a in c.failed_assumptions] for c in result.certificates
                                if c.verdict == "assumption not met"},
        "plant_parameter_differences": [d["name"] for d in result.preconditions.get("plant_parameter_differences", [])],
        "metrics": {k: m.get(k) for k in ("T_hs_max_error_fraction_of_peak", "T_hs_rms_error_N_m",
                                          "theta_b_max_error_rad", "convergence_time_s")},
        "detection_delays_s": m.get("detection_delays_s"),
        "motor_inertia": m.get("motor_inertia"),
        "mode_sequence_true": m.get("mode_sequence_true"),
        "mode_sequence_estimated": m.get("mode_sequence_estimated"),
        "mode_sequence_exact": m.get("mode_sequence_true") == m.get("mode_sequence_estimated"),
        "wrong_side_samples": wrong_side,
        "error_band": band_summary,
        "robust_error_band": robust_summary,
        **samples,
    }


def _percentiles(values: list[float]) -> dict[str, float | None]:
    finite = np.array([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    if finite.size == 0:
        return {"p5": None, "p50": None, "p95": None, "max": None, "n": 0}
    return {"p5": float(np.percentile(finite, 5)), "p50": float(np.percentile(finite, 50)),
            "p95": float(np.percentile(finite, 95)), "max": float(np.max(finite)), "n": int(finite.size)}


def box_summary(ok: list[dict[str, Any]]) -> dict[str, Any]:
    """Inside against outside the gain file's box over the completed runs: counts, which parameters were outside,
    the T_hs error percentiles and the verdict totals of each group."""
    if not ok or not all("inside_box" in r for r in ok):
        return {}
    groups = {"inside": [r for r in ok if r["inside_box"]], "outside": [r for r in ok if not r["inside_box"]]}
    outside_names = Counter(n for r in groups["outside"] for n in r.get("outside_parameters") or [])
    out: dict[str, Any] = {"runs_inside": len(groups["inside"]), "runs_outside": len(groups["outside"]),
                           "outside_parameters": dict(sorted(outside_names.items(), key=lambda kv: (-kv[1], kv[0]))),
                           "drawn_outside": sum(1 for r in ok if r.get("drawn_outside"))}
    for label, rs in groups.items():
        totals: Counter = Counter()
        unmet: Counter = Counter()
        for r in rs:
            for cid, verdict in r["verdicts"].items():
                if not cid.startswith("distinguishability/"):
                    totals[verdict] += 1
            for name in {a for names in (r.get("assumptions_not_met") or {}).values() for a in names}:
                unmet[name] += 1
        out[label] = {"T_hs_max_error_fraction_of_peak": _percentiles(
            [r["metrics"]["T_hs_max_error_fraction_of_peak"] for r in rs]), "verdict_totals": dict(totals),
            "assumptions_not_met_runs": dict(sorted(unmet.items()))}
    return out


def summarise(runs: list[dict[str, Any]], seed: int, fraction: float | None, scenario: str, *,
              draw: dict[str, Any] | None = None) -> MonteCarloResult:
    ok = [r for r in runs if "error" not in r]
    failed = tuple(r for r in runs if "error" in r)
    keys = ("T_hs_max_error_fraction_of_peak", "T_hs_rms_error_N_m", "theta_b_max_error_rad", "convergence_time_s")
    percentiles = {k: _percentiles([r["metrics"][k] for r in ok]) for k in keys}
    delays = [d for r in ok for d in (r["detection_delays_s"] or [])]
    percentiles["detection_delay_s"] = _percentiles(delays)
    percentiles["never_identified_transitions"] = {"count": sum(1 for d in delays if d is None)}
    percentiles["mode_sequence_exact_fraction"] = {
        "value": (sum(1 for r in ok if r["mode_sequence_exact"]) / len(ok)) if ok else None}
    inertia = [r["motor_inertia"] for r in ok if r.get("motor_inertia")]
    if inertia:  # |J^ / J - 1| after the first traverse that moved the estimate, and at the end of the run
        for key in ("after_first_update", "final"):
            percentiles[f"J_m_estimate_error_{key}"] = _percentiles(
                [abs(v) for v in (i[f"{key}_error_fraction"] for i in inertia) if v is not None])
        percentiles["J_m_nominal_error"] = _percentiles([abs(i["nominal_error_fraction"]) for i in inertia])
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
        totals=dict(totals), error_band=band, draw=dict(draw or {}), box=box_summary(ok),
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
    with_robust = [r for r in with_band if r.get("robust_error_band") is not None]
    robust = None
    if with_robust:
        rb = [r["robust_error_band"] for r in with_robust]
        r_cert = max(float(b["certified_N_m"]) for b in rb)
        r_meas = max((b["measured_max_N_m"] or 0.0) for b in rb)
        robust = {"runs": len(rb), "verdicts": dict(Counter(b["verdict"] for b in rb)),
                  "runs_inside_box": sum(1 for r in with_robust if r.get("inside_box")),
                  "runs_all_inside": sum(1 for b in rb if b["fraction_inside"] == 1.0),
                  "bounds": {"T_hs_error_N_m": {"certified": r_cert, "measured_max": r_meas,
                                                "ratio": r_cert / r_meas if r_meas else None}}}
    return {
        "runs": len(with_band), "verdicts": dict(verdicts), "robust": robust,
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
                seed: int = 0, fraction: float | None = None, noise: bool = True,
                scenario_settings: dict[str, float] | None = None, executor: Executor | None = None,
                progress: Callable[[int, int], None] | None = None, outside: float = 0.0,
                engine: str = "numpy") -> MonteCarloResult:
    """Run ``n`` perturbed verifications through ``executor`` (a process pool when None).

    The gain file is read through the schema once, here; each worker gets the typed document. The draws are in
    the gain file's parameter box unless ``fraction`` is given (:func:`draw_intervals`); ``outside`` is the share
    of runs with one parameter beyond its interval. ``engine`` (``numpy``, ``c`` or ``auto``) runs the observer;
    the C engine is built here, once, before any run is submitted (``c`` without a compiler raises
    :class:`~hybridcert.observer.c_engine.CEngineError` before any work).
    """
    from dataclasses import replace

    from hybridcert.observer.c_engine import choose_engine

    gain_doc = as_gain_document(gain_doc)
    built, engine_note = choose_engine(gain_doc, engine)  # into the on-disk cache: the workers load it from there
    engine_used = "numpy" if built is None else "c"
    intervals, source = draw_intervals(gain_doc, base, fraction)
    runs = draw_runs(base, n, fraction, seed, intervals=intervals, outside=outside)
    draw = {"source": source, "intervals": {b.name: [b.lower, b.upper] for b in intervals if b.upper > b.lower},
            "outside_share": outside, "outside_factor": OUTSIDE_FACTOR,
            "runs_drawn_outside": [r.index for r in runs if r.outside_parameter is not None]}
    settings = dict(scenario_settings or {})
    own = executor is None
    pool = executor or default_executor()
    base_dict = base.to_dict()
    try:
        futures = [pool.submit(run_one, gain_doc, base_dict, scenario_name, settings, r, noise, engine_used)
                   for r in runs]
        results = []
        from concurrent.futures import as_completed

        for done, fut in enumerate(as_completed(futures), start=1):
            results.append(fut.result())
            if progress is not None:
                progress(done, n)
    finally:
        if own:
            pool.shutdown()
    summary = summarise(results, seed, effective_fraction(intervals) if fraction is None else fraction,
                        scenario_name, draw=draw)
    return replace(summary, engine=engine_used, engine_note=engine_note)


def effective_fraction(intervals: tuple[BoxInterval, ...]) -> float:
    """The ``fraction`` a summary reports for draws in intervals: their common fraction when every one was given
    as the same fraction (the default box: 0.10), else the largest ``max(p - lower, upper - p) / p``."""
    drawn = [b for b in intervals if b.upper > b.lower]
    given = {b.fraction for b in drawn}
    if drawn and len(given) == 1 and None not in given:
        return float(given.pop())
    return max((max(b.nominal - b.lower, b.upper - b.nominal) / abs(b.nominal) for b in drawn if b.nominal),
               default=0.0)
