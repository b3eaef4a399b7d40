"""The motor inertia identified in the traverse: the gain file's ``motor_inertia`` section, built and re-checked.

In the traverse the shaft carries no torque, so the motor is decoupled: ``J_m omega_m' = T_m - b_m omega_m``.
The runtime (:mod:`hybridcert.observer.runtime`) fits ``1 / J_m`` over every identified traverse from the measured
motor speed and torque and runs the estimators on the model of the estimated inertia, a convex combination of the
estimator models at the nominal inertia and at one end of the parameter box's interval (the gains stay the
file's). This module computes those end models from the parameters (:mod:`hybridcert.certificates.closed_form`,
sampled as the synthesis samples them: :func:`~hybridcert.certificates.parameter_box.zoh_scaled`, on each mode's
observable subspace), assembles the section, and re-derives it for ``check`` (``motor_inertia/models``): every
value the runtime reads is either rebuilt and compared, or tied to the parameters and the parameter box.

numpy and scipy only.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from hybridcert.certificates.closed_form import observer_mode_matrices
from hybridcert.certificates.parameter_box import stored_box, zoh_scaled

MODELS_ID = "motor_inertia/models"
"""The check of the ``motor_inertia`` section against the parameters, the box and the estimators."""

PARAMETER = "motor.inertia_kg_m2"

FORGETTING = 0.8
"""Weight of the earlier information at each new traverse fit (a drifting inertia is followed within a few
traverses; 1 would average every traverse of the log equally)."""

TRIM_START_SAMPLES = 2
"""Samples left out at the start of an identified traverse (the guard may switch a sample before the lash
opens)."""

TRIM_END_SAMPLES = 5
"""Samples left out at its end: the impact is confirmed up to the evidence's three samples plus the confirmation
after it happened, and a sample in contact carries the shaft's torque."""

MIN_SAMPLES = 8
"""The fewest samples a traverse fit uses."""

MARGIN = 1e-6
"""The stored in-stay contraction is the synthesis's feasible ``r`` plus this; ``check`` recomputes the vertices'
largest P-norm in numpy and holds it against the stored value."""

DECAY_ID = "motor_inertia/decay"
"""The check of the in-stay contraction over the interval, per mode (``motor_inertia/decay/<mode>``)."""

MODEL_RTOL = 1e-12
"""``check`` compares the stored end models with the rebuilt ones to this times the array's largest entry."""


def _with_inertia(parameters: Mapping[str, Any], J: float) -> dict[str, dict[str, Any]]:
    out = {g: dict(v) for g, v in parameters.items() if isinstance(v, Mapping)}
    out["motor"]["inertia_kg_m2"] = float(J)
    return out


def estimator_models(doc: Any, J: float) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per mode, the estimator model ``(W W^T A_d W W^T, W W^T B_d)`` (scaled, sampled) at motor inertia ``J``.

    At the file's own inertia this is ``estimation_discrete.A, B`` (to rounding: the synthesis samples the same
    continuous model).
    """
    params = _with_inertia(doc.parameters.to_dict(), J)
    v0 = doc.spec.tyre_speed_m_s
    mm = observer_mode_matrices(params, v0)
    s = np.array([doc.scaling.states[n] for n in doc.state_names], dtype=float)
    out = {}
    for label, mode in doc.modes.items():
        A, B = zoh_scaled(mm[label]["A"], mm[label]["B"], s, doc.sample_time_s)
        P = mode.W @ mode.W.T
        out[label] = (P @ A @ P, P @ B)
    return out


def friction_uncertainty(doc: Any) -> float:
    """The largest distance of the motor's viscous friction from its nominal value in the parameter box [N m s/rad]
    (0 when the box holds it at the nominal value)."""
    b = float(doc.parameters.to_dict()["motor"]["viscous_friction_N_m_s_per_rad"])
    for item in stored_box(doc) or ():
        if item.name == "motor.viscous_friction_N_m_s_per_rad":
            return float(max(b - item.lower, item.upper - b))
    return 0.0


def inertia_interval(doc: Any) -> tuple[float, float] | None:
    """``(lower, upper)`` of the motor inertia in the file's parameter box (None: not in the box, or no box)."""
    box = stored_box(doc)
    for b in box or ():
        if b.name == PARAMETER and b.upper > b.lower:
            return float(b.lower), float(b.upper)
    return None


def section(doc: Any) -> dict[str, Any] | None:
    """The ``motor_inertia`` section of a gain document (its plain mapping), or None when the parameter box does
    not hold the motor inertia."""
    interval = inertia_interval(doc)
    if interval is None:
        return None
    lower, upper = interval
    p = doc.parameters.to_dict()
    low, high = estimator_models(doc, lower), estimator_models(doc, upper)
    return {
        "note": ("1 / J_m fitted by least squares over each identified traverse (the shaft carries no torque); the "
                 "estimators run A + s (A_low - A) or A + s (A_high - A), the model of the estimated inertia"),
        "nominal_kg_m2": float(p["motor"]["inertia_kg_m2"]),
        "lower_kg_m2": lower, "upper_kg_m2": upper,
        "viscous_friction_N_m_s_per_rad": float(p["motor"]["viscous_friction_N_m_s_per_rad"]),
        "viscous_friction_uncertainty_N_m_s_per_rad": friction_uncertainty(doc),
        "omega_m_noise_std_rad_s": float(p["sensors"]["omega_m_noise_std_rad_s"]),
        "forgetting": FORGETTING, "trim_start_samples": TRIM_START_SAMPLES, "trim_end_samples": TRIM_END_SAMPLES,
        "min_samples": MIN_SAMPLES,
        "A_low": {k: v[0].tolist() for k, v in low.items()}, "B_low": {k: v[1].tolist() for k, v in low.items()},
        "A_high": {k: v[0].tolist() for k, v in high.items()},
        "B_high": {k: v[1].tolist() for k, v in high.items()},
    }


def closed_loops(mode: Any, A_low: Any, A_high: Any) -> list[np.ndarray]:
    """The vertex closed loops of one mode's steady estimator over the inertia's interval and the load blend:
    ``A_v - G C`` for ``A_v`` in ``{A, A_low, A_high}`` and ``G`` in ``{G, G_loaded}``. Every update the runtime
    runs in a steady stay (any blend ``lambda``, any inertia in the interval) is a convex combination of them."""
    e = mode.estimation_discrete
    gains = [e.G] + ([e.G_loaded] if e.G_loaded is not None else [])
    models = [e.A, np.asarray(A_low, dtype=float), np.asarray(A_high, dtype=float)]
    return [A - G @ e.C for A in models for G in gains]


def vertex_contraction(P: np.ndarray, Ms: list[np.ndarray]) -> float:
    """``max_v ||P^(1/2) M_v P^(-1/2)||_2``, from the generalised eigenvalues of ``(M_v^T P M_v, P)``."""
    L = np.linalg.cholesky(P)
    Li = np.linalg.inv(L)
    worst = 0.0
    for M in Ms:
        X = Li @ M.T @ P @ M @ Li.T
        worst = max(worst, float(np.max(np.linalg.eigvalsh(0.5 * (X + X.T)))))
    return float(np.sqrt(max(worst, 0.0)))


def _differs(stored: np.ndarray, rebuilt: np.ndarray) -> float:
    """The largest entry difference relative to the larger array's largest entry."""
    scale = max(float(np.max(np.abs(rebuilt))), float(np.max(np.abs(stored))), 1e-300)
    return float(np.max(np.abs(np.asarray(stored) - rebuilt))) / scale


def section_differences(doc: Any) -> list[str]:
    """What in the file's ``motor_inertia`` differs from what the parameters, the box and the spec give (empty:
    it is the section :func:`section` builds, its models to :data:`MODEL_RTOL`)."""
    mi = doc.motor_inertia
    if mi is None:
        return []
    interval = inertia_interval(doc)
    if interval is None:
        return ["the parameter box does not hold motor.inertia_kg_m2: the runtime has no interval to identify in"]
    out = []
    p = doc.parameters.to_dict()
    expected = {"nominal_kg_m2": p["motor"]["inertia_kg_m2"], "lower_kg_m2": interval[0],
                "upper_kg_m2": interval[1],
                "viscous_friction_N_m_s_per_rad": p["motor"]["viscous_friction_N_m_s_per_rad"],
                "viscous_friction_uncertainty_N_m_s_per_rad": friction_uncertainty(doc),
                "omega_m_noise_std_rad_s": p["sensors"]["omega_m_noise_std_rad_s"]}
    for key, value in expected.items():
        got = float(getattr(mi, key))
        if not math.isclose(got, float(value), rel_tol=1e-12, abs_tol=0.0):
            out.append(f"motor_inertia.{key}: {got:.12g} (the parameters and the box give {float(value):.12g})")
    for key, value in (("forgetting", FORGETTING), ("trim_start_samples", TRIM_START_SAMPLES),
                       ("trim_end_samples", TRIM_END_SAMPLES), ("min_samples", MIN_SAMPLES)):
        if getattr(mi, key) != value:
            out.append(f"motor_inertia.{key}: {getattr(mi, key)} (the synthesis sets {value})")
    for end, J in (("low", interval[0]), ("high", interval[1])):
        rebuilt = estimator_models(doc, J)
        for label, (A, B) in rebuilt.items():
            for key, M in ((f"A_{end}", A), (f"B_{end}", B)):
                d = _differs(getattr(mi, key)[label], M)
                if not d <= MODEL_RTOL:
                    out.append(f"motor_inertia.{key}.{label}: differs from the model at J_m = {J:.6g} kg m^2 by "
                               f"{d:.3g} of its largest entry")
    return out


def check_motor_inertia(doc: Any) -> list[Any]:
    """``motor_inertia/models``: the section the spec asks for, equal to the one the parameters and the box give
    (lhs the number of differences, rhs 0). No result for a file whose spec does not ask for the identification
    and that has no section."""
    from hybridcert.certificates.check import CheckResult

    asked = bool(doc.spec.motor_inertia_identification)
    if not asked and doc.motor_inertia is None:
        return []
    if asked and doc.motor_inertia is None:
        diffs = ["motor_inertia: missing (the spec sets motor_inertia_identification)"]
    elif not asked:
        diffs = ["motor_inertia: present, but the spec does not set motor_inertia_identification"]
    else:
        diffs = section_differences(doc)
    what = "the motor inertia's identification and the estimator models at its interval's ends"
    note = (f"{what}: equal to the ones rebuilt from the parameters and the box" if not diffs
            else f"{what}: " + "; ".join(diffs[:4]) + (f" and {len(diffs) - 4} more" if len(diffs) > 4 else ""))
    out = [CheckResult(MODELS_ID, "motor_inertia", "discrete", None, float(len(diffs)), 0.0, not diffs, None, note)]
    mi = doc.motor_inertia
    if mi is None or mi.P is None:
        return out
    for label, mode in doc.modes.items():
        claimed = float(mi.contraction[label])
        P = np.asarray(mi.P[label], dtype=float)
        what = (f"the steady estimator of {label} contracts by {claimed:.6g} per sample in motor_inertia.P at every "
                "motor inertia of the interval and every load blend (the vertices A, A_low, A_high x G, G_loaded)")
        try:
            value = vertex_contraction(P, closed_loops(mode, mi.A_low[label], mi.A_high[label]))
            problem = "" if np.allclose(P, P.T, rtol=0, atol=0) else "P is not symmetric"
        except np.linalg.LinAlgError:
            value, problem = math.inf, "P is not positive definite"
        holds = not problem and value <= claimed < 1.0
        note = f"{what}: {problem}" if problem else (f"{what}: largest {value:.9g}" + ("" if holds else
                                                     f" > {claimed:.9g}" if value > claimed else "; not < 1"))
        out.append(CheckResult(f"{DECAY_ID}/{label}", "motor_inertia_decay", "discrete", label, value, claimed,
                               holds, None, note))
    return out
