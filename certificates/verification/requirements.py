"""Requirements on a verification run (``hybridcert verify --require KEY=VALUE``): pure functions of the
verification document (what ``verification.json`` holds, :meth:`~.verify.VerificationResult.to_dict`).

A requirement is a target the user (or a CI job) sets on what a run measured, beside the certificates' own
verdicts. Each is judged ``met`` or not, with the measured value and why:

``T_hs_error=2%``
    ``max |T_hs^ - T_hs|`` at most 2 % of the run's peak ``|T_hs|`` (``metrics.T_hs_max_error_fraction_of_peak``;
    the verifier's windows apply: the start-up and ``settle_s`` after each true transition are left out). An
    absolute bound is written with its unit: ``T_hs_error=5Nm``.
``mode_sequence=exact``
    the estimated mode sequence (each stay once) equals the true one.
``identification_delay=10ms``
    every true transition is identified by the estimated mode within 10 ms (``ms`` or ``s``); a transition never
    identified fails, an early identification counts by how early it was. ``identification_delay=spec`` takes the
    gain file's Delta (``spec.detection_delay_s``), the delay the dwell-time certificate assumes.
``certificates=hold``
    no certified record is ``violated`` or ``assumption not met`` (``not judged``: the run cannot tell, allowed);
    ``certificates=strict``: every certified record ``holds``.

No requirement is set by default: the design spec states no accuracy targets (its Delta is Prop. 1's detection
delay, which the ``detection_delay`` records already judge), and a default that the spec does not state would be
invented.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from hybridcert.base import HybridcertInputError

KEYS = ("T_hs_error", "mode_sequence", "identification_delay", "certificates")
"""The requirement keys ``--require`` accepts."""

CERTIFICATE_LEVELS = ("hold", "strict")
"""``certificates=hold``: none violated or with an assumption not met; ``strict``: every certified record holds."""

_NUMBER = r"([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)"


class RequirementError(HybridcertInputError):
    """A ``--require`` item that cannot be read (unknown key, bad value or unit)."""


@dataclass(frozen=True)
class Requirement:
    """One requirement: ``key``, the ``text`` as given, and its ``limit`` in SI units (a fraction for a
    percentage, N m, seconds) or a word (``exact``, ``hold``, ``strict``)."""

    key: str
    text: str
    limit: float | str
    unit: str = ""

    @property
    def label(self) -> str:
        return f"{self.key}={self.text}"


@dataclass(frozen=True)
class RequirementResult:
    """A judged requirement: what was required, what was measured (value and text), met or not, and why."""

    requirement: Requirement
    met: bool
    measured: float | str | None
    measured_text: str
    note: str

    def to_dict(self) -> dict[str, Any]:
        r = self.requirement
        measured = self.measured
        if isinstance(measured, float) and not math.isfinite(measured):
            measured = None
        return {"key": r.key, "required": r.text, "limit": r.limit, "unit": r.unit, "measured": measured,
                "measured_text": self.measured_text, "met": self.met, "note": self.note}


# ---------------------------------------------------------------------------------------------------------------
# reading


def _compact(value: str) -> str:
    return "".join(value.split())


def parse_requirement(item: str, spec_delay_s: float | None = None) -> Requirement:
    """One ``KEY=VALUE`` item (see the module docstring for the keys and values).

    Parameters
    ----------
    item
        E.g. ``T_hs_error=2%``, ``identification_delay=10ms``.
    spec_delay_s
        The gain file's Delta, for ``identification_delay=spec``.

    Raises
    ------
    RequirementError
        Not ``KEY=VALUE``, an unknown key, or a value the key does not take (named in the message).
    """
    key, sep, value = item.partition("=")
    key, text = key.strip(), value.strip()
    if not sep or not key or not text:
        raise RequirementError(f"--require '{item}': expected KEY=VALUE (e.g. T_hs_error=2%)")
    if key not in KEYS:
        raise RequirementError(f"--require {key}: unknown requirement (known: {', '.join(KEYS)})")
    compact = _compact(text)
    if key == "T_hs_error":
        m = re.fullmatch(_NUMBER + r"(%|Nm)", compact)
        if not m:
            raise RequirementError(f"--require T_hs_error={text}: expected a percentage of the peak |T_hs| (e.g. "
                                   "2%) or a torque in N m (e.g. 5Nm)")
        number = float(m.group(1))
        if m.group(2) == "%":
            return Requirement(key, text, number / 100.0, "fraction of peak")
        return Requirement(key, text, number, "N m")
    if key == "identification_delay":
        if compact.lower() == "spec":
            if spec_delay_s is None:
                raise RequirementError("--require identification_delay=spec: the gain file's spec states no "
                                       "detection_delay_s")
            return Requirement(key, f"spec ({1e3 * spec_delay_s:g} ms)", float(spec_delay_s), "s")
        m = re.fullmatch(_NUMBER + r"(ms|s)", compact)
        if not m:
            raise RequirementError(f"--require identification_delay={text}: expected a time with its unit (e.g. "
                                   "10ms or 0.01s) or 'spec'")
        number = float(m.group(1))
        return Requirement(key, text, number * (1e-3 if m.group(2) == "ms" else 1.0), "s")
    if key == "mode_sequence":
        if compact.lower() != "exact":
            raise RequirementError(f"--require mode_sequence={text}: the only value is 'exact'")
        return Requirement(key, "exact", "exact")
    if compact.lower() not in CERTIFICATE_LEVELS:
        raise RequirementError(f"--require certificates={text}: expected one of {', '.join(CERTIFICATE_LEVELS)}")
    return Requirement(key, compact.lower(), compact.lower())


def parse_requirements(items: Sequence[str], spec_delay_s: float | None = None) -> list[Requirement]:
    """Every ``--require`` item, each key at most once (:func:`parse_requirement`)."""
    out: list[Requirement] = []
    for item in items:
        req = parse_requirement(item, spec_delay_s)
        if any(r.key == req.key for r in out):
            raise RequirementError(f"--require {req.key}: given more than once")
        out.append(req)
    return out


# ---------------------------------------------------------------------------------------------------------------
# judging


def _ms(seconds: float) -> str:
    return f"{1e3 * seconds:.3f} ms"


def _metrics(document: Mapping[str, Any]) -> Mapping[str, Any]:
    metrics = document.get("metrics")
    if not isinstance(metrics, Mapping):
        raise RequirementError("the verification document has no 'metrics'")
    return metrics


def _T_hs_error(req: Requirement, document: Mapping[str, Any]) -> RequirementResult:
    m = _metrics(document)
    peak, abs_err = m.get("T_hs_peak_N_m"), m.get("T_hs_max_error_N_m")
    frac = m.get("T_hs_max_error_fraction_of_peak")
    at = m.get("T_hs_max_error_time_s")
    where = f" at t = {at:.4f} s" if isinstance(at, int | float) else ""
    if req.unit == "N m":
        if abs_err is None:
            return RequirementResult(req, False, None, "-", "no sample outside the excluded windows")
        met = abs_err <= req.limit
        return RequirementResult(req, met, float(abs_err), f"{abs_err:.4g} N m",
                                 f"max |T_hs^ - T_hs| {abs_err:.4g} N m{where} "
                                 f"{'<=' if met else '>'} {req.limit:g} N m")
    if frac is None:
        return RequirementResult(req, False, None, "-", "no peak |T_hs| to compare with (or no sample outside the "
                                                        "excluded windows)")
    met = frac <= req.limit
    error = f" {abs_err:.4g} N m" if isinstance(abs_err, int | float) else ""
    of_peak = f" {peak:.4g} N m" if isinstance(peak, int | float) else ""
    return RequirementResult(
        req, met, float(frac), f"{100 * frac:.3g} %",
        f"max |T_hs^ - T_hs|{error}{where} is {100 * frac:.3g} % of peak |T_hs|{of_peak} "
        f"({'<=' if met else '>'} {100 * req.limit:g} %)")


def _mode_sequence(req: Requirement, document: Mapping[str, Any]) -> RequirementResult:
    m = _metrics(document)
    true, est = list(m.get("mode_sequence_true") or []), list(m.get("mode_sequence_estimated") or [])
    if true == est:
        return RequirementResult(req, True, "exact", "exact", f"{len(true)} stays, identified in order")
    k = next((i for i, (a, b) in enumerate(zip(true, est, strict=False)) if a != b), min(len(true), len(est)))
    return RequirementResult(
        req, False, "differs", f"{len(est)} vs {len(true)} stays",
        f"the estimated sequence departs from the true one at stay {k + 1}: true "
        f"{' -> '.join(true)}; estimated {' -> '.join(est)}")


def _identification_delay(req: Requirement, document: Mapping[str, Any]) -> RequirementResult:
    transitions = document.get("transitions")
    if not isinstance(transitions, list):
        raise RequirementError("the verification document has no 'transitions' list")
    if not transitions:
        return RequirementResult(req, True, 0.0, "no transitions", "the run has no true transition to identify")
    worst, worst_t, never = -math.inf, None, []
    for t in transitions:
        delay = t.get("identification_delay_s")
        if delay is None:
            never.append(t)
            continue
        size = abs(float(delay))  # an early switch: the estimate was wrong for that long
        if size > worst:
            worst, worst_t = size, t
    if never:
        first = never[0]
        return RequirementResult(req, False, math.inf, "never",
                                 f"{len(never)} of {len(transitions)} transitions never identified (first: into "
                                 f"{first.get('target')} at t = {float(first.get('time_s', math.nan)):.4f} s)")
    assert worst_t is not None
    met = worst <= req.limit
    early = " (early)" if worst_t.get("early") else ""
    return RequirementResult(
        req, met, worst, _ms(worst),
        f"worst of {len(transitions)} transitions: into {worst_t.get('target')} at t = "
        f"{float(worst_t.get('time_s', math.nan)):.4f} s, {_ms(worst)}{early} {'<=' if met else '>'} "
        f"{_ms(float(req.limit))}")


def _certificates(req: Requirement, document: Mapping[str, Any]) -> RequirementResult:
    entries = document.get("certificates")
    if not isinstance(entries, list):
        raise RequirementError("the verification document has no 'certificates' list")
    certified = [c for c in entries if c.get("certified", True)]
    bad_verdicts = ("violated", "assumption not met") if req.limit == "hold" else ("violated", "assumption not met",
                                                                                   "not judged")
    bad = [c for c in certified if c.get("verdict") in bad_verdicts]
    holds = sum(1 for c in certified if c.get("verdict") == "holds")
    measured = f"{holds} of {len(certified)} hold"
    if not bad:
        rest = len(certified) - holds
        note = f"{measured}" + (f"; {rest} not judged (the run cannot tell)" if rest else "")
        return RequirementResult(req, True, measured, measured, note)
    parts = []
    for c in bad[:4]:
        failed = [a.get("name") for a in c.get("assumptions") or [] if not a.get("holds", True)]
        parts.append(f"{c.get('id')} {c.get('verdict')}" + (f" ({', '.join(failed)})" if failed else ""))
    more = f" and {len(bad) - 4} more" if len(bad) > 4 else ""
    return RequirementResult(req, False, measured, measured,
                             f"{len(bad)} certified records not {'held' if req.limit == 'hold' else 'judged and held'}"
                             f": {'; '.join(parts)}{more}")


_JUDGES = {"T_hs_error": _T_hs_error, "mode_sequence": _mode_sequence,
           "identification_delay": _identification_delay, "certificates": _certificates}


def evaluate(requirement: Requirement, document: Mapping[str, Any]) -> RequirementResult:
    """Judge one requirement on a verification document (``verification.json``'s content)."""
    return _JUDGES[requirement.key](requirement, document)


def evaluate_all(requirements: Sequence[Requirement], document: Mapping[str, Any]) -> list[RequirementResult]:
    """Judge every requirement, in the order given."""
    return [evaluate(r, document) for r in requirements]


def all_met(results: Sequence[RequirementResult]) -> bool:
    return all(r.met for r in results)
