"""Synthesis end to end, and the gain file (docs/design.md §6): models, gains, spec, analysis, certificates, provenance.

:func:`synthesize` returns the whole document as a typed :class:`~hybridcert.observer.gainfile.GainDocument` (the
schema every reader reads); :func:`write_gain_file` writes it atomically.
Gains and their matrices are stored in the scaled observer coordinates they are certified in, with the scaling;
the runtime observer reads exactly these.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.metadata
import math
import platform
import subprocess
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from hybridcert.certificates.records import plain
from hybridcert.models.automaton import MODES, describe_automaton
from hybridcert.models.mode_models import load_rate_offset
from hybridcert.models.parameters import PowertrainParams
from hybridcert.observer.gainfile import (
    SCHEMA_VERSION,
    Analysis,
    Automaton,
    CertificateRecord,
    Coordinates,
    DetectionData,
    EstimationData,
    EstimationSummary,
    GainDocument,
    LinearModel,
    LmiOptionsRecord,
    ModeData,
    Parameters,
    Provenance,
    RuntimeConstants,
    Scaling,
    Spec,
    as_gain_document,
    write_gain_document,
)
from hybridcert.synthesis import design as dz
from hybridcert.synthesis.certify import detection_records, estimation_records
from hybridcert.synthesis.spec import DesignSpec
from hybridcert.synthesis.structure import analyse

PACKAGES = ("hybridcert", "numpy", "scipy", "casadi", "cvxpy", "clarabel", "control", "pydantic")


@dataclass(frozen=True)
class SynthesisResult:
    """A synthesis: the typed gain file, why any inequality failed, what it writes uncertified, and how long it took.

    Attributes
    ----------
    gains : GainDocument
        The gain file (write it with :func:`write_gain_file`).
    failures : tuple of str
        One explanation per failed inequality (empty: everything certified).
    wall_time_s : float
        The synthesis's wall time [s].
    warnings : tuple of str, default ()
        What the written file lacks although every inequality holds, one line each, without the ``warning:``
        prefix (``synthesize`` prints them on stderr): a band that cannot be certified (:func:`band_warning`).
    """

    gains: GainDocument
    failures: tuple[str, ...]
    wall_time_s: float
    warnings: tuple[str, ...] = ()

    @functools.cached_property
    def document(self) -> dict[str, Any]:
        """The gain file's plain mapping (``gains.to_dict()``, computed once: copy it before changing it)."""
        return self.gains.to_dict()


def _versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for name in PACKAGES:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def _git_revision() -> str | None:
    try:
        res = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5,
                             cwd=Path(__file__).resolve().parent)
    except (OSError, subprocess.SubprocessError):
        return None
    return res.stdout.strip() if res.returncode == 0 else None


def _file_hash(path: str | Path | None) -> str | None:
    if path is None:
        return None
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def synthesize(params: PowertrainParams, spec: DesignSpec, *, params_file: str | Path | None = None,
               spec_file: str | Path | None = None) -> SynthesisResult:
    """Design every gain family in continuous and discrete time, certify, and assemble the gain file."""
    t0 = time.perf_counter()
    from hybridcert.certificates.parameter_box import resolve_box

    # a box that cannot be built is bad input: refused before any design work (one line naming the field)
    resolve_box(params.to_dict(), spec.uncertainty.model_dump() if spec.uncertainty is not None else None,
                str(spec_file) if spec_file else "spec")
    modes, scaling, models = dz.scaled_modes(params, spec)
    n_bar = dz.noise_radius(params, spec, scaling)
    records = []
    failures: list[str] = []
    detection: dict[str, dict] = {}
    estimation: dict[str, Any] = {}
    for t in dz.TIMES:
        det = dz.design_detection(params, spec, modes, scaling, t)
        reason = dz.explain_detection_failure(det, spec, t)
        if reason:
            failures.append(reason)
        detection[t] = det
        records += detection_records(det, spec, n_bar)
        est = dz.design_estimation(params, spec, modes, scaling, t)
        estimation[t] = est
        if not est.rho <= est.rho_required:
            growth = "e^(gamma Delta)" if t == "continuous" else "g^N"
            failures.append(
                f"dwell time ({t}): rho = {est.rho:.4g} > e^(-lambda_req D) = {est.rho_required:.4g} "
                f"(rate {est.rate:.4g}, mu {est.mu:.4g}, window {growth} with gamma/g = {est.window_growth:.4g}); "
                "a longer min_dwell_s, a lower convergence_rate_per_s or a shorter detection_delay_s makes it feasible"
            )
        records += estimation_records(est, modes, scaling, spec, n_bar)
    unexplained = [r for r in records if not r.holds]
    if unexplained and not failures:  # never write a gain file with a record that does not hold
        failures += [f"{r.id}: lhs {r.lhs:.6g} > rhs {r.rhs:.6g} - tolerance" for r in unexplained]
    doc, warnings = _document(params, spec, modes, scaling, models, detection, estimation, records, n_bar,
                              params_file, spec_file)
    doc = replace(doc, provenance=replace(doc.provenance, synthesis_wall_time_s=time.perf_counter() - t0),
                  source="synthesized gain file")
    return SynthesisResult(doc, tuple(failures), time.perf_counter() - t0, warnings)


def _matrix(value: Any) -> np.ndarray:
    return np.array(value, dtype=float)


def _detection(det: Any, restricted: tuple[np.ndarray, ...], time: str) -> DetectionData:
    A_o, B_o, F_o, C_o = restricted
    rate = float(det.rate)
    return DetectionData(
        A=_matrix(A_o), B=_matrix(B_o), F=_matrix(F_o), C=_matrix(C_o), L=_matrix(det.L), P=_matrix(det.P),
        rate_per_s=rate if time == "continuous" else None, contraction=rate if time == "discrete" else None,
        sigma=float(det.sigma), noise_floor=float(det.noise_floor),
        shortest_certified_delay_s=float(det.shortest_delay_s),
    )


def _estimation(est: Any, mode: Any, sm: Any, A_o: np.ndarray, B_o: np.ndarray) -> EstimationData:
    return EstimationData(
        G=_matrix(est.gains[mode]), A=_matrix(sm.W @ A_o @ sm.W.T), B=_matrix(sm.W @ B_o), C=_matrix(sm.C),
        G_entry=None if est.entry_gains is None else tuple(_matrix(G) for G in est.entry_gains[mode]),
        G_loaded=None if est.loaded_gains is None else _matrix(est.loaded_gains[mode]),
    )


def _mode_data(mode: Any, m: Any, sm: Any, scaling: Any, detection: dict, estimation: dict,
               sample_time_s: float) -> ModeData:
    sysd = m.sampled(sample_time_s)
    n_u = m.n_u
    fams: dict[str, Any] = {}
    for t in dz.TIMES:
        restricted = sm.restricted(t)
        fams[f"detection_{t}"] = _detection(detection[t][mode], restricted, t)
        fams[f"estimation_{t}"] = _estimation(estimation[t], mode, sm, restricted[0], restricted[1])
    return ModeData(
        continuous=LinearModel(A=_matrix(m.A), B=_matrix(m.B), C=_matrix(m.C), F=_matrix(m.F)),
        sampled=LinearModel(A=_matrix(sysd.A), B=_matrix(np.asarray(sysd.B)[:, :n_u]), C=_matrix(sysd.C),
                            F=_matrix(np.asarray(sysd.B)[:, n_u:])),
        observable_basis=_matrix(sm.W),
        observable_states=tuple(s for s, w in zip(scaling.state_names, np.sum(sm.W**2, axis=1), strict=True)
                                if w > 0.5),
        **fams,
    )


def _estimation_summary(est: Any, time: str) -> EstimationSummary:
    rate = float(est.rate)
    return EstimationSummary(
        P=_matrix(est.P), rate_per_s=rate if time == "continuous" else None,
        contraction=rate if time == "discrete" else None, mu=float(est.mu), rho=float(est.rho),
        ultimate_bound=float(est.Z), rho_required=float(est.rho_required), method=str(est.method),
        note=str(est.note),
        entry_samples=len(next(iter(est.entry_gains.values()))) if est.entry_gains else 0,
    )


def _provenance(params, spec, lmi_d, lmi_e, params_file, spec_file) -> Provenance:
    return Provenance(
        packages=_versions(),
        solver=lmi_d.solver,
        solver_settings=plain(lmi_d.solver_options) or "Clarabel defaults",
        lmi_options={"detection": LmiOptionsRecord.from_dict(plain(lmi_d.record()), "detection LMI options"),
                     "estimation": LmiOptionsRecord.from_dict(plain(lmi_e.record()), "estimation LMI options")},
        git_revision=_git_revision(),
        parameter_file=str(params_file) if params_file else None,
        parameter_file_sha256=_file_hash(params_file),
        parameters_sha256=params.content_hash(),
        spec_file=str(spec_file) if spec_file else None,
        seed=None,
        seed_note="synthesis is deterministic: no random numbers are drawn",
        created_utc=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        synthesis_wall_time_s=0.0,  # set when the synthesis is complete
        baseline=None,
    )


def _runtime(params: PowertrainParams, spec: DesignSpec, estimation: dict) -> RuntimeConstants:
    scheduled = (spec.estimation_method == "kalman" and spec.kalman is not None and spec.kalman.loaded is not None
                 and estimation["discrete"].loaded_gains is not None)
    return RuntimeConstants(
        note="what the runtime observer needs beyond the matrices (SI units)",
        T_hb_N_m_per_Pa=2.0 * params.brake.pad_friction_coefficient * math.pi
        * params.brake.piston_radius_m**2 * params.brake.effective_radius_m,
        gear_ratio=params.driveline.gear_ratio,
        backlash_half_gap_rad=params.driveline.backlash_half_gap_rad,
        half_shaft_stiffness_N_m_per_rad=params.driveline.half_shaft_stiffness_N_m_per_rad,
        half_shaft_damping_N_m_s_per_rad=params.driveline.half_shaft_damping_N_m_s_per_rad,
        load_rate_offset_N_m_per_s=float(load_rate_offset(params, spec.tyre_speed_m_s)),
        load_schedule_N_m=tuple(float(v) for v in spec.kalman.loaded.schedule_N_m) if scheduled else None,
        load_rate_offset_note=("the tyre load row's constant term (drag and rolling resistance at the "
                               "linearisation speed): the known mean of the load rate d; the estimators "
                               "and generators add F d0 per sample"),
        impact_shaft_torque=estimation["discrete"].impact_shaft_torque,
        impact_backdate_samples=estimation["discrete"].impact_backdate_samples,
    )


def band_warning(reason: str) -> str:
    """The warning of a gain file written without its error band.

    Parameters
    ----------
    reason : str
        Why the band cannot be certified (the :class:`~hybridcert.certificates.band.BandError`).

    Returns
    -------
    str
        One line, without the ``warning:`` prefix: the reason, and what it means for the runtime and for check.
    """
    return (f"error band (discrete): not certified for this gain file: {reason}; the file is written without it, "
            "so the runtime outputs no certified T_hs band and check fails error_band/discrete")


def _error_band(doc: GainDocument) -> tuple[dict[str, Any] | None, tuple[str, ...]]:
    """The ``error_band`` section of a synthesized file, or None and the warning that says why it is not there."""
    from hybridcert.certificates.band import BandError, error_band_data

    try:
        return error_band_data(doc).to_dict(), ()
    except BandError as err:
        return None, (band_warning(str(err)),)


def _document(params, spec, modes, scaling, models, detection, estimation, records, n_bar, params_file,
              spec_file) -> tuple[GainDocument, tuple[str, ...]]:
    """The typed gain file of one synthesis, validated by reading its own mapping back (docs/design.md §6), and
    the warnings of what it is written without (:func:`_error_band`)."""
    first = models[MODES[0]]
    document = GainDocument(
        schema_version=SCHEMA_VERSION,
        provenance=_provenance(params, spec, detection["continuous"][MODES[0]].lmi.options,
                               estimation["continuous"].lmi.options, params_file, spec_file),
        sample_time_s=spec.sample_time_s,
        runtime=_runtime(params, spec, estimation),
        coordinates=Coordinates(states=tuple(scaling.state_names), outputs=tuple(scaling.output_names),
                                inputs=tuple(first.input_names), disturbances=tuple(first.disturbance_names),
                                note="observer coordinates; units are in the names"),
        scaling=Scaling.from_dict(scaling.to_dict(), "scaling"),
        noise_radius=float(n_bar),
        automaton=Automaton.from_dict(describe_automaton(), "automaton"),
        parameters=Parameters.from_dict(params.to_dict(), "parameters"),
        spec=Spec.from_dict({k: v for k, v in spec.to_dict().items() if k != "uncertainty"}, "spec"),
        analysis=Analysis.from_dict(plain(analyse(params, tyre_speed_m_s=spec.tyre_speed_m_s).to_dict()),
                                    "analysis"),
        modes={mode.label: _mode_data(mode, models[mode], modes[mode], scaling, detection, estimation,
                                      spec.sample_time_s) for mode in MODES},
        estimation={t: _estimation_summary(estimation[t], t) for t in dz.TIMES},
        certificates=tuple(CertificateRecord.from_dict(r.to_dict(), "certificate record") for r in records),
        source="synthesized gain file",
    )
    doc = GainDocument.from_dict(document.to_dict(), "synthesized gain file")
    from hybridcert.certificates.parameter_box import document_section

    # the parameter box (the spec's uncertainty, which the spec section does not repeat): data and a check, no gain
    box = document_section(doc, spec.uncertainty.model_dump() if spec.uncertainty is not None else None)
    extra = {"parameter_box": box} if box is not None else {}
    if box is not None and spec.motor_inertia_identification:  # identified in the traverse, within the box
        from hybridcert.certificates.motor_inertia import section

        inertia = section(GainDocument.from_dict({**doc.to_dict(), **extra}, "synthesized gain file"))
        if inertia is None:
            from hybridcert.base import HybridcertInputError

            raise HybridcertInputError("spec: motor_inertia_identification needs an interval of positive width for "
                                       "motor.inertia_kg_m2 in uncertainty (the runtime identifies the inertia in "
                                       "it); give one, or set motor_inertia_identification: false")
        from hybridcert.synthesis.inertia_decay import inertia_decay

        decay = inertia_decay(doc, inertia)
        if decay is not None:
            inertia["P"] = {k: v["P"] for k, v in decay.items()}
            inertia["contraction"] = {k: v["contraction"] for k, v in decay.items()}
        extra["motor_inertia"] = inertia
    # the band over the box too (the parameter box's section is read for it)
    band, warnings = _error_band(GainDocument.from_dict({**doc.to_dict(), **extra}, "synthesized gain file")
                                 if "parameter_box" in extra else doc)  # none: the runtime outputs no band
    if band is not None:
        extra = {"error_band": band, **extra}
    if not extra:
        return doc, warnings
    return GainDocument.from_dict({**doc.to_dict(), **extra}, "synthesized gain file"), warnings


def write_gain_file(path: str | Path, document: GainDocument | dict[str, Any]) -> None:
    """Write the gain file atomically (temporary name, then rename).

    Parameters
    ----------
    path : str or pathlib.Path
        The file to write.
    document : GainDocument or dict
        The typed document, or its plain mapping (read through the schema first, so that only valid gain files
        are written).
    """
    write_gain_document(path, as_gain_document(document, str(path)))
