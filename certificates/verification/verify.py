"""Simulation-based verification (``verify``, docs/design.md §6): run the plant, the sensors and the runtime
observer, and measure, for every certificate of a gain file, what it promises.

Each certificate gets a verdict:

``holds``
    every assumption it states was met in the run, and the promise was kept;
``violated``
    every assumption was met and the promise was broken (the measured value is given);
``assumption not met``
    an assumption failed (which one, measured how, is given); whether the promise was kept anyway is in the note
    and in ``details["measured_verdict"]``. Before any record is judged, the gain file is re-checked in numpy
    (:func:`~hybridcert.certificates.check.check_gain_file` on the same document, against the simulated plant's
    parameters), the runtime constants are compared with the simulated plant's parameters, and the plant's
    parameters with the gain file's: a record whose re-check fails, and every record when a check that is not one
    record's fails (model or runtime consistency) or when the plant's parameters differ from the gain file's, is
    "assumption not met" whatever was measured (the measured values are kept);
``not judged``
    the run cannot tell: too short, no stay long enough to measure the promise, no entry into the mode. Never
    ``violated``.

What is measured (samples are the observer's, at the sensor sample time ``T_s``; "after Delta" means from
``ceil(Delta / T_s)`` samples after the first sample at the entry, up to the next true transition):

``detection_delay`` (Prop. 1, per mode)
    the residual of the mode's generator after Delta of every entry into the mode (the start at t = 0 counts as
    an entry when the generator's initial error is within the certified ``Z0_P``) against its sigma, which is what
    Prop. 1 promises; and, reported beside it, the identification delay of each true transition into the mode by
    the estimated mode sequence. Assumptions: the declared envelope, the noise radius, the load-rate bound, the
    minimum dwell time, and that the runtime runs the record's generator (same A, C, L, sigma).
``decay`` (per generator and per continuous-state observer gain; ``motor_inertia/decay/<mode>`` too)
    the decay itself, twice. On two copies of the runtime observer run on the same measurements from estimates a
    little apart (:mod:`.twin`): their difference carries no noise or load rate, so each of its steps in the
    record's mode and gain is the certified linear step, and its ratio in the record's P-norm must be at most
    ``r`` (plus the copies' rounding): judged with noise or without. And on the error in the record's own P-norm
    (the generator's ``W^T S^-1 x - z``, the observer's ``W^T S^-1 (x - x^)``) over every stay of the mode, fitted as
    a per-sample contraction from its peak over the samples above ``decay_floor_factor`` times the stay's noise
    floor (at least ``decay_min_samples`` of them; :func:`~.metrics.fit_contraction`); kept when every fitted
    contraction is at most ``r + (1 - r) / decay_floor_factor`` (what a forcing at the floor can add to the
    certified ``r``). Not judged when neither measures (no step of the copies in the mode and gain, no stay long
    enough).
``threshold`` (per generator)
    the residual floor the inequality implies: the 95th percentile and the maximum of the generator's residual in
    its own mode after Delta, against sigma.
``dwell_time``
    the continuous-state estimation error ``||S^-1 (x - x^)||`` (observer coordinates
    ``[T_m, omega_m, omega_w, T_hs, T_load]``, ``T_load`` the plant's tyre torque per wheel) after start-up against
    the ultimate bound Z; the decay rate after each transition (a fit of ``log ||error||``) is reported against the
    requested rate. Assumptions: transitions at least D apart, each identified within Delta (and no wrong mode
    outside those windows), the envelope including the impact jump, the noise radius, the load-rate bound.
``distinguishability`` (measured, not certified; docs/design.md §4.6)
    in each true mode after Delta, whether the wrong generator's residual is above its sigma (the fraction of
    samples where it is). It never makes the run fail.

Records of the continuous-time design are listed as not verified: the runtime runs the discrete-time family.
"""

from __future__ import annotations

import json
import math
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from hybridcert.base import HybridcertInputError, atomic_write, missing_folders, remove_folders
from hybridcert.certificates import bounds
from hybridcert.certificates import identification as idn
from hybridcert.certificates.closed_form import observer_mode_matrices, tyre_load_rate_offset
from hybridcert.certificates.records import plain
from hybridcert.certificates.verification import metrics as mx
from hybridcert.certificates.verification.twin import ROUNDING_ALLOWANCE, TwinSteps, twin_steps
from hybridcert.models.automaton import Mode, contact_side
from hybridcert.models.equations import Constants, contact_shaft_torque, motor_acceleration, wheel_acceleration
from hybridcert.models.parameters import PowertrainParams
from hybridcert.observer.gainfile import (
    MODE_LABELS,
    CertificateRecord,
    DetectionData,
    GainDocument,
    GainFileError,
    as_gain_document,
)
from hybridcert.observer.logs import ESTIMATE_COLUMNS

if TYPE_CHECKING:
    from hybridcert.models.plant import Plant
    from hybridcert.models.scenarios import Scenario
    from hybridcert.models.simulate import SimulationResult
    from hybridcert.observer.c_engine import CObserverEngine

HOLDS, VIOLATED, ASSUMPTION_NOT_MET, NOT_JUDGED = "holds", "violated", "assumption not met", "not judged"
VERDICTS = (HOLDS, VIOLATED, ASSUMPTION_NOT_MET, NOT_JUDGED)
VERIFIED_TIME = "discrete"
"""The certificate family the runtime observer runs (docs/design.md §4.8)."""

GENERATOR_OF = {"negative_contact": "contact", "positive_contact": "contact", "traverse": "traverse"}
"""Runtime residual of each mode's generator (the two contact modes share one, docs/design.md §4.2)."""
WRONG_GENERATOR_OF = {"negative_contact": "traverse", "positive_contact": "traverse", "traverse": "contact"}
GENERATOR_LABEL = {"contact": "positive_contact", "traverse": "traverse"}
"""The gain file's mode whose generator stands for each runtime generator."""


@dataclass(frozen=True)
class VerifyOptions:
    """Settings and tolerances of the verifier (recorded with the result).

    Attributes
    ----------
    settle_s
        Metrics of ``T_hs`` and ``theta_b`` exclude ``[t_j, t_j + settle_s)`` after every true transition ``t_j``.
    startup_s
        ...and the start-up ``[0, startup_s)``; the dwell-time error is measured after it too.
    convergence_fraction_of_peak
        ``convergence_time_s``: until ``|T_hs^ - T_hs|`` stays below this fraction of the peak ``|T_hs|``.
    early_tolerance_samples
        An estimated switch up to this many samples before the true one is not counted as a wrong mode (the
        runtime's backlash integration looks one sample ahead).
    decay_fit_fall_factor
        A decay-rate fit runs from the error's peak until it has fallen by this factor.
    residual_percentile
        Percentile reported as the residual floor (beside the maximum).
    runtime_match_rtol
        Relative tolerance for "the runtime runs the record's generator" (A, C, L, sigma), "the runtime runs the
        record's estimator" (A, C, G, G_loaded, G_entry), the runtime constants against the plant's parameters, and
        for the agreement of the runtime's residuals with the recomputed generator recursion.
    decay_floor_factor
        Decay fits use only the samples above this multiple of the stay's noise floor (the median error over the
        stay's second half); the certified contraction ``r`` is allowed ``(1 - r) / decay_floor_factor`` for the
        forcing at that floor.
    decay_min_samples
        A stay is long enough to measure a decay when at least this many consecutive samples from the error's peak
        are above ``decay_floor_factor`` times its floor.
    parameter_rtol
        Relative tolerance for "the simulated plant's parameters equal the gain file's".
    """

    settle_s: float = 0.015
    startup_s: float = 0.5
    convergence_fraction_of_peak: float = 0.02
    early_tolerance_samples: int = 1
    decay_fit_fall_factor: float = math.e**2
    residual_percentile: float = 95.0
    runtime_match_rtol: float = 1e-9
    decay_floor_factor: float = 10.0
    decay_min_samples: int = 4
    parameter_rtol: float = 1e-9

    def __post_init__(self) -> None:
        for name in ("settle_s", "startup_s", "convergence_fraction_of_peak"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise HybridcertInputError(f"{name} must be a finite number >= 0 (got {value})")
        if not self.decay_fit_fall_factor > 1:
            raise HybridcertInputError(f"decay_fit_fall_factor must be > 1 (got {self.decay_fit_fall_factor})")
        if not self.decay_floor_factor > 1:
            raise HybridcertInputError(f"decay_floor_factor must be > 1 (got {self.decay_floor_factor})")
        if self.decay_min_samples < 2:
            raise HybridcertInputError(f"decay_min_samples must be >= 2 (got {self.decay_min_samples})")
        if self.early_tolerance_samples < 0:
            raise HybridcertInputError(f"early_tolerance_samples must be >= 0 (got {self.early_tolerance_samples})")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class Assumption:
    """One assumption of a certificate as measured in the run: ``holds`` iff the measured value is within bound."""

    name: str
    holds: bool
    measured: Any
    bound: Any
    how: str

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "holds": self.holds, "measured": self.measured, "bound": self.bound,
                "how": self.how}


@dataclass(frozen=True)
class CertificateVerdict:
    """The verdict on one certificate (or on one measured, uncertified property: ``certified=False``)."""

    id: str
    kind: str
    time: str
    mode: str | None
    certified: bool
    verdict: str
    measured: float | None
    bound: float | None
    assumptions: tuple[Assumption, ...]
    note: str
    details: dict[str, Any] = field(default_factory=dict)

    @property
    def failed_assumptions(self) -> tuple[Assumption, ...]:
        return tuple(a for a in self.assumptions if not a.holds)

    def to_dict(self) -> dict[str, Any]:
        return {"id": self.id, "kind": self.kind, "time": self.time, "mode": self.mode, "certified": self.certified,
                "verdict": self.verdict, "measured": self.measured, "bound": self.bound,
                "assumptions": [a.to_dict() for a in self.assumptions], "note": self.note, "details": self.details}


@dataclass(frozen=True)
class VerificationResult:
    """Everything ``verify`` measured; :func:`write_verification` writes it."""

    scenario: str
    scenario_settings: dict[str, float]
    noise: bool
    seed: int
    options: VerifyOptions
    certificates: tuple[CertificateVerdict, ...]
    not_verified: tuple[dict[str, str], ...]
    transitions: tuple[dict[str, Any], ...]
    metrics: dict[str, Any]
    gain_parameters_sha256: str | None
    plant_parameters_sha256: str
    parameters_match: bool
    observer: dict[str, Any]
    series: dict[str, np.ndarray] = field(repr=False, default_factory=dict)
    preconditions: dict[str, Any] = field(default_factory=dict)
    engine: str = "numpy"  # what ran the observer: numpy (the reference) or c (observer.c_engine)
    engine_note: str | None = None  # --engine auto without a C engine: why numpy ran

    @property
    def violated(self) -> tuple[CertificateVerdict, ...]:
        """Certified entries whose verdict is ``violated`` (distinguishability never counts)."""
        return tuple(c for c in self.certificates if c.certified and c.verdict == VIOLATED)

    @property
    def passed(self) -> bool:
        """No certified entry is ``violated`` (the default exit code of ``hybridcert verify``)."""
        return not self.violated

    @property
    def unsettled(self) -> tuple[CertificateVerdict, ...]:
        """Certified entries that are neither ``holds`` nor ``violated``: an assumption not met, or not judged."""
        return tuple(c for c in self.certificates if c.certified and c.verdict in (ASSUMPTION_NOT_MET, NOT_JUDGED))

    @property
    def passed_strict(self) -> bool:
        """Every certified entry judged and ``holds`` (``hybridcert verify --strict``)."""
        return all(c.verdict == HOLDS for c in self.certificates if c.certified)

    def verdict_counts(self) -> dict[str, int]:
        """{verdict: number of certified entries with it}, every verdict listed."""
        return {v: sum(1 for c in self.certificates if c.certified and c.verdict == v) for v in VERDICTS}

    def verdict(self, certificate_id: str) -> CertificateVerdict:
        for c in self.certificates:
            if c.id == certificate_id:
                return c
        raise KeyError(certificate_id)

    def to_dict(self) -> dict[str, Any]:
        return json_safe({
            "scenario": {"name": self.scenario, "settings": self.scenario_settings},
            "noise": self.noise,
            "seed": self.seed,
            "engine": self.engine,
            **({"engine_note": self.engine_note} if self.engine_note is not None else {}),
            "passed": self.passed,
            "passed_strict": self.passed_strict,
            "verdict_counts": self.verdict_counts(),
            "preconditions": self.preconditions,
            "gain_file": {"parameters_sha256": self.gain_parameters_sha256,
                          "plant_parameters_sha256": self.plant_parameters_sha256,
                          "plant_parameters_equal_gain_file": self.parameters_match},
            "options": self.options.to_dict(),
            "observer": self.observer,
            "certificates": [c.to_dict() for c in self.certificates],
            "not_verified": list(self.not_verified),
            "transitions": list(self.transitions),
            "bounds": self.metrics.get("bounds", {}),
            "coverage": self.metrics.get("coverage", {}),
            "metrics": self.metrics,
        })


def json_safe(value: Any) -> Any:
    """Plain data with every non-finite float replaced by ``None`` (strict JSON)."""
    value = plain(value)
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, list):
        return [json_safe(v) for v in value]
    return value


def _num(value: Any) -> float | None:
    """A float, or None for None/NaN/inf."""
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


# ---------------------------------------------------------------------------------------------------------------
# the gain file


@dataclass(frozen=True)
class _Spec:
    delta_s: float
    dwell_s: float
    load_rate_bound: float
    convergence_rate_per_s: float
    envelope: dict[str, float]
    noise_radius: float


def _spec(doc: GainDocument) -> _Spec:
    return _Spec(delta_s=doc.spec.detection_delay_s, dwell_s=doc.spec.min_dwell_s,
                 load_rate_bound=doc.spec.load_rate_bound_N_m_per_s,
                 convergence_rate_per_s=doc.spec.convergence_rate_per_s, envelope=dict(doc.spec.envelope),
                 noise_radius=doc.noise_radius)


def _gain_parameters_match(doc: GainDocument, params: PowertrainParams) -> bool:
    try:
        stored = PowertrainParams.model_validate(doc.parameters.to_dict())
    except ValueError:
        return False
    return stored.content_hash() == params.content_hash()


def _relative(a: float, b: float) -> float:
    """``|a - b| / max(|b|, tiny)``: the relative difference of ``a`` from ``b``."""
    return abs(a - b) / max(abs(b), 1e-300) if a != b else 0.0


def parameter_differences(doc: GainDocument, params: PowertrainParams, rtol: float = 1e-9) -> list[dict[str, Any]]:
    """The parameters in which the simulated plant differs from the gain file's (relative difference > ``rtol``).

    Returns
    -------
    list of dict
        ``{"name": "group.key", "gain_file": value, "plant": value, "relative": (plant - file) / |file|}``, one per
        differing parameter (a parameter present on one side only has ``relative`` None).
    """
    stored = PowertrainParams.model_validate(doc.parameters.to_dict()).to_dict()
    plant = params.to_dict()
    out = []
    for group in sorted(set(stored) | set(plant)):
        a, b = stored.get(group), plant.get(group)
        if not isinstance(a, dict) or not isinstance(b, dict):
            if a != b and not (isinstance(a, dict) or isinstance(b, dict)):
                out.append({"name": group, "gain_file": a, "plant": b, "relative": None})
            continue
        for key in sorted(set(a) | set(b)):
            va, vb = a.get(key), b.get(key)
            if isinstance(va, int | float) and isinstance(vb, int | float) and not isinstance(va, bool):
                if _relative(float(vb), float(va)) > rtol:
                    out.append({"name": f"{group}.{key}", "gain_file": va, "plant": vb,
                                "relative": (float(vb) - float(va)) / abs(float(va)) if va else None})
            elif va != vb:
                out.append({"name": f"{group}.{key}", "gain_file": va, "plant": vb, "relative": None})
    return out


def _differences_text(diffs: Sequence[dict[str, Any]], limit: int = 12) -> str:
    """``group.key 30 -> 33 (+10 %)``, comma separated (the first ``limit``)."""
    parts = []
    for d in diffs[:limit]:
        rel = "" if d["relative"] is None else f" ({100 * d['relative']:+.3g} %)"
        parts.append(f"{d['name']} {d['gain_file']:.6g} -> {d['plant']:.6g}{rel}"
                     if isinstance(d["gain_file"], int | float) and isinstance(d["plant"], int | float)
                     else f"{d['name']} {d['gain_file']!r} -> {d['plant']!r}")
    more = len(diffs) - limit
    return ", ".join(parts) + (f" and {more} more" if more > 0 else "")


def runtime_constant_differences(doc: GainDocument, params: PowertrainParams,
                                 rtol: float = 1e-9) -> list[dict[str, Any]]:
    """The runtime constants of the gain file that are not those of the simulated plant's parameters.

    Compared: gear ratio, backlash half gap, half-shaft stiffness and damping (the plant's driveline) and the brake
    gain ``T_hb / p = 2 mu pi r_piston^2 r_effective``; the load-rate offset is the re-check's
    (``model_consistency/load_rate_offset``).

    Returns
    -------
    list of dict
        ``{"name": "runtime.<key>", "runtime": value, "plant": value, "relative": ...}`` for each difference.
    """
    d, b = params.driveline, params.brake
    expected = {
        "gear_ratio": d.gear_ratio,
        "backlash_half_gap_rad": d.backlash_half_gap_rad,
        "half_shaft_stiffness_N_m_per_rad": d.half_shaft_stiffness_N_m_per_rad,
        "half_shaft_damping_N_m_s_per_rad": d.half_shaft_damping_N_m_s_per_rad,
        "T_hb_N_m_per_Pa": 2.0 * b.pad_friction_coefficient * math.pi * b.piston_radius_m**2 * b.effective_radius_m,
    }
    out = []
    for key, want in expected.items():
        have = float(getattr(doc.runtime, key))
        rel = _relative(have, float(want))
        if rel > rtol:
            out.append({"name": f"runtime.{key}", "runtime": have, "plant": float(want),
                        "relative": (have - float(want)) / abs(float(want)) if want else None})
    return out


# ---------------------------------------------------------------------------------------------------------------
# the run: truth, measurements and observer at the samples


@dataclass(frozen=True)
class SampledRun:
    """One simulated run at the observer's samples (arrays of length N), plus what the envelope needs.

    ``x_true`` and ``x_hat`` are in the gain file's physical observer coordinates (``state_names``); ``y_true`` and
    ``y_meas`` are the measured outputs; ``u`` the input the observer sees, ``[T_m_ref, T_hb_N_m_per_Pa p_FW]``.
    """

    t_s: np.ndarray
    mode_true: np.ndarray  # labels
    mode_hat: np.ndarray  # labels
    x_true: np.ndarray  # (N, n_x)
    x_hat: np.ndarray  # (N, n_x)
    y_true: np.ndarray  # (N, n_y)
    y_meas: np.ndarray  # (N, n_y)
    u: np.ndarray  # (N, 2)
    theta_b: np.ndarray
    theta_b_hat: np.ndarray
    T_hs_hat: np.ndarray
    contact_law_N_m: np.ndarray  # per contact side (-1, +1): the shaft torque the contact law gives at the motion
    T_hs_band: np.ndarray  # the runtime's certified bound on |T_hs - T_hs^| [N m]
    T_hs_std: np.ndarray  # the runtime's T_hs error standard deviation [N m]
    residuals: dict[str, np.ndarray]  # runtime: "contact", "traverse"
    switch_times_s: tuple[float, ...]
    switch_sources: tuple[str, ...]
    switch_targets: tuple[str, ...]
    envelope_measured: dict[str, float]
    end_s: float
    T_hs_hat_clean: np.ndarray | None = None  # the same run's T_hs^ on the noise-free measurements (noisy runs)
    switch_events: tuple[dict[str, Any], ...] = ()  # the runtime's identified switches and their mechanisms
    twin: TwinSteps | None = None  # two copies of the observer on the same measurements (:mod:`.twin`)
    # with a parameter box the runtime outputs the band over the box in T_hs_band; this is then the nominal band
    # the same runtime outputs without the box's tables, on the same measurements (None: no box)
    T_hs_band_nominal: np.ndarray | None = None
    # the load rate the plant's own model does not explain (its load row and offset, not the gain file's), per
    # step as load_rate_residuals: what the robust band assumes
    load_rate_own_steps: np.ndarray | None = None


TRUTH_OF_STATE = {
    "T_m_N_m": ("state", "T_m"),
    "omega_m_rad_s": ("state", "omega_m"),
    "omega_w_rad_s": ("state", "omega_w"),
    "T_hs_N_m": ("signal", "T_hs"),
    "T_load_N_m": ("signal", "T_load"),
}
"""Where each observer-coordinate state is found in the simulated truth (T_load: r F_x per driven wheel)."""


def envelope_measurements(result: SimulationResult, params: PowertrainParams) -> dict[str, float]:
    """Maxima over every simulated row of the quantities the spec's envelope bounds (same keys).

    ``twist_rate_rad_s`` is ``|omega_m / i - omega_w|``; ``T_m_ref_N_m`` the command after the motor's torque limit
    (the observer's input); ``T_hb_N_m`` the brake torque applied to the wheel; ``T_hs_jump_N_m`` the shaft
    torque's jump at each impact, ``c |omega_m / i - omega_w|`` at the switching instant into contact;
    ``T_m_lag_N_m`` is ``|T_m_ref - T_m|``; the accelerations are the motor's and the wheel's equations at the
    plant's states (exact: both are linear in the plant); the rates of the command and the wheel pressure are
    taken between consecutive simulated rows (the inputs the runtime holds over a sample).
    """
    i = params.driveline.gear_ratio
    twist = result.state("omega_m") / i - result.state("omega_w")
    c = params.driveline.half_shaft_damping_N_m_s_per_rad
    K = Constants.from_params(params)
    motor_acc = motor_acceleration(result.state("T_m"), result.state("omega_m"), result.signal("T_hs"), K)
    wheel_acc = wheel_acceleration(result.signal("T_hs"), result.state("omega_w"), result.signal("T_hb"),
                                   result.signal("T_load"), K)
    jumps = [0.0]
    loss_rates = [0.0]
    T_hs_all = result.signal("T_hs")
    for s in result.switches:
        if contact_side(s.target) != 0:
            row = int(np.argmin(np.abs(result.t_s - s.time_s)))
            jumps.append(c * abs(float(twist[row])))
        elif contact_side(s.source) != 0:
            # |T_hs| at the last sample before contact is lost, per second to the loss (the band's loss step)
            Ts = params.sensors.sample_time_s
            k = int(np.floor(s.time_s / Ts + 1e-9))
            row = int(np.argmin(np.abs(result.t_s - k * Ts)))
            if s.time_s - result.t_s[row] > 1e-12:
                loss_rates.append(abs(float(T_hs_all[row])) / (s.time_s - float(result.t_s[row])))
    return {
        "T_m_N_m": float(np.max(np.abs(result.state("T_m")))),
        "omega_m_rad_s": float(np.max(np.abs(result.state("omega_m")))),
        "twist_rate_rad_s": float(np.max(np.abs(twist))),
        "T_hs_N_m": float(np.max(np.abs(result.signal("T_hs")))),
        "T_load_N_m": float(np.max(np.abs(result.signal("T_load")))),
        "T_m_ref_N_m": float(np.max(np.abs(result.signal("T_m_ref_limited")))),
        "T_hb_N_m": float(np.max(np.abs(result.signal("T_hb")))),
        "T_hs_jump_N_m": float(max(jumps)),
        "T_hs_loss_rate_N_m_per_s": float(max(loss_rates)),
        "T_m_lag_N_m": float(np.max(np.abs(result.signal("T_m_ref_limited") - result.state("T_m")))),
        "motor_acceleration_rad_s2": float(np.max(np.abs(motor_acc))),
        "wheel_acceleration_rad_s2": float(np.max(np.abs(wheel_acc))),
        "T_m_ref_rate_N_m_per_s": _largest_rate(result.t_s, result.signal("T_m_ref_limited")),
        "p_FW_rate_Pa_per_s": _largest_rate(result.t_s, result.state("p_FW")),
    }


def _largest_rate(t_s: np.ndarray, values: np.ndarray) -> float:
    """The largest ``|dv/dt|`` between consecutive simulated rows (0 for fewer than two)."""
    dt = np.diff(t_s)
    keep = dt > 0
    return float(np.max(np.abs(np.diff(values)[keep] / dt[keep]))) if np.any(keep) else 0.0


def contact_law_torques(result: SimulationResult, params: PowertrainParams, rows: np.ndarray) -> np.ndarray:
    """``(N, 2)``: at each sample row, the shaft torque the contact law on the negative and on the positive flank
    gives at the plant's motion, ``k (theta_d - side alpha) + c (omega_m / i - omega_w)`` (per shaft): in the gap,
    the torque the contact model still expects, ``k`` times the lash opened plus ``c`` times its opening speed."""
    K = Constants.from_params(params)
    thd, om, ow = (result.state(k)[rows] for k in ("theta_d", "omega_m", "omega_w"))
    return np.column_stack([np.asarray(contact_shaft_torque(thd, om, ow, side, K), dtype=float)
                            for side in (-1, 1)])


def nominal_band_document(doc: GainDocument) -> GainDocument | None:
    """The gain file without its band over the parameter box: the runtime run on it outputs the nominal band (the
    file's parameters only) where it otherwise outputs the robust one (None: the file has no robust band, its
    runtime already outputs the nominal one)."""
    eb = doc.error_band
    if eb is None or eb.robust is None:
        return None
    return replace(doc, error_band=replace(eb, robust=None))


def run_observer(doc: GainDocument, columns: dict[str, np.ndarray], engine: CObserverEngine | None = None
                 ) -> tuple[dict[str, np.ndarray], np.ndarray, dict[str, Any]]:
    """The runtime observer over a whole log, run once: its ``run`` outputs, the full estimate ``x^`` per sample
    (``run``'s ``x_hat``, physical observer coordinates), and its options and identified switches.

    ``engine``: the C engine of ``doc`` (:func:`~hybridcert.observer.c_engine.choose_engine`) runs it instead of
    numpy's :class:`~hybridcert.observer.runtime.HybridStateObserver` (the same outputs to rounding, the same
    switch events).
    """
    from hybridcert.observer.runtime import HybridStateObserver

    observer = HybridStateObserver(doc) if engine is None else engine
    out = observer.run(columns)
    info: dict[str, Any] = {"options": asdict(observer.options), "x_hat_source": "run()",
                            "switch_events": [dict(e) for e in observer.switch_events]}
    return out, np.asarray(out["x_hat"], dtype=float), info


def sample_run(result: SimulationResult, measurements: Any, params: PowertrainParams, doc: GainDocument,
               observed: dict[str, np.ndarray], x_hat: np.ndarray) -> SampledRun:
    """Collect truth, measurements and estimates at the observer's samples (with a parameter box, also the nominal
    band: the same runtime on the same measurements without the box's tables)."""
    from hybridcert.models.sensors import sample_indices

    rows = sample_indices(result, doc.sample_time_s)
    cols = measurements.columns
    t_s = np.asarray(cols["t_s"], dtype=float)
    if rows.size != t_s.size or not np.allclose(result.t_s[rows], t_s, rtol=0, atol=1e-12):
        raise ValueError("measurements are not at the simulation's sample rows")
    truth = []
    for name in doc.state_names:
        if name not in TRUTH_OF_STATE:
            raise GainFileError(f"{doc.source}: coordinates.states: '{name}' has no counterpart in the simulated "
                                "truth")
        kind, key = TRUTH_OF_STATE[name]
        truth.append(result.state(key)[rows] if kind == "state" else result.signal(key)[rows])
    x_true = np.column_stack(truth)
    out_index = [doc.state_index(n) for n in doc.output_names]
    y_meas = np.column_stack([np.asarray(cols[n], dtype=float) for n in doc.output_names])
    u = np.column_stack([np.asarray(cols["T_m_ref_N_m"], dtype=float),
                         doc.runtime.T_hb_N_m_per_Pa * np.asarray(cols["p_FW_Pa"], dtype=float)])
    switches = result.switches
    run = SampledRun(
        t_s=t_s,
        mode_true=np.array([Mode(int(m)).label for m in result.mode[rows]], dtype=object),
        mode_hat=np.asarray(observed["mode_hat"], dtype=object),
        x_true=x_true, x_hat=np.asarray(x_hat, dtype=float), y_true=x_true[:, out_index], y_meas=y_meas, u=u,
        theta_b=result.state("theta_b")[rows], theta_b_hat=np.asarray(observed["theta_b_hat_rad"], dtype=float),
        T_hs_hat=np.asarray(observed["T_hs_hat_N_m"], dtype=float),
        contact_law_N_m=contact_law_torques(result, params, rows),
        T_hs_band=np.asarray(observed.get("T_hs_band_N_m", np.full(t_s.size, np.inf)), dtype=float),
        T_hs_std=np.asarray(observed.get("T_hs_std_N_m", np.full(t_s.size, np.nan)), dtype=float),
        residuals={"contact": np.asarray(observed["residual_contact"], dtype=float),
                   "traverse": np.asarray(observed["residual_traverse"], dtype=float)},
        switch_times_s=tuple(float(s.time_s) for s in switches),
        switch_sources=tuple(s.source.label for s in switches),
        switch_targets=tuple(s.target.label for s in switches),
        envelope_measured=envelope_measurements(result, params),
        end_s=float(t_s[-1]) + doc.sample_time_s,
    )
    i_load = doc.state_index("T_load_N_m")
    speed = doc.spec.tyre_speed_m_s
    own = observer_mode_matrices(params.to_dict(), speed)
    rows_own = {label: (own[label]["A"][i_load], own[label]["B"][i_load]) for label in doc.modes}
    # with the brake torque the plant applies (its own brake gain), not the one the runtime computes
    u_own = np.column_stack([u[:, 0], result.signal("T_hb")[rows]])
    steps = load_rate_residuals(replace(run, u=u_own), rows_own, tyre_load_rate_offset(params.to_dict(), speed),
                                i_load, doc.sample_time_s)
    nominal = nominal_band_document(doc)
    band_nominal = None
    if nominal is not None:  # the runtime outputs the band over the box; the nominal one from the same runtime
        band_nominal = np.asarray(run_observer(nominal, cols)[0]["T_hs_band_N_m"], dtype=float)
    return replace(run, load_rate_own_steps=steps, T_hs_band_nominal=band_nominal)


# ---------------------------------------------------------------------------------------------------------------
# pure measurements


def generator_recursion(gen: DetectionData, u: np.ndarray, y_scaled: np.ndarray, z0: np.ndarray,
                        load_rate_offset: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """The certified discrete update of one deviation generator, recomputed: residuals and states per sample.

    .. math::

        \\delta_k = C z_k - \\tilde y_k, \\qquad z_{k+1} = A z_k + B u_k + L(\\tilde y_k - C z_k) + F d_0

    with ``d_0`` the known mean load rate of the tyre model (``runtime.load_rate_offset_N_m_per_s``).

    Returns
    -------
    residual_norm : (N,) array
        ``||delta_k||``.
    z : (N, n_o) array
        ``z_k``, the state the residual at ``k`` is computed from.
    """
    n = y_scaled.shape[0]
    z = np.empty((n, gen.A.shape[0]))
    res = np.empty(n)
    zk = np.asarray(z0, dtype=float).copy()
    Acl = gen.A - gen.L @ gen.C
    offset = gen.F[:, 0] * load_rate_offset
    for k in range(n):
        z[k] = zk
        delta = gen.C @ zk - y_scaled[k]
        res[k] = float(np.linalg.norm(delta))
        zk = Acl @ zk + gen.B @ u[k] + gen.L @ y_scaled[k] + offset
    return res, z


def scaled_noise_norm(y_meas: np.ndarray, y_true: np.ndarray, S_y: np.ndarray) -> np.ndarray:
    """``||S_y^-1 (y_meas - y_true)||`` per sample: the measurement noise in the certificates' scaled units."""
    return np.linalg.norm((y_meas - y_true) / np.diag(S_y), axis=1)


def _continuous_rows(doc: GainDocument, i_load: int) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """{mode: (A row, B row)} of the load state in the gain file's continuous observer models (physical units)."""
    return {label: (m.continuous.A[i_load], m.continuous.B[i_load]) for label, m in doc.modes.items()}


def residual_load_rate(run: SampledRun, rows: dict[str, tuple[np.ndarray, np.ndarray]], d0: float, i_load: int,
                       sample_time_s: float) -> float:
    """``max |d_k|`` of :func:`load_rate_residuals` (0 when no step counts)."""
    d = load_rate_residuals(run, rows, d0, i_load, sample_time_s)
    return float(np.nanmax(d)) if np.any(np.isfinite(d)) else 0.0


def load_rate_residuals(run: SampledRun, rows: dict[str, tuple[np.ndarray, np.ndarray]], d0: float, i_load: int,
                        sample_time_s: float) -> np.ndarray:
    """``|d_k|`` per step ``k -> k + 1`` (NaN where it does not count): the load rate the observer model does not
    explain, along the true trajectory.

    ``d_k = (T_load[k+1] - T_load[k]) / T_s - (a (x_k + x_(k+1)) / 2 + b u_k + d0)`` with ``(a, b)`` the load row of
    the true mode's continuous model; samples whose interval holds a plant switch (or a change of the true mode) are
    left out: there the mismatch between modes and the impact's jump act, which the certificates bound separately.
    """
    x, u, t = run.x_true, run.u, run.t_s
    n = x.shape[0]
    if n < 2:
        return np.zeros(0)
    rate = np.diff(x[:, i_load]) / sample_time_s
    model = np.full(n - 1, np.nan)
    mid = 0.5 * (x[:-1] + x[1:])
    for label, (a, b) in rows.items():
        sel = run.mode_true[:-1] == label
        model[sel] = mid[sel] @ a + u[:-1][sel] @ b + d0
    keep = (run.mode_true[:-1] == run.mode_true[1:]) & np.isfinite(model)
    for ts in run.switch_times_s:
        keep &= ~((t[:-1] <= ts) & (ts < t[1:]))
    return np.where(keep, np.abs(rate - np.where(np.isfinite(model), model, 0.0)), np.nan)


def sampled_rate(values: np.ndarray, sample_time_s: float) -> float:
    """``max |v[k+1] - v[k]| / T_s``: the rate the discrete-time model's held disturbance must cover."""
    if values.size < 2:
        return 0.0
    return float(np.max(np.abs(np.diff(values))) / sample_time_s)


@dataclass(frozen=True)
class _Entry:
    """An entry of the plant into a mode: the start (t = 0) or a true transition."""

    time_s: float
    mode: str
    end_s: float
    start: bool
    index: int | None  # transition number (None for the start)


def _entries(run: SampledRun) -> list[_Entry]:
    times = (0.0, *run.switch_times_s)
    modes = (str(run.mode_true[0]), *run.switch_targets)
    ends = (*run.switch_times_s, run.end_s)
    return [_Entry(float(t), m, float(e), j == 0, None if j == 0 else j - 1)
            for j, (t, m, e) in enumerate(zip(times, modes, ends, strict=True))]


WINDOW_TORQUE_KEYS = {"contact -> traverse": "loss_window_torque_N_m",
                      "traverse -> contact": "entry_window_torque_N_m"}
"""Per transition kind, the envelope's bound on its window of any length, which the records that cover a switch
identified at any time assume (the band, the discrete dwell time); measured up to the runtime's identification, not
from the plant alone."""


def _assume(name: str, measured: float | None, bound: float, how: str, *, at_least: bool = False) -> Assumption:
    """``measured <= bound`` (``at_least``: ``>=``); a missing measurement does not hold."""
    m = _num(measured)
    ok = m is not None and (m >= bound if at_least else m <= bound)
    if measured is not None and math.isinf(float(measured)) and at_least:
        ok, m = True, None  # e.g. fewer than two transitions: no dwell to bound
    return Assumption(name, bool(ok), m, float(bound), how)


def _verdict(promise_kept: bool, assumptions: Sequence[Assumption], judged: bool = True) -> str:
    """``not judged`` when the run could not measure the promise; else ``assumption not met`` when one failed;
    else ``holds`` or ``violated``."""
    if not judged:
        return NOT_JUDGED
    if any(not a.holds for a in assumptions):
        return ASSUMPTION_NOT_MET
    return HOLDS if promise_kept else VIOLATED


def _assumption_note(promise_kept: bool, assumptions: Sequence[Assumption], promise: str, judged: bool = True,
                     why_not_judged: str = "") -> str:
    failed = [a for a in assumptions if not a.holds]
    if not judged:
        unmet = f" (assumptions not met as well: {', '.join(a.name for a in failed)})" if failed else ""
        return f"not judged: {why_not_judged}{unmet}; {promise}"
    if not failed:
        return promise
    names = ", ".join(a.name for a in failed)
    kept = "was kept all the same" if promise_kept else "was not kept (not a violation: an assumption failed)"
    return f"assumption not met: {names}; the promise {kept}: {promise}"


# ---------------------------------------------------------------------------------------------------------------
# verification


class _Evaluation:
    """Shared measurements of one run, from which each record's verdict is made."""

    def __init__(self, doc: GainDocument, run: SampledRun, options: VerifyOptions):
        self.doc, self.run, self.options = doc, run, options
        self.spec = _spec(doc)
        self.Ts = doc.sample_time_s
        self.entries = _entries(run)
        S_x = np.diag(doc.S_x)
        self.zeta = (run.x_true - run.x_hat) / S_x
        self.zeta_norm = np.linalg.norm(self.zeta, axis=1)
        y_s = run.y_meas / np.diag(doc.S_y)
        self.noise_norm = scaled_noise_norm(run.y_meas, run.y_true, doc.S_y)
        d0 = doc.runtime.load_rate_offset_N_m_per_s
        i_load = doc.state_index("T_load_N_m")
        # the total rate (reported), and the model's unknown input d that the certificates bound (the assumption)
        self.load_rate_total = sampled_rate(run.x_true[:, i_load], self.Ts)
        self.load_rate_steps = load_rate_residuals(run, _continuous_rows(doc, i_load), d0, i_load, self.Ts)
        finite = np.isfinite(self.load_rate_steps)
        self.load_rate = float(np.max(self.load_rate_steps[finite])) if np.any(finite) else 0.0
        gaps = np.diff(run.switch_times_s)
        self.min_dwell = float(np.min(gaps)) if gaps.size else math.inf
        self.identification = mx.identify_transitions(run.t_s, run.mode_hat, run.switch_times_s,
                                                      run.switch_targets, run.end_s)
        self.windows = self.window_measurements()
        wrong = self.wrong_mode_torques()
        self.envelope_measured = {**run.envelope_measured, **{
            key: max([w["torque_N_m"] for w in self.windows if w["kind"] == kind] + [wrong[kind]])
            for kind, key in WINDOW_TORQUE_KEYS.items()}}
        # the generators, recomputed from the runtime's matrices (start: measured states at the first
        # measurement, the others at zero, as the runtime starts them)
        self.recomputed: dict[str, np.ndarray] = {}
        self.generator_state: dict[str, np.ndarray] = {}
        self.recursion_diff: dict[str, float] = {}
        x0 = np.zeros(len(doc.state_names))
        for j, name in enumerate(doc.output_names):
            x0[doc.state_index(name)] = run.y_meas[0, j] / S_x[doc.state_index(name)]
        for key, label in GENERATOR_LABEL.items():
            g = doc.modes[label].detection_discrete
            res, z = generator_recursion(g, run.u, y_s, doc.modes[label].W.T @ x0, d0)
            self.recomputed[key], self.generator_state[key] = res, z
            runtime = run.residuals[key]
            self.recursion_diff[key] = float(np.max(np.abs(res - runtime)) / max(1.0, float(np.max(runtime))))
        self.xi = {key: (run.x_true / S_x) @ doc.modes[label].W for key, label in GENERATOR_LABEL.items()}

    # -- common assumptions ---------------------------------------------------------------------------------------

    def envelope(self, keys: Sequence[str]) -> list[Assumption]:
        out = []
        for key in keys:
            if key not in self.spec.envelope:
                continue
            how = {"twist_rate_rad_s": "max |omega_m / i - omega_w| over the simulated truth",
                   "T_hs_jump_N_m": "max of c |omega_m / i - omega_w| at the impacts (entries into contact)",
                   "T_m_ref_N_m": "max |T_m_ref| after the motor's torque limit (the observer's input)",
                   "T_hb_N_m": "max |T_hb| applied to the wheel",
                   "T_hs_loss_rate_N_m_per_s": "max over the losses of contact of |T_hs| at the last sample before "
                                               "the loss, over the time to the loss",
                   "loss_window_torque_N_m": "max over every sample with the observer in contact and the plant in "
                                             "the gap (a loss not yet identified, a wrong entry), and the next, of "
                                             "|k (theta_d - side alpha) + c (omega_m / i - omega_w)| on the "
                                             "observer's flank (the contact law's torque at the plant's motion)",
                   "entry_window_torque_N_m": "max over every sample with the observer in the traverse and the plant "
                                              "in contact (an impact not yet identified, a wrong loss), and the "
                                              "next, of the plant's |T_hs|"
                   }.get(key, f"max |{key}| over the simulated truth")
            out.append(_assume(f"envelope.{key}", self.envelope_measured[key], self.spec.envelope[key], how))
        return out

    def noise(self) -> Assumption:
        return _assume("noise_radius", float(np.max(self.noise_norm)), self.spec.noise_radius,
                       "max over samples of ||S_y^-1 (y_measured - y_true)|| (T_m, omega_m, omega_w; brake-pressure "
                       "noise enters the input and is not covered)")

    def load_rate_assumption(self) -> Assumption:
        return _assume("load_rate_bound_N_m_per_s", self.load_rate, self.spec.load_rate_bound,
                       "max over samples of |d|, the observer model's unknown load rate: (T_load[k+1] - T_load[k]) / "
                       "T_s less the model's load row (the tyre's d_t domega_w/dt - d_t n T_load / (m r^2) + d0, at "
                       "the mean of both samples' states; 0 for the constant-load model) in the true mode; samples "
                       f"with a plant switch inside are the mismatch and jump terms' (total rate "
                       f"{self.load_rate_total:.6g} N m/s)")

    def dwell(self) -> Assumption:
        return _assume("min_dwell_s", self.min_dwell, self.spec.dwell_s,
                       "shortest time between consecutive true transitions", at_least=True)

    def runtime_matches(self, record: CertificateRecord, label: str) -> Assumption:
        """The runtime runs the record's generator: same A, C, gain L and sigma (scaled, observable subspace)."""
        g = self.doc.modes[label].detection_discrete
        data = record.data
        worst = 0.0
        for key, mine in (("A", g.A), ("C", g.C), ("gain", g.L)):
            try:
                stored = np.asarray(data[key], dtype=float).reshape(mine.shape)
            except (KeyError, TypeError, ValueError):
                return Assumption("runtime_runs_record", False, None, 0.0,
                                  f"the record has no usable '{key}' to compare with the runtime's generator")
            worst = max(worst, float(np.max(np.abs(stored - mine))) / max(1.0, float(np.max(np.abs(mine)))))
        compared = "A, C, L"
        if "sigma" in data:  # detection_delay and threshold records state sigma; decay records do not
            sigma_rec = _num(data["sigma"])
            worst = max(worst, abs(sigma_rec - g.sigma) / g.sigma if sigma_rec is not None else math.inf)
            compared = f"A, C, L, sigma (record {sigma_rec:.6g}, runtime {g.sigma:.6g})"
        return Assumption("runtime_runs_record", bool(worst <= self.options.runtime_match_rtol), _num(worst),
                          self.options.runtime_match_rtol,
                          f"largest relative difference of the record's {compared} from the generator the runtime runs")

    # -- windows --------------------------------------------------------------------------------------------------

    def window(self, entry: _Entry) -> np.ndarray:
        return mx.samples_after(self.run.t_s, entry.time_s, self.spec.delta_s, entry.end_s, self.Ts)

    def entry_error_P(self, entry: _Entry, key: str, P: np.ndarray) -> float:
        k0 = min(mx.first_sample_at(self.run.t_s, entry.time_s), self.run.t_s.size - 1)
        e = self.xi[key][k0] - self.generator_state[key][k0]
        return float(np.sqrt(max(e @ P @ e, 0.0)))

    # -- records --------------------------------------------------------------------------------------------------

    def detection_delay(self, record: CertificateRecord) -> CertificateVerdict:
        mode = str(record.mode)
        key = GENERATOR_OF[mode]
        sigma = self.doc.modes[mode].detection_discrete.sigma
        data = record.data
        P = np.asarray(data.get("P"), dtype=float) if "P" in data else None
        Z0 = _num(data.get("Z0_P"))
        residual = self.run.residuals[key]
        entries, worst = [], None
        for entry in (e for e in self.entries if e.mode == mode):
            idx = self.window(entry)
            e0 = self.entry_error_P(entry, key, P) if P is not None else None
            use = not entry.start or (e0 is not None and Z0 is not None and e0 <= Z0)
            r_max = float(np.max(residual[idx])) if idx.size else None
            item = {"time_s": entry.time_s, "entry": "start" if entry.start else "transition",
                    "entry_error_P": e0, "Z0_P": Z0, "window_samples": int(idx.size),
                    "residual_max_after_delta": r_max, "counted": bool(use and idx.size > 0)}
            if entry.index is not None:
                ident = self.identification[entry.index]
                item.update(identified_at_s=ident.identified_at_s, identification_delay_s=ident.delay_s,
                            carried_over=ident.carried_over, wrong_side_samples=ident.wrong_side_samples)
            if not use:
                item["why_not_counted"] = "the start's generator error exceeds Z0_P: Prop. 1 does not apply"
            entries.append(item)
            if item["counted"]:
                worst = r_max if worst is None else max(worst, r_max)
        assumptions = [*self.envelope(("T_m_N_m", "omega_m_rad_s", "twist_rate_rad_s", "T_hs_N_m", "T_load_N_m",
                                       "T_m_ref_N_m", "T_hb_N_m")),
                       self.noise(), self.load_rate_assumption(), self.dwell(), self.runtime_matches(record, mode)]
        counted = sum(1 for e in entries if e["counted"])
        judged = counted > 0
        kept = worst is not None and worst <= sigma
        delays = [e.get("identification_delay_s") for e in entries if e["entry"] == "transition"]
        delay_txt = ", ".join("never" if d is None else f"{1e3 * d:.3f} ms" for d in delays) or "no transitions"
        promise = (f"max residual after Delta = {self.spec.delta_s * 1e3:g} ms: "
                   f"{'n/a' if worst is None else f'{worst:.4g}'} vs sigma {sigma:.4g}; identification delays "
                   f"(estimated mode, not part of Prop. 1): {delay_txt}")
        return CertificateVerdict(
            id=record.id, kind="detection_delay", time=VERIFIED_TIME, mode=mode, certified=True,
            verdict=_verdict(kept, assumptions, judged), measured=_num(worst), bound=sigma,
            assumptions=tuple(assumptions),
            note=_assumption_note(kept, assumptions, promise, judged,
                                  "no entry into the mode with samples after Delta (transitions, and the start when "
                                  "its generator error is within Z0_P)"),
            details={"delta_s": self.spec.delta_s, "entries": entries, "identification_delays_s": delays,
                     "entries_counted": counted,
                     "generator": key, "runtime_residual_recursion_rel_diff": self.recursion_diff[key]},
        )

    def residual_floor(self, record: CertificateRecord) -> CertificateVerdict:
        """threshold records: the generator's residual floor in its own mode after Delta against sigma."""
        mode = str(record.mode)
        key = GENERATOR_OF[mode]
        sigma = self.doc.modes[mode].detection_discrete.sigma
        idx = [self.window(e) for e in self.entries if e.mode == mode]
        idx = np.concatenate(idx) if idx else np.zeros(0, dtype=int)
        p, worst = mx.percentile_and_max(self.run.residuals[key][idx], self.options.residual_percentile)
        floor = _num(self.doc.modes[mode].detection_discrete.noise_floor)
        assumptions = [self.noise(), self.load_rate_assumption(), self.runtime_matches(record, mode)]
        judged = idx.size > 0
        kept = worst is not None and worst <= sigma
        details: dict[str, Any] = {"residual_percentile": self.options.residual_percentile,
                                   "residual_p": p, "residual_max": worst, "certified_noise_floor": floor,
                                   "samples": int(idx.size), "generator": key}
        promise = (f"threshold: sigma above the certified noise floor; residual in its own mode after Delta: "
                   f"p{self.options.residual_percentile:g} {'n/a' if p is None else f'{p:.4g}'}, max "
                   f"{'n/a' if worst is None else f'{worst:.4g}'} vs sigma {sigma:.4g} (certified floor "
                   f"{'n/a' if floor is None else f'{floor:.4g}'})")
        return CertificateVerdict(
            id=record.id, kind=record.kind, time=VERIFIED_TIME, mode=mode, certified=True,
            verdict=_verdict(kept, assumptions, judged), measured=worst, bound=sigma, assumptions=tuple(assumptions),
            note=_assumption_note(kept, assumptions, promise, judged, "no sample in the mode after Delta of an entry"),
            details=details,
        )

    def stay_forcing(self, entry: _Entry, P: np.ndarray, gain: np.ndarray, F: np.ndarray) -> dict[str, float]:
        """The forcing of an error in the P-norm over one stay, from what was measured in it:
        ``W = ||P^1/2 L|| n_max + ||P^1/2 F|| d_max`` with the stay's largest scaled noise norm and unknown load
        rate (the certified ``W_P`` with the measured noise and load rate in place of their bounds)."""
        k0, k_end = mx.first_sample_at(self.run.t_s, entry.time_s), mx.first_sample_at(self.run.t_s, entry.end_s)
        n_max = float(np.max(self.noise_norm[k0:k_end])) if k_end > k0 else 0.0
        d = self.load_rate_steps[k0:max(k0, k_end - 1)]
        d_max = float(np.max(d[np.isfinite(d)])) if np.any(np.isfinite(d)) else 0.0
        return {"noise_max_scaled": n_max, "load_rate_max_N_m_per_s": d_max,
                "W_P": float(bounds.noise_forcing_P_norm(P, gain, n_max, F, d_max))}

    def twin_ratios(self, name: str, P: np.ndarray, select: np.ndarray | None = None,
                    basis: np.ndarray | None = None) -> np.ndarray | None:
        """The step ratios of recursion ``name`` of the run's two observer copies in the P-norm
        (:meth:`~.twin.TwinSteps.ratios`), at the comparable samples in ``select`` (default all); None when the run
        has no copies."""
        twin = self.run.twin
        if twin is None:
            return None
        select = np.ones(twin.mode.size, dtype=bool) if select is None else select
        return twin.ratios(name, P, select, basis)

    def estimator_steps(self, mode: str, loaded: bool) -> np.ndarray | None:
        """The copies' estimator steps in ``mode`` with the steady gain (``loaded``: the loaded gain, blend 1;
        else blend 0), after the entry schedule."""
        twin = self.run.twin
        if twin is None:
            return None
        return (twin.mode == mode) & ~twin.entry & (twin.blend == (1.0 if loaded else 0.0))

    @staticmethod
    def twin_summary(ratios: np.ndarray | None, contraction: float | None, Ts: float) -> dict[str, Any]:
        """The steps' verdict against ``contraction``: judged when there is a step, kept when the largest ratio is
        at most ``r (1 + a) + a`` (``a`` = :data:`~.twin.ROUNDING_ALLOWANCE`, the copies' rounding)."""
        if ratios is None or contraction is None or not 0 < contraction < 1:
            return {"twin_judged": False, "twin_steps": 0 if ratios is None else int(ratios.size)}
        allowed = contraction * (1.0 + ROUNDING_ALLOWANCE) + ROUNDING_ALLOWANCE
        worst = float(np.max(ratios)) if ratios.size else None
        return {"twin_judged": ratios.size > 0, "twin_steps": int(ratios.size), "twin_worst_ratio": worst,
                "twin_median_ratio": float(np.median(ratios)) if ratios.size else None,
                "twin_allowed_ratio": allowed,
                "twin_kept": worst is not None and worst <= allowed,
                "twin_worst_rate_per_s": (-math.log(worst) / Ts if worst is not None and worst > 0 else None)}

    def _decay_verdict(self, record: CertificateRecord, error: np.ndarray, P: np.ndarray, gain: np.ndarray,
                       F: np.ndarray, what: str, assumptions: list[Assumption], first_index: dict[int, int | None],
                       details: dict[str, Any], ratios: np.ndarray | None = None) -> CertificateVerdict:
        """A decay record judged on the run's two observer copies and on the error's fitted decay.

        The copies (``ratios``, :mod:`.twin`): every step of their difference in the record's mode and gain is the
        record's linear step with no forcing, so each step's ratio in the P-norm must be at most the certified
        ``r`` (noise or not). The fit: the per-sample contraction of ``error`` in the P-norm over the stays of the
        record's mode (``first_index``: per stay number, the first sample a fit may start at), where the error is
        above its noise floor ``W / (1 - r)``, the ultimate bound the stay's measured forcing
        (:meth:`stay_forcing`) can sustain. Judged when either can measure; kept when each that measured keeps
        the promise. ``measured`` and ``bound``: the copies' slowest step as a rate against the certified rate
        when the copies measured, else the fit's slowest rate against the rate allowed at the noise floor."""
        o = self.options
        mode = str(record.mode)
        contraction = _num(_datum(record, "contraction"))
        twin = self.twin_summary(ratios, contraction, self.Ts)
        norm = np.sqrt(np.maximum(np.einsum("ij,jk,ik->i", error, P, error), 0.0))
        fits = []
        for j, e in enumerate(self.entries):
            if e.mode != mode or contraction is None or not 0 < contraction < 1:
                continue
            forcing = self.stay_forcing(e, P, gain, F)
            fit = mx.fit_contraction(self.run.t_s, norm, e.time_s, e.end_s, self.Ts, floor_factor=o.decay_floor_factor,
                                     min_samples=o.decay_min_samples, first_index=first_index.get(j),
                                     floor=forcing["W_P"] / (1.0 - contraction))
            if fit is not None:
                fits.append({"entry": "start" if e.start else "transition", **asdict(fit),
                             "long_enough": fit.long_enough, **forcing})
        measured = [f for f in fits if f["long_enough"]]
        fit_judged = bool(measured) and contraction is not None and 0 < contraction < 1
        allowed = None if contraction is None else contraction + (1.0 - contraction) / o.decay_floor_factor
        certified_rate = -math.log(contraction) / self.Ts if contraction and 0 < contraction < 1 else None
        allowed_rate = -math.log(allowed) / self.Ts if allowed is not None and 0 < allowed < 1 else None
        worst_r = max((f["contraction_per_sample"] for f in measured), default=None)
        worst_rate = min((f["rate_per_s"] for f in measured), default=None)
        fit_kept = fit_judged and worst_r is not None and allowed is not None and worst_r <= allowed
        fit_verdict = _verdict(fit_kept, assumptions, fit_judged)
        if twin["twin_judged"]:
            # a matrix property of what runs, measured exactly: only that the runtime runs the record's matrices is
            # assumed; the fit (the plant's error, which needs the noise, the load rate and the plant) is reported
            judged, kept = True, bool(twin.get("twin_kept", False))
            fit_assumptions = [a.to_dict() for a in assumptions]
            assumptions = [a for a in assumptions if a.name == "runtime_runs_record"]
            details.update(plant_independent=True, fit_verdict=fit_verdict, fit_assumptions=fit_assumptions)
        else:
            judged, kept = fit_judged, fit_kept
        fitted = ", ".join(f"{f['rate_per_s']:.4g}/s ({f['samples']} samples from {f['peak_time_s']:.4g} s)"
                           for f in measured) or "none"
        r_text = "n/a" if contraction is None else f"{contraction:.6g}"
        copies = (f"the two observer copies' difference: largest step ratio {twin['twin_worst_ratio']:.6g} over "
                  f"{twin['twin_steps']} steps (median {twin['twin_median_ratio']:.4g}) vs certified r = {r_text} "
                  f"per sample" if twin["twin_judged"] else "the two observer copies: no step in the record's mode "
                                                             "and gain")
        promise = (f"{what} in the record's P-norm: {copies}; fitted rate {fitted} vs certified "
                   f"{'n/a' if certified_rate is None else f'{certified_rate:.4g}'}/s (at least "
                   f"{'n/a' if allowed_rate is None else f'{allowed_rate:.4g}'}/s allowed: r + (1 - r) / "
                   f"{o.decay_floor_factor:g} for the forcing at the noise floor)")
        details.update(certified_contraction=contraction, certified_rate_per_s=certified_rate,
                       allowed_contraction=allowed, allowed_rate_per_s=allowed_rate,
                       fitted_contraction_worst=worst_r, decay_fits=fits, fit_judged=fit_judged,
                       decay_floor_factor=o.decay_floor_factor, decay_min_samples=o.decay_min_samples, **twin)
        why = (f"no step of the two observer copies in the record's mode and gain, and no stay of {mode} long "
               f"enough to measure a decay (at least {o.decay_min_samples} consecutive samples from the error's "
               f"peak above {o.decay_floor_factor:g} x the stay's noise floor W / (1 - r), W the forcing of the "
               f"stay's measured noise and load rate)")
        if twin["twin_judged"]:
            value, bound = twin["twin_worst_rate_per_s"], certified_rate
        else:
            value, bound = worst_rate, allowed_rate
        return CertificateVerdict(
            id=record.id, kind="decay", time=VERIFIED_TIME, mode=mode, certified=True,
            verdict=_verdict(kept, assumptions, judged), measured=_num(value), bound=_num(bound),
            assumptions=tuple(assumptions), note=_assumption_note(kept, assumptions, promise, judged, why),
            details=details,
        )

    def detection_decay(self, record: CertificateRecord) -> CertificateVerdict:
        """decay/detection: the generator's error ``W^T S^-1 x - z`` decays at the certified contraction."""
        mode = str(record.mode)
        key = GENERATOR_OF[mode]
        P = np.asarray(_datum(record, "P"), dtype=float)
        g = self.doc.modes[GENERATOR_LABEL[key]].detection_discrete
        error = self.xi[key] - self.generator_state[key]
        assumptions = [self.noise(), self.load_rate_assumption(), self.runtime_matches(record, mode)]
        return self._decay_verdict(record, error, P, np.asarray(_datum(record, "gain"), dtype=float), g.F,
                                   f"the {key} generator's error", assumptions, {}, {"generator": key},
                                   self.twin_ratios(f"{key}_generator", P))

    def identified_within_delta(self) -> list[Assumption]:
        """Each true transition identified within Delta, and no wrong estimated mode outside those windows."""
        delays = [i.delay_s for i in self.identification]
        missed = sum(1 for d in delays if d is None)
        worst = None if missed else max((d for d in delays if d is not None), default=0.0)
        ident = Assumption(
            "identified_within_delta", bool(missed == 0 and (worst is None or worst <= self.spec.delta_s)),
            _num(worst), self.spec.delta_s,
            f"largest identification delay of the {len(delays)} true transitions"
            + (f" ({missed} never identified)" if missed else ""))
        wrong_s, longest = self.wrong_mode_outside(self.spec.delta_s)
        early = self.options.early_tolerance_samples
        spurious = Assumption("estimated_mode_right_outside_delta", bool(wrong_s == 0), wrong_s, 0.0,
                              f"time with a wrong estimated mode outside [t_j - {early} T_s, t_j + Delta) of the "
                              f"entries (longest stretch {longest * 1e3:.3f} ms)")
        return [ident, spurious]

    def window_assumptions(self) -> list[Assumption]:
        """What the records that cover a switch identified at any time (the band, the discrete dwell time) assume
        of the identification: every transition identified while the plant's new stay still lasts at least the
        ``D - Delta`` a stay counts after its identification, and no wrong estimated mode outside the windows from
        each transition to its identification. The windows' torques (``envelope.loss_window_torque_N_m``,
        ``envelope.entry_window_torque_N_m``) are judged with the envelope."""
        n_left = bounds.right_mode_samples(self.spec.dwell_s, self.spec.delta_s, self.Ts)
        lefts = [w["stay_left_s"] for w in self.windows]
        never = sum(1 for v in lefts if v is None)
        last = self.windows[-1]["stay_left_s"] if self.windows else None
        # the run's last stay may end with the run, not with the plant: only a stay the plant ended is judged
        judged = [v for w, v in zip(self.windows, lefts, strict=True) if v is not None and not w["last"]]
        left = Assumption(
            "stay_left_after_identification_s",
            bool(never == 0 and all(v >= n_left * self.Ts - 1e-12 for v in judged)),
            None if never or not judged else _num(min(judged)), n_left * self.Ts,
            f"shortest time the plant's new stay lasted after the observer identified it, of {len(judged)} "
            f"transitions ending before the run" + (f" ({never} never identified)" if never else "")
            + f"; a stay counts {n_left} samples after its identification (D - Delta)"
            + ("" if last is None else f"; the last, {last * 1e3:.4g} ms to the run's end, is not judged"))
        wrong_s, longest = self.wrong_mode_outside(0.0, until_identified=True)
        early = self.options.early_tolerance_samples
        spurious = Assumption("estimated_mode_right_outside_windows", bool(wrong_s == 0), wrong_s, 0.0,
                              f"time with a wrong estimated mode outside [t_j - {early} T_s, identified) of the "
                              f"transitions (longest stretch {longest * 1e3:.3f} ms)")
        return [left, spurious]

    def window_measurements(self) -> list[dict[str, Any]]:
        """Per transition, what a window of any length assumes, measured from the transition to its
        identification (to the stay's end if never identified): leaving contact, the largest ``|s|``, the contact
        law's torque at the plant's motion on the flank left (``k`` times the lash opened plus ``c`` times its
        opening speed), and the fraction of the lash ``2 alpha`` opened at the identification; entering it, the
        largest ``|T_hs|`` of the plant; and the time the plant's new stay still lasted after the identification
        (``last``: the stay the run ends in)."""
        run, t = self.run, self.run.t_s
        alpha = float(self.doc.parameters.driveline["backlash_half_gap_rad"])
        T_hs = np.abs(run.x_true[:, self.doc.state_index("T_hs_N_m")])
        out = []
        for j, ident in enumerate(self.identification):
            k0 = min(mx.first_sample_at(t, ident.true_time_s), t.size - 1)
            end_s = ident.identified_at_s if ident.identified_at_s is not None else ident.stay_end_s
            k1 = max(min(mx.first_sample_at(t, end_s), t.size - 1), k0)
            row: dict[str, Any] = {
                "time_s": float(ident.true_time_s), "kind": idn.transition_kind(run.switch_sources[j], ident.target),
                "stay_left_s": (None if ident.identified_at_s is None
                                else float(ident.stay_end_s - max(ident.identified_at_s, ident.true_time_s))),
                "last": j == len(self.identification) - 1,
            }
            if ident.target == "traverse":
                side = 1 if run.switch_sources[j] == "positive_contact" else -1
                law = run.contact_law_N_m[:, 1 if side > 0 else 0]
                row["torque_N_m"] = float(np.max(np.abs(law[k0:k1 + 1])))
                row["lash_fraction"] = (None if ident.identified_at_s is None
                                        else float(abs(run.theta_b[k1] - side * alpha) / (2.0 * alpha)))
            else:
                row["torque_N_m"] = float(np.max(T_hs[k0:k1 + 1]))
            out.append(row)
        return out

    def wrong_mode_torques(self) -> dict[str, float]:
        """Over every sample with a wrong estimated mode, and the sample after it (the identification's), the
        windows' torques whatever the cause (a late, an early or a spurious switch): observer in contact and plant
        in the gap, the largest ``|s|`` of the contact law on the observer's flank; observer in the traverse and
        plant in contact, the plant's largest ``|T_hs|`` (0 where there is none)."""
        run = self.run
        hat_contact = np.array([m != "traverse" for m in run.mode_hat], dtype=bool)
        true_contact = np.array([m != "traverse" for m in run.mode_true], dtype=bool)
        T_hs = np.abs(run.x_true[:, self.doc.state_index("T_hs_N_m")])
        n = run.t_s.size
        out = dict.fromkeys(WINDOW_TORQUE_KEYS, 0.0)
        for k in np.flatnonzero(hat_contact & ~true_contact):
            law = run.contact_law_N_m[k:min(k + 2, n), 1 if run.mode_hat[k] == "positive_contact" else 0]
            out["contact -> traverse"] = max(out["contact -> traverse"], float(np.max(np.abs(law))))
        entry = np.flatnonzero(~hat_contact & true_contact)
        if entry.size:
            rows = np.unique(np.concatenate([entry, np.minimum(entry + 1, n - 1)]))
            out["traverse -> contact"] = float(np.max(T_hs[rows]))
        return out

    def wrong_mode_outside(self, delta_s: float, until_identified: bool = False) -> tuple[float, float]:
        """(time with a wrong estimated mode outside ``[t_j - early T_s, t_j + delta_s)`` of the entries, its longest
        stretch) [s]; ``until_identified``: each window lasts until its identification (at least ``delta_s``)."""
        allowed = np.zeros(self.run.t_s.size, dtype=bool)
        steps = math.ceil(delta_s / self.Ts - 1e-9)
        early = self.options.early_tolerance_samples
        identified = {round(i.true_time_s, 12): i.identified_at_s for i in self.identification}
        for e in self.entries:
            k0 = mx.first_sample_at(self.run.t_s, e.time_s)
            k1 = k0 + steps
            end = identified.get(round(e.time_s, 12))
            if until_identified and end is not None:
                k1 = max(k1, mx.first_sample_at(self.run.t_s, end))
            allowed[max(0, k0 - early):k1] = True
        wrong = (self.run.mode_hat != self.run.mode_true) & ~allowed
        return float(np.sum(wrong)) * self.Ts, mx.longest_run(wrong) * self.Ts

    def estimation_fits(self, mode: str | None = None) -> list[dict[str, Any]]:
        fits = []
        for e in self.entries:
            if e.start or (mode is not None and e.mode != mode):
                continue
            fit = mx.fit_decay_rate(self.run.t_s, self.zeta_norm, e.time_s, e.end_s,
                                    self.options.decay_fit_fall_factor)
            fits.append({"entry_s": e.time_s, "mode": e.mode, **(asdict(fit) if fit is not None else {})})
        return fits

    def dwell_time(self, record: CertificateRecord) -> CertificateVerdict:
        data = record.data
        Z = _num(_datum(record, "ultimate_bound"))
        after = self.run.t_s >= self.options.startup_s
        p, worst = mx.percentile_and_max(self.zeta_norm[after], self.options.residual_percentile)
        # every switch identified at any time (the windows bounded by torques); a record from before that is
        # judged by its own assumption, identification within Delta (its re-check fails: a data key is missing)
        any_time = "loss_torque" in record.data
        assumptions = [self.dwell(), *(self.window_assumptions() if any_time else self.identified_within_delta()),
                       *self.envelope(tuple(k for k in self.spec.envelope
                                            if any_time or k not in WINDOW_TORQUE_KEYS.values())),
                       self.noise(), self.load_rate_assumption(), self.estimator_matches(record)]
        judged = worst is not None
        kept = worst is not None and Z is not None and worst <= Z
        fits = self.estimation_fits()
        rates = [f.get("rate_per_s") for f in fits]
        contraction = _num(data.get("contraction"))
        promise = (f"max ||S^-1 (x - x^)|| after {self.options.startup_s:g} s start-up: "
                   f"{'n/a' if worst is None else f'{worst:.4g}'} vs Z {'n/a' if Z is None else f'{Z:.4g}'}; "
                   f"decay after transitions "
                   + (", ".join("n/a" if r is None else f"{r:.4g}/s" for r in rates) or "n/a")
                   + f" (requested {self.spec.convergence_rate_per_s:g}/s, report only)")
        return CertificateVerdict(
            id=record.id, kind="dwell_time", time=VERIFIED_TIME, mode=None, certified=True,
            verdict=_verdict(kept, assumptions, judged), measured=worst, bound=Z, assumptions=tuple(assumptions),
            note=_assumption_note(kept, assumptions, promise, judged,
                                  f"no sample after the {self.options.startup_s:g} s start-up"),
            details={"error_norm_p": p, "error_norm_max": worst,
                     "residual_percentile": self.options.residual_percentile,
                     "error_component_max": dict(zip(self.doc.state_names,
                                                     np.max(np.abs(self.zeta[after]), axis=0).tolist(), strict=True))
                     if np.any(after) else {},
                     "convergence_rate_per_s": self.spec.convergence_rate_per_s,
                     "certified_observer_rate_per_s": (-math.log(contraction) / self.Ts
                                                       if contraction and 0 < contraction < 1 else None),
                     "rho": _num(self.doc.estimation[VERIFIED_TIME].rho),
                     "decay_fits": fits},
        )

    def estimation_decay(self, record: CertificateRecord) -> CertificateVerdict:
        """decay/estimation(_loaded): the observer's error ``W^T S^-1 (x - x^)`` decays at the certified contraction
        once the mode is identified (the fit of each stay starts at the first sample with the right estimated
        mode); the error against the dwell-time bound Z is reported beside it."""
        mode = str(record.mode)
        P = np.asarray(_datum(record, "P"), dtype=float)
        W = np.asarray(_datum(record, "W"), dtype=float)
        Z = _num(self.doc.estimation[VERIFIED_TIME].ultimate_bound)
        sel = (self.run.t_s >= self.options.startup_s) & (self.run.mode_true == mode)
        p, worst = mx.percentile_and_max(self.zeta_norm[sel], self.options.residual_percentile)
        first: dict[int, int | None] = {}
        for j, e in enumerate(self.entries):
            k0, k_end = mx.first_sample_at(self.run.t_s, e.time_s), mx.first_sample_at(self.run.t_s, e.end_s)
            right = np.flatnonzero(self.run.mode_hat[k0:k_end] == e.mode)
            first[j] = k0 + int(right[0]) if right.size else k_end
        assumptions = [self.noise(), self.load_rate_assumption(), self.estimator_matches(record)]
        family = _datum(record, "gain_family")
        details = {"error_norm_p": p, "error_norm_max": worst, "ultimate_bound": Z, "gain_family": family,
                   "note": "the runtime blends the steady and loaded gains by |T_load^| and runs the entry schedule "
                           "after each identified switch: the fit measures the gains in effect"}
        F = W.T @ np.linalg.solve(self.doc.S_x, self.doc.modes[mode].sampled.F)
        # the copies' estimator of the file's own model (the estimator itself when no motor inertia is identified)
        select = self.estimator_steps(mode, family == "estimation_loaded")
        ratios = None if select is None else self.twin_ratios("nominal_estimate", P, select, W)
        return self._decay_verdict(record, self.zeta @ W, P, np.asarray(_datum(record, "gain"), dtype=float), F,
                                   "the continuous-state observer's error", assumptions, first, details, ratios)

    def motor_inertia_decay(self, mode: str) -> CertificateVerdict | None:
        """``motor_inertia/decay/<mode>``: the output estimator, running the model of the identified motor
        inertia, contracts in the section's P by its stored ``r`` per steady sample: each step of the two observer
        copies' difference in that mode, with the steady or the loaded gain, after the entry schedule. None
        without the section's decay or without copies."""
        mi = self.doc.motor_inertia
        twin = self.run.twin
        if mi is None or mi.P is None or mi.contraction is None or twin is None:
            return None
        P = np.asarray(mi.P[mode], dtype=float)
        r = float(mi.contraction[mode])
        select = (twin.mode == mode) & ~twin.entry & np.isin(twin.blend, (0.0, 1.0))
        summary = self.twin_summary(self.twin_ratios("estimate", P, select), r, self.Ts)
        judged, kept = summary["twin_judged"], summary.get("twin_kept", False)
        promise = (f"the output estimator (the identified inertia's model) in motor_inertia.P: largest step ratio "
                   f"of the two observer copies' difference {summary.get('twin_worst_ratio') or float('nan'):.6g} "
                   f"over {summary['twin_steps']} steady steps vs certified r = {r:.6g} per sample")
        assumptions: list[Assumption] = []  # the section and its P: the re-check (motor_inertia/...)
        summary["plant_independent"] = True
        return CertificateVerdict(
            id=f"motor_inertia/decay/{mode}", kind="decay", time=VERIFIED_TIME, mode=mode, certified=True,
            verdict=_verdict(kept, assumptions, judged), measured=_num(summary.get("twin_worst_rate_per_s")),
            bound=-math.log(r) / self.Ts if 0 < r < 1 else None, assumptions=tuple(assumptions),
            note=_assumption_note(kept, assumptions, promise, judged, f"no steady step of the estimator in {mode} "
                                                                      "(after the entry schedule, blend 0 or 1)"),
            details={"certified_contraction": r, **summary},
        )

    def estimator_matches(self, record: CertificateRecord) -> Assumption:
        """The runtime runs the record's estimator: its A, C and gain (steady or loaded) on the record's subspace
        (``A = W A_o W^T``, ``C W = C_o``, ``G = W G_o``); for the dwell-time record every block's, with its entry
        schedule (``G_entry[k] = W entry_gains[k]``)."""
        data = record.data
        worst, what = 0.0, []

        def compare(name: str, runtime: np.ndarray | None, stored: np.ndarray | None) -> None:
            nonlocal worst
            if runtime is None and stored is None:
                return
            if runtime is None or stored is None or runtime.shape != stored.shape:
                worst = math.inf
                what.append(f"{name}: the runtime has {'none' if runtime is None else runtime.shape}, the record "
                            f"{'none' if stored is None else stored.shape}")
                return
            diff = float(np.max(np.abs(runtime - stored))) / max(1.0, float(np.max(np.abs(stored))))
            if diff > self.options.runtime_match_rtol:
                what.append(f"{name} (relative difference {diff:.3g})")
            worst = max(worst, diff)

        def block(label: str, src: dict[str, Any], gain_key: str, runtime_gain: str) -> None:
            nonlocal worst
            est = self.doc.modes[label].estimation_discrete
            W = np.asarray(src["W"], dtype=float)
            compare(f"modes.{label}.estimation_discrete.A", est.A, W @ np.asarray(src["A"], dtype=float) @ W.T)
            compare(f"modes.{label}.estimation_discrete.C", est.C @ W, np.asarray(src["C"], dtype=float))
            G = getattr(est, runtime_gain)
            compare(f"modes.{label}.estimation_discrete.{runtime_gain}", G,
                    W @ np.asarray(src[gain_key], dtype=float) if gain_key in src else None)
            if record.kind == "dwell_time":
                if "loaded_gain" in src or est.G_loaded is not None:
                    compare(f"modes.{label}.estimation_discrete.G_loaded", est.G_loaded,
                            W @ np.asarray(src["loaded_gain"], dtype=float) if "loaded_gain" in src else None)
                stored = [W @ np.asarray(g, dtype=float) for g in src.get("entry_gains", [])]
                runtime = list(est.G_entry or [])
                if len(stored) != len(runtime):
                    worst = math.inf
                    what.append(f"modes.{label}.estimation_discrete.G_entry: the runtime runs {len(runtime)} entry "
                                f"gains, the record certifies {len(stored)}")
                else:
                    for k, (g_rt, g_rec) in enumerate(zip(runtime, stored, strict=True)):
                        compare(f"modes.{label}.estimation_discrete.G_entry[{k}]", g_rt, g_rec)

        try:
            if record.kind == "dwell_time":
                for src in data["blocks"]:
                    block(str(src["mode"]), src, "gain", "G")
            else:
                family = data.get("gain_family")
                block(str(record.mode), data, "gain", "G_loaded" if family == "estimation_loaded" else "G")
        except (KeyError, TypeError, ValueError) as err:
            return Assumption("runtime_runs_record", False, None, self.options.runtime_match_rtol,
                              f"the record's estimator cannot be compared with the runtime's: {err}")
        ok = worst <= self.options.runtime_match_rtol
        how = ("largest relative difference of the runtime's continuous-state observer (A, C, G, G_loaded, G_entry) "
               "from the record's" + ("" if ok else ": " + "; ".join(what)))
        return Assumption("runtime_runs_record", bool(ok), _num(worst), self.options.runtime_match_rtol, how)

    # -- the T_hs error band --------------------------------------------------------------------------------

    def noise_box(self) -> Assumption:
        """Each measured channel's noise within the band's per-channel bound (``noise_sigmas`` std + half a
        quantum)."""
        from hybridcert.certificates.band import channel_noise_bounds

        bounds_ = channel_noise_bounds(self.doc)
        ratios = [float(np.max(np.abs(self.run.y_meas[:, j] - self.run.y_true[:, j]))) / bounds_[name]
                  for j, name in enumerate(self.doc.output_names)] if self.run.t_s.size else [0.0]
        worst = max(ratios)
        return _assume("noise_per_channel", worst, 1.0,
                       "largest over the measured channels of max |y_measured - y_true| over its bound ("
                       + ", ".join(f"{n} {bounds_[n]:.4g}" for n in self.doc.output_names) + ")")

    def stay_age(self) -> np.ndarray:
        """Samples since the estimated mode last changed (the start: age 0 at the first sample)."""
        mode = self.run.mode_hat
        n = mode.size
        age = np.zeros(n, dtype=int)
        for k in range(1, n):
            age[k] = 0 if mode[k] != mode[k - 1] else age[k - 1] + 1
        return age

    def error_band(self) -> CertificateVerdict | None:
        """error_band/discrete: every sample's T_hs error within the nominal band (the runtime's output; with a
        parameter box, the same runtime's output without the box's band), under the band's assumptions (noise per
        channel, load rate, envelope, dwell time, the windows); beside it the certified bound against the largest
        error, and each term against its measured counterpart."""
        eb = self.doc.error_band
        if eb is None:
            return None
        name = ("the runtime's T_hs_band_N_m" if eb.robust is None
                else "the nominal band (the runtime's band output without the parameter box's tables)")
        band = self.run.T_hs_band if self.run.T_hs_band_nominal is None else self.run.T_hs_band_nominal
        return self._band_verdict("error_band/discrete", band, eb.band_N_m, eb.traverse_window_N_m,
                                  eb.terms_N_m, self.load_rate_assumption(), name, {})

    def robust_error_band(self) -> CertificateVerdict | None:
        """error_band/robust: every sample's T_hs error within the band over the parameter box (the runtime's
        ``T_hs_band_N_m`` when the file has a box), for a plant anywhere in the box: the
        same assumptions as the nominal band, the envelope's acceleration and torque-lag keys among them, and the
        load rate that the plant's own model (not the file's) leaves unexplained. That the plant is inside the box
        is one of its preconditions (:func:`apply_preconditions`)."""
        eb = self.doc.error_band
        robust = eb.robust if eb is not None else None
        if robust is None:
            return None
        box = self.doc.parameter_box.box if self.doc.parameter_box is not None else {}
        return self._band_verdict(
            "error_band/robust", self.run.T_hs_band, robust["band_N_m"], float(robust["traverse_window_N_m"]),
            robust["terms_N_m"], self.load_rate_own_assumption(),
            "the runtime's T_hs_band_N_m (the band over the parameter box)",
            {"robust": True, "box": {k: list(v) for k, v in box.items()},
             "parameter_forcing": robust.get("parameter_forcing")})

    def load_rate_own_assumption(self) -> Assumption:
        """The load rate the plant's own model leaves unexplained (its load row and offset) within the bound."""
        steps = self.run.load_rate_own_steps
        finite = np.isfinite(steps) if steps is not None else np.zeros(0, dtype=bool)
        value = float(np.max(steps[finite])) if np.any(finite) else 0.0
        return _assume("load_rate_bound_N_m_per_s", value, self.spec.load_rate_bound,
                       "max over samples of |d| against the plant's own model: (T_load[k+1] - T_load[k]) / T_s less "
                       "the load row and load-rate offset of the model at the plant's parameters (the parameter "
                       "term carries the difference to the gain file's), in the true mode; samples with a plant "
                       "switch inside are the mismatch and jump terms'")

    def _band_verdict(self, record_id: str, band: np.ndarray, tables: dict[str, Sequence[float]],
                      traverse_window: float, t: dict[str, dict[str, float]], load_rate: Assumption,
                      band_name: str, extra_details: dict[str, Any]) -> CertificateVerdict:
        """A band record's verdict: the error against ``band`` at every sample, the certified largest value against
        the largest error after the start-up, and each term against its measured counterpart."""
        run = self.run
        i_hs = self.doc.state_index("T_hs_N_m")
        err = np.abs(run.x_true[:, i_hs] - run.T_hs_hat)
        inside = err <= band
        after = run.t_s >= self.options.startup_s
        certified = max([traverse_window] + [max(v) for v in tables.values()])
        worst = float(np.max(err[after])) if np.any(after) else None
        # any sequence of true and estimated modes: the runtime holds each identified mode for D - Delta, and every
        # wrong-mode sample is a window bounded by its torque (envelope), whatever the identification did
        assumptions = [*self.envelope(tuple(self.spec.envelope)), self.noise_box(), load_rate]
        judged = run.t_s.size > 0
        kept = bool(np.all(inside))
        k_out = int(np.argmax(err - band)) if judged else 0
        age = self.stay_age()
        contact = np.array([m != "traverse" for m in run.mode_hat], dtype=bool)
        table_end = min(len(tables[m]) for m in MODE_LABELS if m != "traverse")
        right = run.mode_hat == run.mode_true
        steady = contact & right & (age >= table_end) & after
        start_stay = (np.arange(run.t_s.size) - age) == 0
        entry = contact & right & (age < table_end) & after & ~start_stay
        traverse = ~contact & after
        clean = run.T_hs_hat_clean
        err_clean = np.abs(run.x_true[:, i_hs] - clean) if clean is not None else None

        def mx_(values: np.ndarray | None, sel: np.ndarray) -> float | None:
            return float(np.max(values[sel])) if values is not None and np.any(sel) else None

        terms = [
            {"term": "noise (steady contact)", "certified_N_m": t["noise"]["contact_steady"],
             "measured_N_m": mx_(np.abs(run.T_hs_hat - clean) if clean is not None else None, steady),
             "measured_how": "max |T_hs^ - T_hs^ on the noise-free measurements| in the right contact mode, after "
                             "the table"},
            {"term": "load rate (steady contact)", "certified_N_m": t["load_rate"]["contact_steady"],
             "measured_N_m": mx_(err_clean if clean is not None else err, steady),
             "measured_how": "max |T_hs - T_hs^| without noise in the right contact mode, after the table"},
            *([{"term": "load rate and parameter error (steady contact)",
                "certified_N_m": t["load_rate"]["contact_steady"] + t["parameter"]["contact_steady"],
                "measured_N_m": mx_(err_clean if clean is not None else err, steady),
                "measured_how": "max |T_hs - T_hs^| without noise in the right contact mode, after the table (the "
                                "plant's parameters anywhere in the box)"}] if "parameter" in t else []),
            {"term": "mismatch and impact (contact entry)",
             "certified_N_m": max(tables["positive_contact"]),
             "measured_N_m": mx_(err, entry),
             "measured_how": "max |T_hs - T_hs^| in the right contact mode within the table's ages after an "
                             "identified entry"},
            {"term": "traverse window (plant at the flank, not yet identified)",
             "certified_N_m": traverse_window, "measured_N_m": mx_(err, traverse),
             "measured_how": "max |T_hs - T_hs^| while the observer is in the traverse"},
        ]
        for row in terms:
            m = row["measured_N_m"]
            row["ratio"] = (row["certified_N_m"] / m) if m else None
        details = {
            "bounds": {"T_hs_error_N_m": {"certified": certified, "measured_max": worst,
                                          "ratio": (certified / worst) if worst else None}},
            "coverage": {"band_fraction_inside": float(np.mean(inside)) if judged else None,
                         **self.std_coverage()},
            "terms": terms,
            "certified_terms_N_m": t,
            "first_outside_s": None if kept or not judged else float(run.t_s[k_out]),
            **extra_details,
        }
        promise = (f"|T_hs - T_hs^| within {band_name} at every sample: "
                   f"{float(np.mean(inside)) * 100 if judged else 0:.3f} % inside"
                   + ("" if kept or not judged else
                      f", first outside at {run.t_s[k_out]:.4f} s ({err[k_out]:.4g} > {band[k_out]:.4g} N m)")
                   + f"; certified {certified:.4g} N m against the largest error "
                   + ("n/a" if worst is None else f"{worst:.4g} N m after the start-up"))
        return CertificateVerdict(
            id=record_id, kind="error_band", time=VERIFIED_TIME, mode=None, certified=True,
            verdict=_verdict(kept, assumptions, judged), measured=worst, bound=certified,
            assumptions=tuple(assumptions), note=_assumption_note(kept, assumptions, promise, judged, "no sample"),
            details=details)

    def std_coverage(self) -> dict[str, Any]:
        """The T_hs standard deviation's calibration in this run: the fraction of samples within 3 std, the
        median 3-std half-width and the 99.7th percentile of |error| (after the start-up)."""
        run = self.run
        i_hs = self.doc.state_index("T_hs_N_m")
        err = np.abs(run.x_true[:, i_hs] - run.T_hs_hat)
        std = run.T_hs_std
        after = run.t_s >= self.options.startup_s
        if not np.any(after) or not np.all(np.isfinite(std)):
            return {"std3_fraction_inside": None, "std3_median_N_m": None, "abs_error_p99_7_N_m": None}
        return {"std3_fraction_inside": float(np.mean(err[after] <= 3.0 * std[after])),
                "std3_median_N_m": float(np.median(3.0 * std[after])),
                "abs_error_p99_7_N_m": float(np.percentile(err[after], 99.7))}

    # -- mode identification ------------------------------------------------------------------------------

    def _mechanism(self, events: dict[int, dict[str, Any]], identified_at_s: float | None) -> str | None:
        """The mechanism of the runtime's switch at the sample a transition was identified (None: not identified
        or no record of the switch, e.g. a carried-over mode)."""
        if identified_at_s is None:
            return None
        k = mx.first_sample_at(self.run.t_s, identified_at_s)
        for j in (k, k - 1, k + 1):
            if j in events:
                return str(events[j]["mechanism"])
        return None

    def progress_at_identification(self, ident: Any, T_hs: np.ndarray, rel_speed: np.ndarray) -> dict[str, Any]:
        """How far the plant had gone into its new mode when the observer identified it: the relative speed
        ``|omega_m / i - omega_w|`` at the transition, and leaving contact the lash opened since (``|theta_b|``
        moved from the flank; ``k`` times it is the shaft torque the contact model still expects), entering it
        the ``|T_hs|`` the traverse model leaves out. What a wrong-mode window costs scales with these, not with
        its length: a slow crossing identified late has opened the lash little."""
        t = self.run.t_s
        k0 = min(mx.first_sample_at(t, ident.true_time_s), t.size - 1)
        out: dict[str, Any] = {"relative_speed_at_transition_rad_s": float(abs(rel_speed[k0]))}
        k_id = None if ident.identified_at_s is None else min(mx.first_sample_at(t, ident.identified_at_s),
                                                               t.size - 1)
        if ident.target == "traverse":
            opened = None if k_id is None else float(abs(self.run.theta_b[k_id] - self.run.theta_b[k0]))
            out["lash_opened_at_identification_rad"] = opened
            out["lash_opened_torque_equivalent_N_m"] = (None if opened is None else
                                                         opened * self.doc.runtime.half_shaft_stiffness_N_m_per_rad)
        else:
            out["T_hs_at_identification_N_m"] = None if k_id is None else float(abs(T_hs[k_id]))
        return out

    def identification_summary(self, transitions: list[dict[str, Any]]) -> dict[str, Any]:
        """Per transition kind: the mechanisms that identified it, the delays against Delta and what covers it; per
        generator: the residual threshold for one false alarm per hour under the sensor noise beside the
        certified sigma, and how often the generator's residual is above it in its own mode (false alarms) and
        in the other mode (what the residual bank could decide)."""
        per_kind: dict[str, Any] = {}
        for kind in idn.TRANSITION_KINDS:
            rows = [t for t in transitions if t["kind"] == kind]
            delays = [t["identification_delay_s"] for t in rows]
            per_kind[kind] = {
                "transitions": len(rows),
                "mechanisms": dict(Counter(str(t["mechanism"]) for t in rows)),
                "delays_s": delays,
                "max_delay_s": max((d for d in delays if d is not None), default=None),
                "detection_delay_s": self.spec.delta_s,
                **_largest(rows, ("lash_opened_at_identification_rad", "lash_opened_torque_equivalent_N_m",
                                  "T_hs_at_identification_N_m", "relative_speed_at_transition_rad_s")),
                "covered_by": idn.COVERAGE[kind],
            }
        for kind, key in WINDOW_TORQUE_KEYS.items():
            rows = [w for w in self.windows if w["kind"] == kind]
            lefts = [w["stay_left_s"] for w in rows if w["stay_left_s"] is not None and not w["last"]]
            per_kind[kind].update({
                "max_window_torque_N_m": max((w["torque_N_m"] for w in rows), default=None),
                key: float(self.spec.envelope[key]),
                "min_stay_left_after_identification_s": min(lefts, default=None), "windows": rows})
        thresholds = idn.generator_thresholds(self.doc)
        residual_bank: dict[str, Any] = {}
        t_after = self.run.t_s >= self.options.startup_s
        for key, th in thresholds.items():
            own_mode = np.array([(m == "traverse") == (key == "traverse") for m in self.run.mode_true])
            settled = np.zeros(self.run.t_s.size, dtype=bool)
            for e in self.entries:
                settled[self.window(e)] = True
            r = self.run.residuals[key]
            own, other = own_mode & settled & t_after, ~own_mode & settled
            residual_bank[key] = {
                **th,
                "own_mode_fraction_above": float(np.mean(r[own] > th["threshold"])) if np.any(own) else None,
                "own_mode_max": float(np.max(r[own])) if np.any(own) else None,
                "other_mode_fraction_above": float(np.mean(r[other] > th["threshold"])) if np.any(other) else None,
                "other_mode_max": float(np.max(r[other])) if np.any(other) else None,
            }
        return {"per_kind": per_kind, "residual_bank": residual_bank,
                "note": ("the residual indicators use the certified sigma; 'threshold' is what one false alarm per "
                         "hour needs under the Gaussian sensor noise (Chernoff bound), 'other_mode_fraction_above' "
                         "how often the generator's residual would then flag the other mode after Delta")}

    def distinguishability(self, mode: str) -> CertificateVerdict:
        wrong_key = WRONG_GENERATOR_OF[mode]
        sigma = self.doc.modes[GENERATOR_LABEL[wrong_key]].detection_discrete.sigma
        residual = self.run.residuals[wrong_key]
        per_entry, above_total, n_total = [], 0, 0
        for e in (e for e in self.entries if e.mode == mode):
            idx = self.window(e)
            above = residual[idx] > sigma
            first = float(self.run.t_s[idx[np.argmax(above)]] - e.time_s) if np.any(above) else None
            per_entry.append({"time_s": e.time_s, "samples": int(idx.size),
                              "fraction_above": float(np.mean(above)) if idx.size else None,
                              "first_above_after_entry_s": first,
                              "wrong_residual_min": float(np.min(residual[idx])) if idx.size else None,
                              "wrong_residual_max": float(np.max(residual[idx])) if idx.size else None})
            above_total += int(np.sum(above))
            n_total += int(idx.size)
        fraction = above_total / n_total if n_total else None
        kept = fraction is not None and fraction == 1.0
        verdict = (HOLDS if kept else VIOLATED) if n_total else NOT_JUDGED
        assumptions: tuple[Assumption, ...] = ()
        side = (" The two contact modes share one generator: residuals cannot tell them apart, the automaton "
                "chooses the side (docs/design.md §4.2).") if mode != "traverse" else ""
        note = (f"not certified (docs/design.md §4.6): the {wrong_key} generator's residual is above its sigma "
                f"{sigma:.4g} "
                f"on {'n/a' if fraction is None else f'{100 * fraction:.1f} %'} of the samples after Delta.{side}")
        return CertificateVerdict(
            id=f"distinguishability/{VERIFIED_TIME}/{mode}", kind="distinguishability", time=VERIFIED_TIME,
            mode=mode, certified=False, verdict=verdict, measured=_num(fraction), bound=1.0,
            assumptions=assumptions, note=note,
            details={"wrong_generator": wrong_key, "sigma": sigma, "entries": per_entry},
        )

    # -- metrics --------------------------------------------------------------------------------------------------

    def metrics(self) -> tuple[dict[str, Any], list[dict[str, Any]]]:
        run, o = self.run, self.options
        i_hs = self.doc.state_names.index("T_hs_N_m")
        T_hs = run.x_true[:, i_hs]
        err = run.T_hs_hat - T_hs
        peak = float(np.max(np.abs(T_hs)))
        excluded = mx.excluded_mask(run.t_s, o.startup_s, run.switch_times_s, o.settle_s)
        kept = ~excluded
        if np.any(kept):
            k_max = int(np.flatnonzero(kept)[np.argmax(np.abs(err[kept]))])
            max_err = float(abs(err[k_max]))
            rms = float(np.sqrt(np.mean(err[kept] ** 2)))
            theta_err = float(np.max(np.abs(run.theta_b_hat[kept] - run.theta_b[kept])))
        else:
            k_max, max_err, rms, theta_err = None, None, None, None
        threshold = o.convergence_fraction_of_peak * peak
        transitions, conv = [], []
        events = {int(e["sample"]): e for e in run.switch_events}
        i_wm, i_ww = self.doc.state_names.index("omega_m_rad_s"), self.doc.state_names.index("omega_w_rad_s")
        rel_speed = run.x_true[:, i_wm] / self.doc.runtime.gear_ratio - run.x_true[:, i_ww]
        for j, ident in enumerate(self.identification):
            c = mx.convergence_time(run.t_s, err, ident.true_time_s, ident.stay_end_s, threshold)
            conv.append(c)
            fit = mx.fit_decay_rate(run.t_s, self.zeta_norm, ident.true_time_s, ident.stay_end_s,
                                    o.decay_fit_fall_factor)
            transitions.append({
                "time_s": ident.true_time_s, "source": run.switch_sources[j], "target": ident.target,
                "stay_end_s": ident.stay_end_s, "identified_at_s": ident.identified_at_s,
                "identification_delay_s": ident.delay_s, "early": ident.early, "carried_over": ident.carried_over,
                "wrong_side_samples": ident.wrong_side_samples, "T_hs_convergence_time_s": c,
                "estimation_error_decay_rate_per_s": None if fit is None else fit.rate_per_s,
                "kind": idn.transition_kind(run.switch_sources[j], ident.target),
                "mechanism": self._mechanism(events, ident.identified_at_s),
                "covered_by": idn.COVERAGE[idn.transition_kind(run.switch_sources[j], ident.target)],
                **self.progress_at_identification(ident, T_hs, rel_speed),
            })
        worst_conv = None if any(c is None for c in conv) else max(conv, default=None)
        after = run.t_s >= o.startup_s
        metrics = {
            "T_hs_max_error_fraction_of_peak": None if max_err is None or peak == 0 else max_err / peak,
            "T_hs_max_error_N_m": max_err,
            "T_hs_max_error_time_s": None if k_max is None else float(run.t_s[k_max]),
            "T_hs_peak_N_m": peak,
            "T_hs_rms_error_N_m": rms,
            "theta_b_max_error_rad": theta_err,
            "convergence_time_s": worst_conv,
            "convergence_times_s": conv,
            "convergence_threshold_N_m": threshold,
            "detection_delays_s": [i.delay_s for i in self.identification],
            "mode_sequence_true": mx.collapse(run.mode_true),
            "mode_sequence_estimated": mx.collapse(run.mode_hat),
            "estimation_error_max_scaled": float(np.max(self.zeta_norm[after])) if np.any(after) else None,
            "noise_norm_max_scaled": float(np.max(self.noise_norm)),
            "load_rate_max_N_m_per_s": self.load_rate_total,
            "load_rate_unknown_max_N_m_per_s": self.load_rate,
            "min_dwell_s": self.min_dwell if math.isfinite(self.min_dwell) else None,
            "envelope_measured": dict(self.envelope_measured),
            "identification": self.identification_summary(transitions),
            "excluded_windows": {
                "startup_s": [0.0, o.startup_s],
                "after_each_true_transition_s": o.settle_s,
                "note": ("T_hs and theta_b errors exclude [0, startup_s) and [t_j, t_j + settle_s) after every true "
                         "transition t_j; convergence_time_s is the worst over transitions (None if any stay ended "
                         "before |T_hs error| settled below the threshold)"),
                "excluded_samples": int(np.sum(excluded)),
            },
        }
        return metrics, transitions


def _largest(rows: Sequence[dict[str, Any]], keys: Sequence[str]) -> dict[str, float | None]:
    """``max_<key>`` over the rows that have ``key`` (None when a row has it as None, or none has it)."""
    out: dict[str, float | None] = {}
    for key in keys:
        values = [r[key] for r in rows if key in r]
        if values:
            out[f"max_{key}"] = None if any(v is None for v in values) else max(values)
    return out


def _datum(record: CertificateRecord, key: str) -> Any:
    """A field of the record's kind-specific ``data``; a missing one is a :class:`GainFileError` naming it."""
    try:
        return record.data[key]
    except KeyError:
        raise GainFileError(f"gain file: certificate {record.id}: data.{key}: missing") from None


def _judge_decay(ev: _Evaluation, record: CertificateRecord) -> CertificateVerdict:
    """A decay record: of a deviation generator or of the continuous-state observer, as the record's
    ``data.gain_family`` says; both judged by the fitted decay of the error in the record's P-norm."""
    family = _datum(record, "gain_family")
    if family == "detection":
        return ev.detection_decay(record)
    if family in ("estimation", "estimation_loaded"):
        return ev.estimation_decay(record)
    raise GainFileError(f"gain file: certificate {record.id}: data.gain_family: expected detection, estimation or "
                        f"estimation_loaded, got {family!r}")


Judge = Callable[[_Evaluation, CertificateRecord], CertificateVerdict]

JUDGES: dict[str, Judge] = {
    "detection_delay": _Evaluation.detection_delay,
    "threshold": _Evaluation.residual_floor,
    "decay": _judge_decay,
    "dwell_time": _Evaluation.dwell_time,
}
"""The verdict of each record kind that a simulation can judge (other kinds are listed as not verified)."""
JUDGES_DEFAULT: dict[str, Judge] = dict(JUDGES)
"""The registry as shipped (a test that replaces a judge in :data:`JUDGES` can still call the original)."""


def evaluate(doc: GainDocument, run: SampledRun, options: VerifyOptions | None = None
             ) -> tuple[tuple[CertificateVerdict, ...], tuple[dict[str, str], ...], tuple[dict[str, Any], ...],
                        dict[str, Any], dict[str, float]]:
    """The verdicts on every record of ``doc`` for one sampled run (no simulation here).

    Each record of the discrete-time family is judged by :data:`JUDGES` of its kind.

    Parameters
    ----------
    doc : GainDocument
        The gain file.
    run : SampledRun
        The run (:func:`sample_run`).
    options : VerifyOptions, optional
        Settings (default :class:`VerifyOptions`).

    Returns
    -------
    certificates, not_verified, transitions, metrics, recursion_diff
        The verdicts (records of the discrete-time family, then one ``distinguishability`` entry per mode), the
        records not verified with the reason, the per-transition table, the metrics, and the relative difference
        between the runtime's residuals and the recomputed generator recursion.
    """
    options = options or VerifyOptions()
    ev = _Evaluation(doc, run, options)
    verdicts: list[CertificateVerdict] = []
    skipped: list[dict[str, str]] = []
    for record in doc.certificates:
        judge = JUDGES.get(record.kind)
        if record.time != VERIFIED_TIME:
            skipped.append({"id": record.id, "reason": f"{record.time}-time design: the runtime observer runs the "
                                                       f"{VERIFIED_TIME}-time family"})
        elif record.mode is not None and record.mode not in GENERATOR_OF:
            skipped.append({"id": record.id, "reason": f"unknown mode '{record.mode}'"})
        elif judge is None:
            skipped.append({"id": record.id, "reason": f"kind '{record.kind}' has nothing to simulate"})
        else:
            verdicts.append(judge(ev, record))
    for label in MODE_LABELS:
        inertia = ev.motor_inertia_decay(label)
        if inertia is not None:
            verdicts.append(inertia)
    band = ev.error_band()
    if band is not None:
        verdicts.append(band)
    robust = ev.robust_error_band()
    if robust is not None:
        verdicts.append(robust)
    for label in MODE_LABELS:
        verdicts.append(ev.distinguishability(label))
    metrics, transitions = ev.metrics()
    if band is not None:
        metrics["bounds"] = band.details["bounds"]
        metrics["coverage"] = band.details["coverage"]
    if robust is not None:
        metrics["robust_bounds"] = robust.details["bounds"]
    return tuple(verdicts), tuple(skipped), tuple(transitions), metrics, dict(ev.recursion_diff)


@dataclass(frozen=True)
class Preconditions:
    """What must hold before a record's measurements mean anything, found before judging.

    Attributes
    ----------
    record_failures
        {record id: (lhs, rhs, note)} of the records whose numpy re-check fails.
    global_failures
        The failed checks that are no single record's (model and runtime consistency against the simulated
        plant's parameters, the record set), each ``{"id", "lhs", "rhs", "note"}``, plus the runtime constants
        that are not the plant's.
    parameter_differences
        :func:`parameter_differences` of the plant from the gain file.
    checks_run
        How many check results there were (the re-check's and the runtime constants').
    """

    record_failures: dict[str, tuple[float, float, str]]
    global_failures: tuple[dict[str, Any], ...]
    parameter_differences: tuple[dict[str, Any], ...]
    checks_run: int

    def to_dict(self) -> dict[str, Any]:
        return {"recheck": "hybridcert.certificates.check.check_gain_file(gain file, parameters=the plant's)",
                "checks_run": self.checks_run,
                "record_failures": [{"id": k, "lhs": v[0], "rhs": v[1], "note": v[2]}
                                    for k, v in self.record_failures.items()],
                "global_failures": list(self.global_failures),
                "plant_parameter_differences": list(self.parameter_differences)}


def preconditions(doc: GainDocument, params: PowertrainParams, options: VerifyOptions | None = None
                  ) -> Preconditions:
    """Re-check the gain file against the simulated plant before judging (:class:`Preconditions`).

    Parameters
    ----------
    doc : GainDocument
        The gain file the runtime runs.
    params : PowertrainParams
        The simulated plant's parameters (``parameters`` of the re-check).
    options : VerifyOptions, optional
        Tolerances (``runtime_match_rtol``, ``parameter_rtol``).

    Returns
    -------
    Preconditions
    """
    from hybridcert.certificates.check import check_gain_file

    options = options or VerifyOptions()
    record_ids = {r.id for r in doc.certificates} | ({"error_band/discrete"} if doc.error_band is not None else set())
    if doc.error_band is not None and doc.error_band.robust is not None:
        record_ids.add("error_band/robust")
    if doc.motor_inertia is not None and doc.motor_inertia.P is not None:  # judged as verdicts of their own
        record_ids |= {f"motor_inertia/decay/{label}" for label in doc.motor_inertia.P}
    record_failures: dict[str, tuple[float, float, str]] = {}
    global_failures: list[dict[str, Any]] = []
    try:
        results = check_gain_file(doc, params.to_dict())
    except Exception as err:  # a re-check that cannot run is a failed precondition, not a crash of verify
        results = []
        global_failures.append({"id": "recheck", "lhs": None, "rhs": None,
                                "note": f"the numpy re-check could not run: {err.__class__.__name__}: {err}"})
    for c in results:
        if c.holds:
            continue
        if c.id in record_ids:
            record_failures[c.id] = (_num(c.lhs), _num(c.rhs), c.note)
        else:
            global_failures.append({"id": c.id, "lhs": _num(c.lhs), "rhs": _num(c.rhs), "note": c.note})
    constants = runtime_constant_differences(doc, params, options.runtime_match_rtol)
    for d in constants:
        global_failures.append({"id": f"runtime_constants/{d['name']}", "lhs": _num(abs(d["relative"] or math.inf)),
                                "rhs": options.runtime_match_rtol,
                                "note": f"{d['name']} = {d['runtime']:.6g} in the gain file, the simulated plant's "
                                        f"parameters give {d['plant']:.6g}"})
    diffs = parameter_differences(doc, params, options.parameter_rtol)
    return Preconditions(record_failures, tuple(global_failures), tuple(diffs), len(results) + 5)


def apply_preconditions(verdict: CertificateVerdict, pre: Preconditions,
                        options: VerifyOptions | None = None) -> CertificateVerdict:
    """The verdict with the preconditions as assumptions: ``assumption not met`` when one fails.

    The measured value, bound and the judge's own assumptions are kept; the judge's verdict goes to
    ``details["measured_verdict"]`` and stays at the end of the note. Measured-only entries are returned as they are.
    ``plant_parameters_in_box`` holds when every parameter in which the plant differs from the gain file's is inside
    the file's parameter box (the re-check's ``parameter_box/parameters``, which is not counted among the
    consistency checks); ``plant_parameters_equal_gain_file`` keeps its meaning. A verdict on the observer alone
    (``details["plant_independent"]``: a decay record measured on the two observer copies) assumes only the
    re-check and the gain file's consistency with itself (:func:`_plant_independent`).
    """
    if not verdict.certified:
        return verdict
    options = options or VerifyOptions()
    failure = pre.record_failures.get(verdict.id)
    extra = [Assumption("recheck", failure is None, None if failure is None else failure[0],
                        None if failure is None else failure[1],
                        "hybridcert check recomputes the record from the same gain file"
                        + ("" if failure is None else f": {failure[2]}"))]
    if verdict.details.get("plant_independent"):
        return _plant_independent(verdict, failure, extra, pre)
    if verdict.details.get("robust"):
        return _within_box(verdict, failure, extra, pre)
    consistency = tuple(f for f in pre.global_failures if f["id"] != "parameter_box/parameters")
    failed_ids = ", ".join(f["id"] for f in consistency)
    extra.append(Assumption(
        "model_and_runtime_consistency", not consistency, len(consistency), 0,
        "checks of the gain file's models, runtime arrays and constants against the simulated plant's parameters "
        "that are no single record's" + ("; failed: " + "; ".join(f"{f['id']}: {f['note']}"
                                                                     for f in consistency)
                                         if consistency else "")))
    diffs = pre.parameter_differences
    worst = max((abs(d["relative"]) if d["relative"] is not None else math.inf for d in diffs), default=0.0)
    extra.append(Assumption(
        "plant_parameters_equal_gain_file", not diffs, _num(worst), options.parameter_rtol,
        "largest relative difference of the simulated plant's parameters from the gain file's (the certificates are "
        "for the gain file's parameters only)" + (f": {_differences_text(diffs)}" if diffs else "")))
    box, outside = _in_box(pre)
    extra.append(box)
    failed = [a for a in extra if not a.holds]
    if not failed:
        return CertificateVerdict(**{**verdict.__dict__, "assumptions": (*verdict.assumptions, *extra)})
    reasons = []
    if failure is not None:
        reasons.append(f"the re-check of this record fails: {failure[2]}")
    if consistency:
        reasons.append(f"the gain file is not consistent with the simulated plant or its runtime ({failed_ids})")
    if diffs:
        reasons.append(f"plant parameters differ from the gain file's: {_differences_text(diffs)}")
    if not box.holds:
        reasons.append(f"parameter {outside} outside the certified box")
    note = (f"assumption not met ({'; '.join(reasons)}); measured, for information: {verdict.verdict}: "
            f"{verdict.note}")
    details = {**verdict.details, "measured_verdict": verdict.verdict}
    return CertificateVerdict(**{**verdict.__dict__, "verdict": ASSUMPTION_NOT_MET,
                                 "assumptions": (*verdict.assumptions, *extra), "note": note, "details": details})


def is_plant_check(check_id: str) -> bool:
    """Whether a re-check compares the gain file with the simulated plant's parameters (the models' closed form,
    the runtime constants, the parameter box), rather than the file with itself."""
    if check_id.startswith("model_consistency/sampled/"):
        return False
    return check_id.startswith(("model_consistency/", "runtime_constants/", "parameter_box/parameters"))


def _plant_independent(verdict: CertificateVerdict, failure: tuple[float, float, str] | None,
                       extra: list[Assumption], pre: Preconditions,
                       plant_note: str = "the plant's parameters do not enter a property of the observer alone",
                       more_reasons: Sequence[str] = ()) -> CertificateVerdict:
    """A verdict on a property of the observer alone (a decay record measured on the two observer copies): the
    re-check of the record and the gain file's consistency with itself are assumed; the plant's parameters are not
    (they do not enter). When the plant is the gain file's own, every failed check is the file's with itself; when
    it is another, the checks against its parameters (:func:`is_plant_check`) are left out."""
    internal = tuple(f for f in pre.global_failures
                     if not (pre.parameter_differences and is_plant_check(str(f["id"]))))
    extra.append(Assumption(
        "gain_file_consistency", not internal, len(internal), 0,
        f"checks of the gain file against itself (its sampled models, runtime arrays, record set); {plant_note}"
        + ("; failed: " + "; ".join(
            f"{f['id']}: {f['note']}" for f in internal) if internal else "")))
    failed = [a for a in extra if not a.holds]
    if not failed:
        return CertificateVerdict(**{**verdict.__dict__, "assumptions": (*verdict.assumptions, *extra)})
    reasons = ([f"the re-check of this record fails: {failure[2]}"] if failure is not None else []) + (
        [f"the gain file is not consistent with itself ({', '.join(str(f['id']) for f in internal)})"]
        if internal else []) + list(more_reasons)
    note = (f"assumption not met ({'; '.join(reasons)}); measured, for information: {verdict.verdict}: "
            f"{verdict.note}")
    return CertificateVerdict(**{**verdict.__dict__, "verdict": ASSUMPTION_NOT_MET,
                                 "assumptions": (*verdict.assumptions, *extra), "note": note,
                                 "details": {**verdict.details, "measured_verdict": verdict.verdict}})


def _within_box(verdict: CertificateVerdict, failure: tuple[float, float, str] | None, extra: list[Assumption],
                pre: Preconditions) -> CertificateVerdict:
    """A verdict for a plant anywhere in the gain file's parameter box (``details["robust"]``): the re-check of the
    record, the gain file's consistency with itself (the checks against the plant's parameters are left out: the
    box is what covers them) and the plant inside the box (``parameter_box/parameters``, a parameter the box does
    not hold is outside) are assumed."""
    box, outside = _in_box(pre)
    extra.append(box)
    return _plant_independent(verdict, failure, extra, pre, "the plant's parameters enter through the box",
                              [] if box.holds else [f"parameter {outside} outside the certified box"])


def _in_box(pre: Preconditions) -> tuple[Assumption, str]:
    """``plant_parameters_in_box``: whether the plant is inside the gain file's parameter box (the re-check's
    ``parameter_box/parameters``; when the re-check did not run, only the file's own parameters are), and the text
    naming what is outside."""
    box_failure = next((f for f in pre.global_failures if f["id"] == "parameter_box/parameters"), None)
    box_unknown = any(f["id"] == "recheck" for f in pre.global_failures)
    in_box = (not pre.parameter_differences) if box_unknown else box_failure is None
    outside = (box_failure["note"].split("outside the certified box: ", 1)[-1] if box_failure is not None
               else _differences_text(pre.parameter_differences))
    return Assumption(
        "plant_parameters_in_box", in_box, None if box_failure is None else box_failure["lhs"],
        None if box_failure is None else box_failure["rhs"],
        "largest |p - center| / half-width over the parameters in which the simulated plant differs from the gain "
        "file's, against 1 (the gain file's parameter_box; a parameter the box does not hold is outside)"
        + ("" if in_box else f": {outside}")), outside


def observer_gains_for(gain_doc: GainDocument | dict[str, Any], params: PowertrainParams) -> GainDocument:
    """The typed gain file, checked against the sensors' sample time of ``params``.

    Parameters
    ----------
    gain_doc : GainDocument or dict
        The gain file (a plain mapping is read through the schema).
    params : PowertrainParams
        The plant whose sensors feed the observer.

    Returns
    -------
    GainDocument

    Raises
    ------
    GainFileError
        A mapping that is not a valid gain file.
    HybridcertInputError
        The sample times differ.
    """
    doc = as_gain_document(gain_doc)
    Ts = params.sensors.sample_time_s
    if abs(doc.sample_time_s - Ts) > 1e-12 * Ts:
        raise HybridcertInputError(f"gain file sample time {doc.sample_time_s:g} s differs from the sensor sample "
                                   f"time {Ts:g} s of the plant parameters")
    return doc


def verify(gain_doc: GainDocument | dict[str, Any], params: PowertrainParams, scenario: Scenario, *, noise: bool,
           seed: int, settle_s: float = 0.015, options: VerifyOptions | None = None,
           plant: Plant | None = None, engine: str = "numpy") -> VerificationResult:
    """Simulate ``scenario`` on ``params``, measure it, run the gain file's observer, and judge every certificate.

    Parameters
    ----------
    gain_doc
        The gain file (:func:`~hybridcert.observer.gainfile.read_gain_document`; a plain mapping is read through
        the schema).
    params
        The plant to simulate (the gain file's own parameters, or a changed plant to test the guarantees on).
    scenario
        The input program (its ``duration_s`` is the simulated time).
    noise, seed
        Sensor noise on or off, and its seed.
    settle_s
        Window after each true transition excluded from the ``T_hs``/``theta_b`` metrics
        (overrides ``options.settle_s``).
    options
        Further settings (:class:`VerifyOptions`).
    plant
        A plant built from ``params`` to reuse (default: built here).
    engine
        What runs the observer: ``numpy`` (the reference), ``c`` (the generated C step,
        :mod:`~hybridcert.observer.c_engine`, built once here for both runs of a noisy scenario) or ``auto`` (C
        where it can be built); recorded as the result's ``engine``.

    Returns
    -------
    VerificationResult

    Raises
    ------
    GainFileError
        The gain file is not one the runtime can run, or lacks what a record needs.
    HybridcertInputError
        The gain file's sample time differs from the sensors', or an option is out of range.
    CEngineError
        ``engine="c"`` and the C engine cannot be built here.
    """

    from hybridcert.models.plant import build_plant
    from hybridcert.models.sensors import measure
    from hybridcert.models.simulate import simulate
    from hybridcert.observer.c_engine import choose_engine
    from hybridcert.observer.runtime import HybridStateObserver

    options = replace(options or VerifyOptions(), settle_s=settle_s)
    if seed < 0:
        raise HybridcertInputError(f"seed must be a non-negative integer (got {seed})")
    doc = observer_gains_for(gain_doc, params)
    c_engine, engine_note = choose_engine(doc, engine)
    plant = plant or build_plant(params)
    result = simulate(plant, scenario)
    measurements = measure(result, params.sensors, seed=seed, noise=noise)
    observed, x_hat, observer_info = run_observer(doc, measurements.columns, c_engine)
    run = sample_run(result, measurements, params, doc, observed, x_hat)
    run = replace(run, switch_events=tuple(observer_info.get("switch_events", ())),
                  twin=twin_steps(HybridStateObserver(doc), measurements.columns, seed=seed,
                                  bases={label: doc.modes[label].W for label in doc.modes}))
    if noise:  # the same truth without noise: the band's noise term against what noise does to T_hs^
        clean, _, _ = run_observer(doc, measure(result, params.sensors, seed=seed, noise=False).columns, c_engine)
        run = replace(run, T_hs_hat_clean=np.asarray(clean["T_hs_hat_N_m"], dtype=float))
    pre = preconditions(doc, params, options)  # before judging: the re-check and the plant's parameters
    certs, skipped, transitions, metrics, recursion = evaluate(doc, run, options)
    if doc.motor_inertia is not None and "J_m_hat_kg_m2" in observed:
        metrics["motor_inertia"] = mx.motor_inertia_metrics(np.asarray(observed["J_m_hat_kg_m2"]),
                                                            doc.motor_inertia.nominal_kg_m2,
                                                            params.motor.inertia_kg_m2)
    certs = tuple(apply_preconditions(c, pre, options) for c in certs)
    observer_info["residual_recursion_rel_diff"] = recursion
    observer_info["sigma"] = {k: doc.modes[label].detection_discrete.sigma for k, label in GENERATOR_LABEL.items()}
    series = {
        "t_s": run.t_s, "mode": run.mode_true, "mode_hat": run.mode_hat,
        "T_hs_N_m": run.x_true[:, doc.state_index("T_hs_N_m")], "T_hs_hat_N_m": run.T_hs_hat,
        "T_hs_band_N_m": run.T_hs_band, "T_hs_std_N_m": run.T_hs_std,
        "J_m_hat_kg_m2": np.asarray(observed.get("J_m_hat_kg_m2", np.full(run.t_s.size, np.nan)), dtype=float),
        "theta_b_rad": run.theta_b, "theta_b_hat_rad": run.theta_b_hat,
        "residual_contact": run.residuals["contact"], "residual_traverse": run.residuals["traverse"],
        "held": np.asarray(observed["held"], dtype=bool),
    }
    return VerificationResult(
        scenario=scenario.name, scenario_settings=scenario.settings(), noise=bool(noise), seed=int(seed),
        options=options, certificates=certs, not_verified=skipped, transitions=transitions, metrics=metrics,
        gain_parameters_sha256=doc.provenance.parameters_sha256, plant_parameters_sha256=params.content_hash(),
        parameters_match=_gain_parameters_match(doc, params), observer=observer_info, series=series,
        preconditions=pre.to_dict(), engine="numpy" if c_engine is None else "c", engine_note=engine_note,
    )


# ---------------------------------------------------------------------------------------------------------------
# output


def estimates_csv_text(series: dict[str, np.ndarray]) -> str:
    """The estimates table (:data:`~hybridcert.observer.logs.ESTIMATE_COLUMNS`, the one column set of every
    ``estimates.csv``) as CSV text; floats with 10 significant digits, ``held`` as 0 or 1."""
    formatted = []
    for name in ESTIMATE_COLUMNS:
        col = np.asarray(series[name])
        formatted.append(col.astype(str) if col.dtype.kind in "UO" else np.char.mod("%.10g", col.astype(float)))
    lines = [",".join(ESTIMATE_COLUMNS)] + [",".join(row) for row in zip(*formatted, strict=True)]
    return "\n".join(lines) + "\n"


def write_verification(out_dir: str | Path, result: VerificationResult) -> tuple[Path, Path]:
    """Write ``verification.json`` and ``estimates.csv`` to ``out_dir``, both or neither.

    Both texts are rendered before anything is written; each file goes to a temporary name and is renamed only
    when both are complete. A folder this call created is removed again on error.

    Returns
    -------
    (Path, Path)
        The JSON and CSV paths.

    Raises
    ------
    HybridcertInputError
        ``out_dir`` is a file or cannot be written.
    """
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise HybridcertInputError(f"{out_dir}: the output must be a folder")
    json_text = json.dumps(result.to_dict(), indent=2, allow_nan=False) + "\n"
    csv_text = estimates_csv_text(result.series)
    created = missing_folders(out_dir)
    json_path, csv_path = out_dir / "verification.json", out_dir / "estimates.csv"
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        with atomic_write(json_path) as fj, atomic_write(csv_path) as fc:
            fj.write(json_text)
            fc.write(csv_text)
    except OSError as err:
        remove_folders(created)
        raise HybridcertInputError(f"{out_dir}: cannot write output ({err.strerror or err})") from None
    return json_path, csv_path
