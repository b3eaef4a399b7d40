"""The report's sections and tables as plain data (numbers already formatted), for the templates and the terminal.

:func:`report_context` gathers every section of one report: the plant and its parameters, the design spec, the
structural analysis, the certificate records beside their independent re-check, the verification of each scenario
(with its figures as data URIs), the Monte Carlo summary and the compare tables. :class:`Headline` holds the
numbers the HTML, the Markdown and the terminal summary share.

The gain file is read through its typed schema (:class:`~hybridcert.observer.gainfile.GainDocument`); a plain
mapping given to :func:`report_context` is validated into one first.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Executor, Future
from dataclasses import dataclass, fields
from datetime import UTC, datetime
from typing import TYPE_CHECKING, Any

import numpy as np

from hybridcert.certificates import bounds
from hybridcert.certificates.report.figures import (
    MODE_Q,
    ZOOM_MAX_TRANSITIONS,
    comparison_figure,
    embedded_image,
    legend_labels,
    monte_carlo_figure,
    overview_figure,
    transition_figures,
)
from hybridcert.certificates.report.formatting import (
    complex_text,
    flatten,
    fmt_ms,
    fmt_number,
    fmt_percent,
    fmt_value,
    slug,
    unit_of,
)
from hybridcert.certificates.verification.verify import ASSUMPTION_NOT_MET, HOLDS, NOT_JUDGED, VERDICTS, VIOLATED
from hybridcert.observer.gainfile import GainDocument, as_gain_document

if TYPE_CHECKING:
    from hybridcert.certificates.check import CheckResult
    from hybridcert.certificates.report.inputs import MonteCarloData, ScenarioData
    from hybridcert.observer.gainfile import Analysis, PbhReport

PLANT_GROUP_TITLES = {
    "motor": "electric motor (torque lag, inertia)",
    "driveline": "final drive, backlash, half-shafts",
    "wheel": "driven wheel",
    "vehicle": "vehicle (longitudinal)",
    "tyre": "tyre (Pacejka magic formula)",
    "brake": "hydraulic brake (Eqs. 8-9)",
    "sensors": "sensors (1 kHz, noise, quantisation)",
}
"""Titles of the parameter groups of the gain file's ``parameters``."""


# ---------------------------------------------------------------------------------------------------------------
# headline numbers (shared by the HTML, the Markdown and the terminal)


@dataclass(frozen=True)
class Headline:
    """The headline of one verification: verdict counts of the certified entries and the main errors."""

    title: str
    counts: dict[str, int]
    certified_total: int
    measured_only: dict[str, int]
    T_hs_max_error_fraction_of_peak: float | None
    T_hs_max_error_N_m: float | None
    T_hs_rms_error_N_m: float | None
    theta_b_max_error_rad: float | None
    worst_detection_delay_s: float | None
    never_identified: int
    transitions: int
    mode_sequence_exact: bool
    passed: bool

    def worst_delay_text(self) -> str:
        """The worst identification delay, ``never (n)`` when ``n`` transitions were never identified."""
        if self.transitions == 0:
            return "-"
        if self.never_identified:
            return f"never ({self.never_identified})"
        return fmt_ms(self.worst_detection_delay_s)

    def to_dict(self) -> dict[str, Any]:
        """The headline as plain data."""
        return {
            "title": self.title, "counts": dict(self.counts), "certified_total": self.certified_total,
            "measured_only": dict(self.measured_only),
            "T_hs_max_error_fraction_of_peak": self.T_hs_max_error_fraction_of_peak,
            "T_hs_max_error_N_m": self.T_hs_max_error_N_m, "T_hs_rms_error_N_m": self.T_hs_rms_error_N_m,
            "theta_b_max_error_rad": self.theta_b_max_error_rad,
            "worst_detection_delay_s": self.worst_detection_delay_s, "never_identified": self.never_identified,
            "transitions": self.transitions, "mode_sequence_exact": self.mode_sequence_exact, "passed": self.passed,
        }


def headline(data: ScenarioData) -> Headline:
    """The :class:`Headline` of one verification (distinguishability, measured only, is counted apart)."""
    entries = data.summary["certificates"]
    certified = [c for c in entries if c.get("certified", True)]
    measured = [c for c in entries if not c.get("certified", True)]
    m = data.summary["metrics"]
    delays = list(m.get("detection_delays_s") or [])
    known = [d for d in delays if d is not None]
    return Headline(
        title=data.title,
        counts={v: sum(1 for c in certified if c["verdict"] == v) for v in VERDICTS},
        certified_total=len(certified),
        measured_only={v: sum(1 for c in measured if c["verdict"] == v) for v in VERDICTS},
        T_hs_max_error_fraction_of_peak=m.get("T_hs_max_error_fraction_of_peak"),
        T_hs_max_error_N_m=m.get("T_hs_max_error_N_m"),
        T_hs_rms_error_N_m=m.get("T_hs_rms_error_N_m"),
        theta_b_max_error_rad=m.get("theta_b_max_error_rad"),
        worst_detection_delay_s=max(known) if known else None,
        never_identified=sum(1 for d in delays if d is None),
        transitions=len(delays),
        mode_sequence_exact=list(m.get("mode_sequence_true") or []) == list(m.get("mode_sequence_estimated") or []),
        passed=not any(c["verdict"] == VIOLATED for c in certified),
    )


def prose(text: Any) -> str:
    """Text from an input file as the page shows it: nothing for None, and the Python word ``None`` that some
    notes carry (a JSON null named in a sentence) as ``none``."""
    return "" if text is None else re.sub(r"\bNone\b", "none", str(text))


def fmt_share(fraction: Any) -> str:
    """A fraction as a percentage with 4 significant digits (``0.99844`` -> ``99.84 %``; ``-`` for none)."""
    if not isinstance(fraction, int | float) or isinstance(fraction, bool) or not math.isfinite(fraction):
        return "-"
    return f"{100 * fraction:.4g} %"


def fmt_ratio(ratio: Any) -> str:
    """A ratio as ``12.6×`` (``-`` for none)."""
    if not isinstance(ratio, int | float) or isinstance(ratio, bool) or not math.isfinite(ratio):
        return "-"
    return f"{ratio:.3g}×" if abs(ratio) >= 10 else f"{ratio:.2f}×"


def _calibration_text(std3_median: Any, p99_7: Any) -> str:
    """The median 3 std against the 99.7th percentile of ``|error|``: ``2.93 vs 2.95 N m (0.99×)``."""
    if not all(isinstance(v, int | float) and not isinstance(v, bool) for v in (std3_median, p99_7)):
        return "-"
    ratio = std3_median / p99_7 if p99_7 > 0 else math.inf
    return f"{fmt_number(std3_median, 3)} vs {fmt_number(p99_7, 3)} N m ({fmt_ratio(ratio)})"


def _certified(entry: Mapping[str, Any]) -> Any:
    """A band record's certified bound (``details.bounds.T_hs_error_N_m.certified``), None where it has none."""
    return (((entry.get("details") or {}).get("bounds") or {}).get("T_hs_error_N_m") or {}).get("certified")


def band_summary(summary: Mapping[str, Any]) -> dict[str, Any] | None:
    """The T_hs error band of one verification: its verdict, the certified bound against the largest measured error,
    the share of samples inside the band and within 3 std, the std's calibration and the band's terms (None: the
    verification has no ``error_band`` entry, an older file)."""
    m = summary.get("metrics") or {}
    bands = {str(c.get("id")): c for c in summary.get("certificates") or []
             if isinstance(c, Mapping) and str(c.get("id", "")).startswith("error_band/")}
    # the band the runtime output (and the figures draw): over the parameter box when the file has one
    entry = bands.get("error_band/robust") or bands.get("error_band/discrete") or next(iter(bands.values()), None)
    robust = entry is not None and entry.get("id") == "error_band/robust"
    details = (entry or {}).get("details") or {}
    bound = (details.get("bounds") or {}).get("T_hs_error_N_m") or (m.get("bounds") or {}).get("T_hs_error_N_m")
    coverage = {**(m.get("coverage") or {}), **(details.get("coverage") or {})}
    if entry is None and not bound:
        return None
    bound = bound or {}
    terms = [{"term": prose(t.get("term")), "certified": fmt_number(t.get("certified_N_m")),
              "measured": fmt_number(t.get("measured_N_m")), "ratio": fmt_ratio(t.get("ratio")),
              "how": prose(t.get("measured_how"))}
             for t in details.get("terms") or [] if isinstance(t, Mapping)]
    first_outside = details.get("first_outside_s")
    return {
        "id": (entry or {}).get("id", "error_band"), "verdict": (entry or {}).get("verdict", NOT_JUDGED),
        "certified": fmt_number(bound.get("certified")), "measured": fmt_number(bound.get("measured_max")),
        "ratio": fmt_ratio(bound.get("ratio")), "inside": fmt_share(coverage.get("band_fraction_inside")),
        "std3_inside": fmt_share(coverage.get("std3_fraction_inside")),
        "calibration": _calibration_text(coverage.get("std3_median_N_m"), coverage.get("abs_error_p99_7_N_m")),
        "first_outside": None if first_outside is None else fmt_number(first_outside, 6), "terms": terms,
        "scope": "over the parameter box" if robust else "for the gain file's parameters",
        "nominal": (fmt_number(_certified(bands["error_band/discrete"]))
                    if robust and "error_band/discrete" in bands else None),
    }


def requirement_rows(summary: Mapping[str, Any]) -> dict[str, Any]:
    """The requirements a verification was run with (``verify --require``): rows, and ``text`` such as ``2 of 3
    met`` or ``none stated``; ``met`` is None without requirements."""
    rows = []
    for r in summary.get("requirements") or []:
        if not isinstance(r, Mapping):
            continue
        measured = r.get("measured_text") or fmt_number(r.get("measured"))
        rows.append({"required": prose(r.get("required") or r.get("key")), "measured": prose(measured),
                     "met": bool(r.get("met")), "note": prose(r.get("note"))})
    n_met = sum(1 for r in rows if r["met"])
    text = f"{n_met} of {len(rows)} met" if rows else "none stated"
    return {"rows": rows, "text": text, "met": None if not rows else n_met == len(rows)}


# ---------------------------------------------------------------------------------------------------------------
# the gain file: plant, spec, structural analysis, certificates


def parameter_groups(doc: GainDocument) -> list[dict[str, Any]]:
    """The gain file's ``parameters`` as groups of ``{key, value, unit}`` rows (units from the key names)."""
    groups = []
    for group in fields(doc.parameters):
        values = getattr(doc.parameters, group.name)
        rows = [{"key": k, "value": fmt_value(v), "unit": unit_of(k)} for k, v in values.items()]
        groups.append({"name": group.name, "title": PLANT_GROUP_TITLES.get(group.name, group.name), "rows": rows})
    return groups


def spec_rows(doc: GainDocument) -> list[dict[str, str]]:
    """The gain file's ``spec`` (nested keys dotted), with the file's ``noise_radius`` and sample time."""
    rows = []
    for key, value in flatten(doc.spec.to_dict()):
        unit = unit_of(key.rsplit(".", 1)[-1])
        if key.startswith("kalman.process_noise.") and unit not in ("", "-"):
            unit = f"({unit})^2/s"  # a white-noise intensity
        elif key == "kalman.loaded.T_load_process_noise":
            unit = "(N m)^2/s"
        rows.append({"key": key, "value": fmt_value(value), "unit": unit})
    rows.append({"key": "noise_radius (gain file)", "value": fmt_value(doc.noise_radius), "unit": "scaled"})
    rows.append({"key": "sample_time_s (gain file)", "value": fmt_value(doc.sample_time_s),
                 "unit": unit_of("sample_time_s")})
    return rows


def _unobservable_rows(pbh: PbhReport) -> list[dict[str, Any]]:
    """The unobservable eigenvalues of one PBH report: value (with multiplicity), stability, the states it is on."""
    unobservable = []
    for e in pbh.unobservable:
        m, k = e.unobservable_multiplicity, e.pbh_nullity
        if m != k:
            mult = f" (×{m}, {k} eigenvector{'s' if k != 1 else ''})"
        else:
            mult = f" (×{m})" if m > 1 else ""
        on = ", ".join(f"{name} {float(w):.3g}" for name, w in e.states.items())
        unobservable.append({"eigenvalue": complex_text(e.eigenvalue) + mult, "stable": e.stable, "states": on})
    return unobservable


def _indistinguishable_pairs(analysis: Analysis) -> list[dict[str, Any]]:
    """The indistinguishable mode pairs; a pair found in several coordinate sets is one entry naming them all."""
    pairs: list[dict[str, Any]] = []
    for coords, entries in analysis.indistinguishable_pairs.items():
        for p in entries:
            modes = " and ".join(p.modes)
            same = next((q for q in pairs if q["modes"] == modes and q["tie_break"] == p.tie_break), None)
            if same is not None:  # the same pair in another coordinate set: one entry
                same["coordinates"] += f" and {coords}"
                continue
            pairs.append({"coordinates": coords, "modes": modes,
                          "relative_difference": fmt_number(p.relative_difference), "same_F": p.same_F,
                          "tie_break": p.tie_break})
    return pairs


def structure_section(doc: GainDocument) -> dict[str, Any]:
    """The gain file's structural ``analysis``: per coordinate set and mode, the PBH summary; the pairs."""
    coordinates = []
    for coords, per_mode in doc.analysis.coordinates.items():
        rows = []
        for label, entry in per_mode.items():
            pbh = entry.pbh
            observer_states = doc.modes[label].observable_states if coords == "observer" and label in doc.modes else ()
            rows.append({
                "mode": label, "q": MODE_Q.get(label, ""),
                "rank": f"{pbh.observability_rank}/{pbh.n_x}",
                "observable": pbh.observable, "detectable": pbh.detectable,
                "unobservable": _unobservable_rows(pbh),
                "states": ", ".join(pbh.state_names),
                "generator_states": ", ".join(observer_states) if observer_states else None,
            })
        coordinates.append({"name": coords, "rows": rows})
    return {"present": True, "scaled": doc.analysis.scaled, "coordinates": coordinates,
            "pairs": _indistinguishable_pairs(doc.analysis)}


def _assumption_text(assumptions: Mapping[str, Any]) -> str:
    """A record's assumptions on one line: ``key = value`` or ``group: key value, ...``, separated by ``;``."""
    parts = []
    for key, value in assumptions.items():
        if isinstance(value, Mapping):
            parts.append(f"{key}: " + ", ".join(f"{k} {fmt_value(v)}" for k, v in flatten(value)))
        else:
            parts.append(f"{key} = {fmt_value(value)}")
    return "; ".join(parts)


def _sigma_rows(doc: GainDocument) -> list[dict[str, str]]:
    """Per mode and time base, the detection threshold sigma with its noise floor, rate and shortest delay."""
    sigmas = []
    for label, mode in doc.modes.items():
        for time, rate_name in (("discrete", "contraction r"), ("continuous", "rate β [1/s]")):
            det = mode.detection(time)
            rate = det.contraction if time == "discrete" else det.rate_per_s
            sigmas.append({"mode": label, "q": MODE_Q[label], "time": time, "sigma": fmt_number(det.sigma),
                           "noise_floor": fmt_number(det.noise_floor), "rate": f"{rate_name} = {fmt_number(rate)}",
                           "shortest_delay": fmt_ms(det.shortest_certified_delay_s)})
    return sigmas


def _in_stay_decay(time: str, data: Mapping[str, Any]) -> float | None:
    """The slowest in-stay decay of a dwell-time record's steady gains in its common P (None: data unreadable).

    Discrete: the largest per-sample contraction ``||P_o^1/2 (A_o - G C_o) P_o^-1/2||`` over every block's steady
    and loaded gain, ``P_o = W^T P W``; continuous: the smallest rate beta [1/s] P certifies for them.
    """
    try:
        P = np.asarray(data["P"], dtype=float)
        values = []
        for b in data["blocks"]:
            W = np.asarray(b["W"], dtype=float)
            A, C, Po = np.asarray(b["A"], dtype=float), np.asarray(b["C"], dtype=float), W.T @ P @ W
            for key in ("gain", "loaded_gain"):
                if b.get(key) is not None:
                    G = np.asarray(b[key], dtype=float)
                    values.append(bounds.certified_contraction_discrete(A, C, G, Po) if time == "discrete"
                                  else bounds.certified_rate_continuous(A, C, G, Po))
    except (KeyError, TypeError, ValueError):
        return None
    if not values:
        return None
    return float(max(values) if time == "discrete" else min(values))


def _dwell_rows(doc: GainDocument) -> list[dict[str, str]]:
    """Per dwell-time record: the per-cycle contraction rho against e^(-lambda_req D), and the in-stay decay in P."""
    rows = []
    for record in doc.certificates:
        if record.kind != "dwell_time":
            continue
        stay = _in_stay_decay(record.time, record.data)
        if stay is None:
            in_stay, rate = "-", "-"
        elif record.time == "discrete":
            rate_value = -math.log(stay) / doc.sample_time_s if stay > 0 else math.inf
            in_stay, rate = f"r = {stay:.6g} per sample", f"{rate_value:.7g}"
        else:
            in_stay, rate = f"β = {stay:.7g} 1/s", f"{stay:.7g}"
        rows.append({"id": record.id, "time": record.time, "rho": f"{record.lhs:.6g}",
                     "relation": "≤" if record.lhs <= record.rhs else ">", "rho_required": f"{record.rhs:.6g}",
                     "dwell": fmt_ms(doc.spec.min_dwell_s), "in_stay": in_stay, "rate": rate,
                     "after_entry": ", once the entry schedule has run"
                     if record.time in doc.estimation and doc.estimation[record.time].entry_samples else ""})
    return rows


def certificate_section(doc: GainDocument, checks: Sequence[CheckResult]) -> dict[str, Any]:
    """The records with their stored ``lhs, rhs, margin, holds`` beside the independent re-check's."""
    by_id = {c.id: c for c in checks}
    rows = []
    for record in doc.certificates:
        check = by_id.get(record.id)
        rows.append({
            "id": record.id, "kind": record.kind, "time": record.time, "mode": record.mode or "all",
            "statement": record.statement,
            "lhs": fmt_number(record.lhs, 6), "rhs": fmt_number(record.rhs, 6),
            "margin": fmt_number(record.margin, 4), "holds": record.holds,
            "assumptions": _assumption_text(record.assumptions),
            "check_holds": None if check is None else check.holds,
            "check_margin": None if check is None else fmt_number(check.margin, 4),
            "check_note": "" if check is None else prose(check.note),
        })
    ids = {r["id"] for r in rows}
    extra = [{"id": c.id, "kind": c.kind, "time": c.time, "mode": c.mode or "all", "lhs": fmt_number(c.lhs, 4),
              "rhs": fmt_number(c.rhs, 4), "margin": fmt_number(c.margin, 4), "holds": c.holds, "note": c.note}
             for c in checks if c.id not in ids]
    n_hold = sum(1 for r in rows if r["holds"])
    n_check = sum(1 for c in checks if c.holds)
    disagree = [r["id"] for r in rows if r["check_holds"] is not None and r["check_holds"] != r["holds"]]
    return {"rows": rows, "extra": extra, "sigmas": _sigma_rows(doc), "dwell": _dwell_rows(doc),
            "n_records": len(rows), "n_hold": n_hold,
            "n_checks": len(checks), "n_check_hold": n_check, "disagree": disagree}


# ---------------------------------------------------------------------------------------------------------------
# verifications and Monte Carlo


def _assumption_rows(entry: Mapping[str, Any]) -> list[dict[str, Any]]:
    rows = []
    for a in entry.get("assumptions") or []:
        rows.append({"name": a.get("name"), "holds": bool(a.get("holds")), "measured": fmt_value(a.get("measured")),
                     "bound": fmt_value(a.get("bound")), "how": prose(a.get("how"))})
    return rows


def _verdict_rows(summary: Mapping[str, Any]) -> list[dict[str, Any]]:
    """Per certificate of a verification: its verdict, measured value against bound, and its assumptions."""
    verdicts = []
    for c in summary["certificates"]:
        assumptions = _assumption_rows(c)
        verdicts.append({
            "id": c["id"], "verdict": c["verdict"], "certified": bool(c.get("certified", True)),
            "measured": fmt_number(c.get("measured")), "bound": fmt_number(c.get("bound")),
            "assumptions": assumptions, "n_met": sum(1 for a in assumptions if a["holds"]),
            "failed": [a for a in assumptions if not a["holds"]], "note": prose(c.get("note")),
        })
    return verdicts


def _transition_rows(summary: Mapping[str, Any]) -> list[dict[str, Any]]:
    """Per true transition of a verification: when, from and to which mode, when identified, its flags."""
    transitions = []
    for j, tr in enumerate(summary["transitions"], start=1):
        transitions.append({
            "n": j, "time_s": fmt_number(tr.get("time_s"), 6), "source": tr.get("source"), "target": tr.get("target"),
            "identified_at_s": fmt_number(tr.get("identified_at_s"), 6),
            "delay": fmt_ms(tr.get("identification_delay_s")),
            "flags": ", ".join(k.replace("_", " ") for k in ("early", "carried_over") if tr.get(k))
            + (f"wrong side {tr['wrong_side_samples']} samples" if tr.get("wrong_side_samples") else ""),
            "convergence": fmt_ms(tr.get("T_hs_convergence_time_s")),
            "decay_rate": fmt_number(tr.get("estimation_error_decay_rate_per_s")),
        })
    return transitions


def _metric_rows(m: Mapping[str, Any], mode_sequence_exact: bool) -> list[tuple[str, str]]:
    """The metrics of a verification as ``(what, value text)`` rows."""
    return [
        ("T_hs max error", f"{fmt_number(m.get('T_hs_max_error_N_m'))} N m = "
                           f"{fmt_percent(m.get('T_hs_max_error_fraction_of_peak'))} of peak "
                           f"{fmt_number(m.get('T_hs_peak_N_m'))} N m "
                           f"(at {fmt_number(m.get('T_hs_max_error_time_s'), 6)} s)"),
        ("T_hs rms error", f"{fmt_number(m.get('T_hs_rms_error_N_m'))} N m"),
        ("θ_b max error", f"{fmt_number(m.get('theta_b_max_error_rad'))} rad"),
        ("T_hs convergence (to " + fmt_number(m.get("convergence_threshold_N_m")) + " N m)",
         ("not within every stay" if m.get("convergence_time_s") is None else fmt_ms(m.get("convergence_time_s")))
         + " (per transition: " + (", ".join(fmt_ms(c) for c in m.get("convergence_times_s") or []) or "-") + ")"),
        ("identification delays", ", ".join(fmt_ms(d) for d in m.get("detection_delays_s") or []) or "no transitions"),
        ("mode sequence (true)", " → ".join(m.get("mode_sequence_true") or [])),
        ("mode sequence (identified)", " → ".join(m.get("mode_sequence_estimated") or [])
         + ("  (exact)" if mode_sequence_exact else "  (differs)")),
        ("estimation error max (scaled, after start-up)", fmt_number(m.get("estimation_error_max_scaled"))),
        ("noise max (scaled)", fmt_number(m.get("noise_norm_max_scaled"))),
        ("load rate max", f"{fmt_number(m.get('load_rate_max_N_m_per_s'))} N m/s"),
        ("shortest dwell", fmt_ms(m.get("min_dwell_s"))),
    ]


def scenario_figures(data: ScenarioData, backlash_half_gap_rad: float | None) -> dict[str, Any]:
    """The figures of one verification as the page embeds them: ``overview`` and ``zooms`` (a job of its own, so
    that several can be drawn at once: :func:`report_context`'s ``executor``)."""
    return {"overview": _figure(overview_figure(data, backlash_half_gap_rad), data.title),
            "zooms": [_figure(f, f"{data.title}, around the true transitions") for f in transition_figures(data)]}


def scenario_section(data: ScenarioData, index: int, backlash_half_gap_rad: float | None,
                     figures: bool | Mapping[str, Any] = True) -> dict[str, Any]:
    """Everything the report shows of one verification; ``figures``: draw them (True), leave them out (False), or
    those :func:`scenario_figures` drew."""
    summary = data.summary
    m = summary["metrics"]
    head = headline(data)
    verdicts = _verdict_rows(summary)
    unmet = [v for v in verdicts if v["certified"] and v["verdict"] == ASSUMPTION_NOT_MET]
    unmet_assumptions = list(dict.fromkeys(f"{a['name']} (measured {a['measured']}, bound {a['bound']})"
                                           for v in unmet for a in v["failed"]))
    excluded = m.get("excluded_windows") or {}
    gain_file = summary.get("gain_file") or {}
    settings = (summary.get("scenario") or {}).get("settings") or {}
    section: dict[str, Any] = {
        "anchor": f"run-{index}-{slug(data.title)}", "title": data.title, "source": data.source,
        "headline": head, "settings": [{"key": k, "value": fmt_value(v), "unit": unit_of(k)}
                                       for k, v in settings.items()],
        "parameters_match": gain_file.get("plant_parameters_equal_gain_file"),
        "sigma": {k: fmt_number(v) for k, v in summary["observer"].get("sigma", {}).items()},
        "verdicts": verdicts, "transitions": _transition_rows(summary),
        "metrics": _metric_rows(m, head.mode_sequence_exact),
        "violated": [v for v in verdicts if v["certified"] and v["verdict"] == VIOLATED],
        "unmet_ids": [v["id"] for v in unmet], "unmet_assumptions": unmet_assumptions,
        "not_judged_ids": [v["id"] for v in verdicts if v["certified"] and v["verdict"] == NOT_JUDGED],
        "excluded_note": prose(excluded.get("note")),
        "not_verified": [{"id": n.get("id", "-"), "reason": prose(n.get("reason"))}
                         for n in summary.get("not_verified") or [] if isinstance(n, Mapping)],
        "overview": None, "zooms": [], "zoom_omitted": max(0, len(summary["transitions"]) - ZOOM_MAX_TRANSITIONS),
        "band": band_summary(summary), "requirements": requirement_rows(summary),
        "has_band": "T_hs_band_N_m" in data.series, "has_inputs": data.inputs is not None,
        "inputs_note": data.inputs_note or ("the measured inputs are not drawn: this verification came without "
                                            "them (hybridcert report simulates them again)"),
    }
    if figures:
        drawn = figures if isinstance(figures, Mapping) else scenario_figures(data, backlash_half_gap_rad)
        section["overview"], section["zooms"] = drawn["overview"], list(drawn["zooms"])
    return section


def _figure(fig: Any, title: str) -> dict[str, Any]:
    """A figure as the page embeds it (:func:`~.figures.embedded_image`), its alt text naming what it draws."""
    image = embedded_image(fig)
    labels = legend_labels(fig)
    image["alt"] = f"{title}: " + ("; ".join(labels) if labels else "figure")
    return image


def monte_carlo_figures(mc: MonteCarloData, backlash_half_gap_rad: float | None) -> dict[str, Any]:
    """The figures of a Monte Carlo folder: ``histograms``, and ``worst`` (:func:`scenario_figures` of the worst
    run, None without one)."""
    return {"histograms": _figure(monte_carlo_figure(mc), "Monte Carlo"),
            "worst": None if mc.worst is None else scenario_figures(mc.worst, backlash_half_gap_rad)}


def monte_carlo_section(mc: MonteCarloData | None, backlash_half_gap_rad: float | None,
                        figures: Mapping[str, Any] | None = None) -> dict[str, Any] | None:
    """Percentiles, verdict counts, histograms and the worst run of a Monte Carlo folder (None: not run);
    ``figures`` as :func:`monte_carlo_figures` drew them (default: drawn here)."""
    if mc is None:
        return None
    figures = figures if figures is not None else monte_carlo_figures(mc, backlash_half_gap_rad)
    s = mc.summary
    p = s["percentiles"]
    percentiles = []
    for key, row in p.items():
        if isinstance(row, Mapping) and "p50" in row:
            percentiles.append({"metric": key, "unit": unit_of(key),
                                **{c: fmt_number(row.get(c)) for c in ("p5", "p50", "p95", "max", "n")}})
    measured = s.get("measured_verdict_counts") or {}
    counts = [{"id": cid, **{v: int(c.get(v, 0)) for v in VERDICTS},
               "measured": {v: int((measured.get(cid) or c).get(v, 0)) for v in VERDICTS}}
              for cid, c in sorted(s["verdict_counts"].items())]
    exact = (p.get("mode_sequence_exact_fraction") or {}).get("value")
    worst = s.get("worst_run") or {}
    worst_metrics = worst.get("metrics") or {}
    fraction = s.get("fraction")
    nominal = isinstance(fraction, int | float) and fraction == 0
    return {
        "source": mc.source, "runs": s.get("runs", len(s["per_run"])), "scenario": s.get("scenario") or "-",
        "fraction": fmt_percent(fraction), "nominal": nominal, "seed": fmt_number(s.get("seed")),
        "drawn_from": prose((s.get("draw") or {}).get("source")) if isinstance(s.get("draw"), Mapping) else "",
        "perturbed": s.get("perturbed_parameters") or [], "percentiles": percentiles, "counts": counts,
        "headline_percentiles": _headline_percentiles(p),
        "exact": fmt_percent(exact), "never": fmt_number((p.get("never_identified_transitions") or {}).get("count")),
        "wrong_side": fmt_number(s.get("wrong_side_samples_after_settled_traverse_total")),
        "failed": [{"index": fmt_number(f.get("index")), "error": prose(f.get("error"))}
                   for f in s.get("failed_runs") or [] if isinstance(f, Mapping)],
        "wall_time_s": fmt_number(s.get("wall_time_s"), 3),
        "executor": prose(s.get("executor")), "figure": figures["histograms"],
        "band": _pooled_band(s.get("error_band")),
        "worst_index": fmt_number(worst.get("index")),
        "worst_error": fmt_percent(worst_metrics.get("T_hs_max_error_fraction_of_peak")),
        "worst": None if mc.worst is None else scenario_section(mc.worst, 0, backlash_half_gap_rad,
                                                                 figures["worst"] or True),
    }


MC_HEADLINES = (
    ("T_hs_max_error_fraction_of_peak", "T_hs max error", "% of peak", 100.0),
    ("T_hs_rms_error_N_m", "T_hs rms error", "N m", 1.0),
    ("theta_b_max_error_rad", "θ_b max error", "mrad", 1e3),
    ("detection_delay_s", "identification delay, every transition", "ms", 1e3),
    ("convergence_time_s", "T_hs convergence time", "ms", 1e3),
)
"""The Monte Carlo percentiles at a glance: key of ``percentiles``, what, unit, display factor."""


def _headline_percentiles(p: Mapping[str, Any]) -> list[dict[str, str]]:
    """The percentiles of :data:`MC_HEADLINES` in display units (a metric the file lacks is left out)."""
    rows = []
    for key, what, unit, factor in MC_HEADLINES:
        row = p.get(key)
        if not isinstance(row, Mapping):
            continue

        def cell(value: Any, factor: float = factor) -> str:
            ok = isinstance(value, int | float) and not isinstance(value, bool)
            return fmt_number(factor * float(value), 3) if ok else "-"

        rows.append({"what": what, "unit": unit, **{c: cell(row.get(c)) for c in ("p5", "p50", "p95", "max")},
                     "n": fmt_number(row.get("n"))})
    return rows


def _pooled_band(band: Any) -> dict[str, Any] | None:
    """The T_hs error band pooled over the Monte Carlo runs (``monte_carlo.json``'s ``error_band``)."""
    if not isinstance(band, Mapping):
        return None
    bound = (band.get("bounds") or {}).get("T_hs_error_N_m") or {}
    coverage = band.get("coverage") or {}
    calibrated = coverage.get("std3_calibrated")
    verdicts = band.get("verdicts") or {}
    return {
        "runs": fmt_number(band.get("runs")), "verdicts": ", ".join(f"{n} {v}" for v, n in verdicts.items()) or "-",
        "certified": fmt_number(bound.get("certified")), "measured": fmt_number(bound.get("measured_max")),
        "ratio": fmt_ratio(bound.get("ratio")), "inside": fmt_share(coverage.get("band_fraction_inside")),
        "runs_all_inside": fmt_number(coverage.get("runs_all_inside")),
        "std3_inside": fmt_share(coverage.get("std3_fraction_inside")),
        "calibration": _calibration_text(coverage.get("std3_median_N_m"), coverage.get("abs_error_p99_7_N_m")),
        "calibrated": None if calibrated is None else bool(calibrated),
        "rule": prose(coverage.get("calibration")),
        "robust": _pooled_robust(band.get("robust")),
    }


def _pooled_robust(robust: Any) -> dict[str, Any] | None:
    """The band over the parameter box pooled over the Monte Carlo runs (None: the gain file has none)."""
    if not isinstance(robust, Mapping):
        return None
    bound = (robust.get("bounds") or {}).get("T_hs_error_N_m") or {}
    verdicts = robust.get("verdicts") or {}
    return {"runs": fmt_number(robust.get("runs")), "runs_inside_box": fmt_number(robust.get("runs_inside_box")),
            "runs_all_inside": fmt_number(robust.get("runs_all_inside")),
            "verdicts": ", ".join(f"{n} {v}" for v, n in verdicts.items()) or "-",
            "certified": fmt_number(bound.get("certified")), "measured": fmt_number(bound.get("measured_max")),
            "ratio": fmt_ratio(bound.get("ratio"))}


def compare_figure(table: Mapping[str, Any]) -> dict[str, Any]:
    """The figure of one compare folder as the page embeds it (:func:`~.figures.comparison_figure`)."""
    return _figure(comparison_figure(table), f"compare: {table.get('title', '')}")


def compare_section(table: Mapping[str, Any]) -> dict[str, Any]:
    """One compare folder: its table, and its figure (errors of every estimator on one axis when the traces are
    known, compute time per sample; the table's ``figure`` when :func:`compare_figure` drew it already)."""
    note = table.get("traces_note") or ("Error traces not drawn: compare.json holds each estimator's metrics, not "
                                        "its estimates (hybridcert report runs the comparison again).")
    figure = table.get("figure") or compare_figure(table)
    return {**{k: v for k, v in table.items() if k != "traces"}, "figure": figure,
            "has_traces": table.get("traces") is not None, "traces_note": prose(note)}


def glance_section(runs: Sequence[Mapping[str, Any]], mc: Mapping[str, Any] | None) -> dict[str, Any]:
    """The report's first screen: per scenario the verdicts, requirements and headline errors with the T_hs error
    band; the Monte Carlo's band and percentiles."""
    rows = []
    for r in runs:
        h = r["headline"]
        rows.append({"anchor": r["anchor"], "title": h.title, "counts": h.counts, "total": h.certified_total,
                     "requirements": r["requirements"], "exact": h.mode_sequence_exact,
                     "delay": h.worst_delay_text(), "max_pct": fmt_percent(h.T_hs_max_error_fraction_of_peak),
                     "max_N_m": fmt_number(h.T_hs_max_error_N_m), "rms": fmt_number(h.T_hs_rms_error_N_m),
                     "band": r["band"]})
    return {"rows": rows, "any_band": any(r["band"] is not None for r in rows) or bool(mc and mc["band"])}


# ---------------------------------------------------------------------------------------------------------------
# the whole report


def _package_version() -> str:
    from importlib import metadata

    try:
        return metadata.version("hybridcert")
    except metadata.PackageNotFoundError:
        return "0+unknown"


def _plant_summary(doc: GainDocument) -> dict[str, str]:
    """The driveline numbers the report's header shows: gear ratio, backlash, half-shaft stiffness and damping."""
    driveline = doc.parameters.driveline
    return {
        "gear_ratio": fmt_number(driveline.get("gear_ratio")),
        "alpha": fmt_number(driveline.get("backlash_half_gap_rad")),
        "stiffness": fmt_number(driveline.get("half_shaft_stiffness_N_m_per_rad")),
        "damping": fmt_number(driveline.get("half_shaft_damping_N_m_s_per_rad")),
        "shafts": fmt_number(driveline.get("half_shaft_count")),
    }


def report_context(doc: GainDocument | Mapping[str, Any], gain_file: str, scenarios: Sequence[ScenarioData],
                   checks: Sequence[CheckResult], monte_carlo: MonteCarloData | None = None,
                   generated_utc: str | None = None, comparisons: Sequence[dict[str, Any] | Future] = (),
                   executor: Executor | None = None) -> dict[str, Any]:
    """Every section of the report, as the templates read them.

    Parameters
    ----------
    doc
        The gain file (:func:`~hybridcert.observer.gainfile.read_gain_document`), or its plain mapping (read
        with :meth:`~hybridcert.observer.gainfile.GainDocument.from_dict`).
    gain_file
        Its path or name, as shown in the report (and in the error of a malformed mapping).
    scenarios
        The verifications to show, in order.
    checks
        The independent re-check of ``doc`` (:func:`certificates.check.check_gain_file`).
    monte_carlo
        A Monte Carlo folder's data, or None (the report then says it was not run).
    generated_utc
        Time stamp shown in the report (default: now).
    comparisons
        Compare tables (:func:`~.inputs.load_compare_dir`), in order, or futures of them (the comparisons being
        run again elsewhere, :func:`~.rerun.comparison_traces`); a table's ``figure``, when it has one, is
        :func:`compare_figure`'s.
    executor
        Where the figures are drawn, several at once (a process pool); None: here, one after the other.

    Returns
    -------
    dict
        The template context: ``certificates`` (:func:`certificate_section`), ``runs`` (:func:`scenario_section`
        each, whose ``headline`` is also in ``headlines``), ``monte_carlo`` (:func:`monte_carlo_section`) and the
        plant, spec, structure, provenance and verdict names.

    Raises
    ------
    GainFileError
        ``doc`` is a mapping that is not a valid gain file of the current schema.
    """
    gains = as_gain_document(doc, gain_file)
    alpha = gains.runtime.backlash_half_gap_rad
    certs = certificate_section(gains, checks)
    jobs: list[tuple[Callable[..., Any], tuple[Any, ...]]] = [(scenario_figures, (data, alpha)) for data in scenarios]
    if monte_carlo is not None:
        jobs.append((monte_carlo_figures, (monte_carlo, alpha)))
    pending = [executor.submit(fn, *args) for fn, args in jobs] if executor is not None else None
    tables = [table.result() if isinstance(table, Future) else table for table in comparisons]
    drawn = [f.result() for f in pending] if pending is not None else [fn(*args) for fn, args in jobs]
    runs = [scenario_section(data, i, alpha, drawn[i - 1]) for i, data in enumerate(scenarios, start=1)]
    mc = monte_carlo_section(monte_carlo, alpha, drawn[-1] if monte_carlo is not None else None)
    compared = [compare_section(table) for table in tables]
    return {
        "gain_file": gain_file,
        "generated_utc": generated_utc or datetime.now(UTC).strftime("%Y-%m-%d %H:%M:%S UTC"),
        "version": _package_version(),
        "provenance": [{"key": k, "value": fmt_value(v)} for k, v in flatten(gains.provenance.to_dict())],
        "git_revision": gains.provenance.git_revision,
        "parameters_sha256": gains.provenance.parameters_sha256,
        "plant": _plant_summary(gains),
        "parameter_groups": parameter_groups(gains),
        "automaton_modes": [{"label": k, "q": m.q, "invariant": m.invariant, "description": m.description}
                            for k, m in gains.automaton.modes.items()],
        "automaton_edges": list(gains.automaton.edges),
        "spec": spec_rows(gains),
        "scaling": [{"key": k, "value": fmt_number(v), "unit": unit_of(k)} for k, v in gains.scaling.states.items()],
        "structure": structure_section(gains),
        "certificates": certs,
        "runs": runs,
        "monte_carlo": mc,
        "comparisons": compared,
        "glance": glance_section(runs, mc),
        "headlines": [r["headline"] for r in runs],
        "verdicts": VERDICTS, "HOLDS": HOLDS, "VIOLATED": VIOLATED, "ASSUMPTION_NOT_MET": ASSUMPTION_NOT_MET,
        "NOT_JUDGED": NOT_JUDGED,
    }
