"""Synthesis end to end, and the gain file (docs/design.md §6): models, gains, spec, analysis, certificates, provenance.

:func:`synthesize` returns the whole document as plain Python data; :func:`write_gain_file` writes it atomically.
Gains and their matrices are stored in the scaled observer coordinates they are certified in, with the scaling;
the runtime observer reads exactly these.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import math
import platform
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from hybridcert.base import atomic_write
from hybridcert.certificates.gain_io import SCHEMA_VERSION
from hybridcert.certificates.records import plain
from hybridcert.models.automaton import MODES, describe_automaton
from hybridcert.models.mode_models import load_rate_offset
from hybridcert.models.parameters import PowertrainParams
from hybridcert.synthesis import design as dz
from hybridcert.synthesis.certify import detection_records, estimation_records
from hybridcert.synthesis.spec import DesignSpec
from hybridcert.synthesis.structure import analyse

PACKAGES = ("hybridcert", "numpy", "scipy", "casadi", "cvxpy", "clarabel", "control", "pydantic")


@dataclass(frozen=True)
class SynthesisResult:
    document: dict[str, Any]
    failures: tuple[str, ...]  # one explanation per failed inequality (empty: everything certified)
    wall_time_s: float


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
    doc = _document(params, spec, modes, scaling, models, detection, estimation, records, n_bar,
                    params_file, spec_file)
    doc["provenance"]["synthesis_wall_time_s"] = time.perf_counter() - t0
    return SynthesisResult(doc, tuple(failures), time.perf_counter() - t0)


def _document(params, spec, modes, scaling, models, detection, estimation, records, n_bar, params_file, spec_file):
    lmi_d = detection["continuous"][MODES[0]].lmi.options
    mode_docs = {}
    for mode in MODES:
        m, sm = models[mode], modes[mode]
        sysd = m.sampled(spec.sample_time_s)
        n_u = m.n_u
        entry: dict[str, Any] = {
            "continuous": {"A": m.A, "B": m.B, "C": m.C, "F": m.F},
            "sampled": {"A": np.asarray(sysd.A), "B": np.asarray(sysd.B)[:, :n_u],
                        "C": np.asarray(sysd.C), "F": np.asarray(sysd.B)[:, n_u:]},
            "observable_basis": sm.W,
            "observable_states": [s for s, w in zip(scaling.state_names, np.sum(sm.W**2, axis=1), strict=True)
                                  if w > 0.5],
        }
        for t in dz.TIMES:
            d = detection[t][mode]
            A_o, B_o, F_o, C_o = sm.restricted(t)
            rate_key = "rate_per_s" if t == "continuous" else "contraction"
            est = estimation[t]
            entry[f"detection_{t}"] = {
                "A": A_o, "B": B_o, "F": F_o, "C": C_o, "L": d.L, "P": d.P, rate_key: d.rate, "sigma": d.sigma,
                "noise_floor": d.noise_floor, "shortest_certified_delay_s": d.shortest_delay_s,
            }
            entry[f"estimation_{t}"] = {"G": est.gains[mode], "A": sm.W @ A_o @ sm.W.T, "B": sm.W @ B_o,
                                        "C": sm.C}
            if est.entry_gains is not None:
                entry[f"estimation_{t}"]["G_entry"] = list(est.entry_gains[mode])
            if est.loaded_gains is not None:
                entry[f"estimation_{t}"]["G_loaded"] = est.loaded_gains[mode]
        mode_docs[mode.label] = entry
    est_docs = {}
    for t in dz.TIMES:
        est = estimation[t]
        rate_key = "rate_per_s" if t == "continuous" else "contraction"
        est_docs[t] = {"P": est.P, rate_key: est.rate, "mu": est.mu, "rho": est.rho, "ultimate_bound": est.Z,
                       "rho_required": est.rho_required, "method": est.method, "note": est.note,
                       "entry_samples": len(next(iter(est.entry_gains.values()))) if est.entry_gains else 0}
    versions = _versions()
    doc = {
        "schema_version": SCHEMA_VERSION,
        "provenance": {
            "packages": versions,
            "solver": lmi_d.solver,
            "solver_settings": lmi_d.solver_options or "Clarabel defaults",
            "lmi_options": {"detection": lmi_d.record(),
                            "estimation": estimation["continuous"].lmi.options.record()},
            "git_revision": _git_revision(),
            "parameter_file": str(params_file) if params_file else None,
            "parameter_file_sha256": _file_hash(params_file),
            "parameters_sha256": params.content_hash(),
            "spec_file": str(spec_file) if spec_file else None,
            "seed": None,
            "seed_note": "synthesis is deterministic: no random numbers are drawn",
            "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        },
        "sample_time_s": spec.sample_time_s,
        "runtime": {
            "note": "what the runtime observer needs beyond the matrices (SI units)",
            "T_hb_N_m_per_Pa": 2.0 * params.brake.pad_friction_coefficient * math.pi
            * params.brake.piston_radius_m**2 * params.brake.effective_radius_m,
            "gear_ratio": params.driveline.gear_ratio,
            "backlash_half_gap_rad": params.driveline.backlash_half_gap_rad,
            "half_shaft_stiffness_N_m_per_rad": params.driveline.half_shaft_stiffness_N_m_per_rad,
            "half_shaft_damping_N_m_s_per_rad": params.driveline.half_shaft_damping_N_m_s_per_rad,
            "load_rate_offset_N_m_per_s": load_rate_offset(params, spec.tyre_speed_m_s),
            **({"load_schedule_N_m": list(spec.kalman.loaded.schedule_N_m)}
               if spec.estimation_method == "kalman" and spec.kalman.loaded is not None
               and estimation["discrete"].loaded_gains is not None else {}),
            "load_rate_offset_note": ("the tyre load row's constant term (drag and rolling resistance at the "
                                      "linearisation speed): the known mean of the load rate d; the estimators "
                                      "and generators add F d0 per sample"),
        },
        "coordinates": {
            "states": list(scaling.state_names), "outputs": list(scaling.output_names),
            "inputs": list(models[MODES[0]].input_names), "disturbances": list(models[MODES[0]].disturbance_names),
            "note": "observer coordinates; units are in the names",
        },
        "scaling": scaling.to_dict(),
        "noise_radius": n_bar,
        "automaton": describe_automaton(),
        "parameters": params.to_dict(),
        "spec": spec.to_dict(),
        "analysis": analyse(params, tyre_speed_m_s=spec.tyre_speed_m_s).to_dict(),
        "modes": mode_docs,
        "estimation": est_docs,
        "certificates": [r.to_dict() for r in records],
    }
    return plain(doc)


def _dumper():
    return getattr(yaml, "CSafeDumper", yaml.SafeDumper)


def write_gain_file(path: str | Path, document: dict[str, Any]) -> None:
    """Write the gain file atomically (temporary name, then rename)."""
    with atomic_write(path) as handle:
        yaml.dump(document, handle, Dumper=_dumper(), sort_keys=False, default_flow_style=None, width=160)
