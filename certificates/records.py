"""Certificate records: one claimed inequality each, with every matrix and number needed to recheck it.

A record is a plain mapping (it lives in the gain YAML): ``id, kind, time, mode, statement, lhs, rhs, margin,
holds, tolerance, runtime_arrays, assumptions, data``. ``runtime_arrays`` names, by dotted path into the gain file,
the arrays the record is about: ``hybridcert check`` recomputes the inequality from those and requires every copy in
``data`` (kept for readers) to equal them. ``holds`` means ``lhs <= rhs - tolerance``; ``margin = rhs - lhs``.
Matrices in ``data`` are nested lists, in the coordinates the record is stated in.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

KINDS = ("model_consistency", "decay", "threshold", "detection_delay", "dwell_time")


def plain(value: Any) -> Any:
    """numpy arrays and scalars to nested lists and floats (YAML- and JSON-safe)."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, dict):
        return {str(k): plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [plain(v) for v in value]
    return value


@dataclass(frozen=True)
class Record:
    id: str
    kind: str
    time: str  # "continuous", "discrete" or "both"
    mode: str | None
    statement: str
    lhs: float
    rhs: float
    tolerance: float
    runtime_arrays: tuple[str, ...] = ()
    assumptions: dict[str, Any] = field(default_factory=dict)
    data: dict[str, Any] = field(default_factory=dict)

    @property
    def margin(self) -> float:
        return float(self.rhs - self.lhs)

    @property
    def holds(self) -> bool:
        return bool(np.isfinite(self.lhs) and self.lhs <= self.rhs - self.tolerance)

    def to_dict(self) -> dict[str, Any]:
        return plain({
            "id": self.id, "kind": self.kind, "time": self.time, "mode": self.mode, "statement": self.statement,
            "lhs": float(self.lhs), "rhs": float(self.rhs), "margin": self.margin, "holds": self.holds,
            "tolerance": float(self.tolerance),
            "runtime_arrays": list(self.runtime_arrays), "assumptions": self.assumptions, "data": self.data,
        })


def matrix(data: dict[str, Any], key: str) -> np.ndarray:
    """A stored matrix as a 2-D float array (raises KeyError/ValueError naming the key)."""
    try:
        value = data[key]
    except KeyError:
        raise KeyError(f"missing '{key}'") from None
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 1:
        arr = arr.reshape(-1, 1) if key in ("gain",) else arr.reshape(1, -1) if arr.size else arr.reshape(0, 0)
    if arr.ndim != 2:
        raise ValueError(f"'{key}' is not a matrix")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"'{key}' has non-finite entries")
    return arr


# ---------------------------------------------------------------------------------------------------------------
# what each record is about, and the assumptions it states: one definition for synthesis and for check

THRESHOLD_RHS_SLACK = 1e-12
"""A threshold record's rhs is ``sigma (1 + slack)``: sigma is set to exactly ``factor x floor``, and the record
holds with tolerance 0."""

ULTIMATE_BOUND_SLACK = 1e-9
"""A dwell-time record claims ``Z (1 + slack)`` of the design's ultimate bound ``Z`` (``estimation.<time>``)."""

COORDINATES_ASSUMPTION = "observer coordinates scaled by error_scale, observable subspace W"


def rate_key(time: str) -> str:
    """``rate_per_s`` (continuous family) or ``contraction`` (discrete)."""
    return "rate_per_s" if time == "continuous" else "contraction"


def detection_subjects(kind: str, time: str, mode: str) -> dict[str, str]:
    """The gain-file paths a generator record (decay of the detection family, threshold, detection_delay) is
    about, by the name of its ``data`` key.

    Parameters
    ----------
    kind : str
        ``"decay"``, ``"threshold"`` or ``"detection_delay"``.
    time : str
        ``"continuous"`` or ``"discrete"``.
    mode : str
        The mode label.

    Returns
    -------
    dict
        ``{data key: dotted path}``; the ``A, C, L, P`` and rate of ``modes.<mode>.detection_<time>`` and the
        mode's observable basis, plus ``F`` and ``sigma`` for the threshold and the detection delay.
    """
    base = f"modes.{mode}.detection_{time}"
    out = {"A": f"{base}.A", "C": f"{base}.C", "gain": f"{base}.L", "P": f"{base}.P",
           rate_key(time): f"{base}.{rate_key(time)}", "W": f"modes.{mode}.observable_basis"}
    if kind != "decay":
        out.update(F=f"{base}.F", sigma=f"{base}.sigma")
    return out


def estimation_subjects(family: str, time: str, mode: str) -> dict[str, str]:
    """The gain-file paths a decay record of the continuous-state observer is about.

    Parameters
    ----------
    family : str
        ``"estimation"`` (the steady gain ``G``) or ``"estimation_loaded"`` (``G_loaded``).
    time, mode : str
        The family's time and the mode label.

    Returns
    -------
    dict
        ``{data key: dotted path}``: the estimator's gain, ``A`` and ``C``, the mode's observable basis, and the
        common ``P`` and rate of ``estimation.<time>``.
    """
    base = f"modes.{mode}.estimation_{time}"
    return {"gain": f"{base}.{'G' if family == 'estimation' else 'G_loaded'}", "A": f"{base}.A", "C": f"{base}.C",
            "W": f"modes.{mode}.observable_basis", "P": f"estimation.{time}.P",
            rate_key(time): f"estimation.{time}.{rate_key(time)}"}


def dwell_subjects(time: str, modes: tuple[str, ...], loaded: bool, entry: bool) -> tuple[str, ...]:
    """The gain-file paths a dwell-time record is about: every mode's estimator (``A, C, G``, ``G_loaded``,
    ``G_entry``) and observable basis, and the common ``P``, rate and ultimate bound of ``estimation.<time>``.

    Parameters
    ----------
    time : str
        The family.
    modes : tuple of str
        The mode labels, in the automaton's order.
    loaded, entry : bool
        Whether the estimators have a loaded gain, an entry schedule.

    Returns
    -------
    tuple of str
    """
    out = []
    for mode in modes:
        base = f"modes.{mode}.estimation_{time}"
        out += [f"{base}.A", f"{base}.C", f"{base}.G"] + ([f"{base}.G_loaded"] if loaded else []) \
            + ([f"{base}.G_entry"] if entry else []) + [f"modes.{mode}.observable_basis"]
    out += [f"estimation.{time}.P", f"estimation.{time}.{rate_key(time)}", f"estimation.{time}.ultimate_bound"]
    return tuple(out)


def decay_assumptions() -> dict[str, Any]:
    """The assumptions of a decay record (a matrix property: only the coordinates)."""
    return {"coordinates": COORDINATES_ASSUMPTION}


def threshold_assumptions(noise_radius: float, noise_sigmas: float, load_rate_bound: float) -> dict[str, Any]:
    """The assumptions of a threshold record: the noise radius n_bar (scaled) and the load-rate bound [N m/s]."""
    return {"noise": f"|n| <= n_bar = {noise_radius:.6g} (scaled), {noise_sigmas:g} std + q/2",
            "load_rate": f"|dT_load/dt| <= {load_rate_bound:g} N m/s"}


def detection_delay_assumptions(delay_s: float, sigma: float, envelope: dict[str, float], noise_radius: float,
                                load_rate_bound: float) -> dict[str, Any]:
    """The assumptions of a detection-delay record: Delta [s], sigma, the envelope, n_bar and the load-rate bound."""
    return {"delta_s": delay_s, "sigma": sigma, "z0_source": "envelope", "envelope": dict(envelope),
            "noise_radius": noise_radius, "load_rate_bound_N_m_per_s": load_rate_bound}


def dwell_assumptions(dwell_s: float, delay_s: float, convergence_rate_per_s: float, envelope: dict[str, float],
                      noise_radius: float, load_rate_bound: float) -> dict[str, Any]:
    """The assumptions of a dwell-time record: D, Delta [s], lambda_req [1/s], the envelope, n_bar, the load-rate
    bound, and the common P."""
    return {"dwell_s": dwell_s, "delta_s": delay_s, "convergence_rate_per_s": convergence_rate_per_s,
            "envelope": dict(envelope), "noise_radius": noise_radius, "load_rate_bound_N_m_per_s": load_rate_bound,
            "common_P": True}
