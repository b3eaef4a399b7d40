"""The independent re-check: every record recomputed from its stored data with numpy/scipy alone.

No solver and no CasADi is imported here. A record holds when its recomputed ``lhs <= rhs - tolerance``; the
stored ``lhs``/``holds`` are never trusted. ``check_gain_file`` also confirms that the stored mode matrices are
those of the stored (or a given) parameter set, via the closed form of :mod:`certificates.closed_form`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from hybridcert.certificates import bounds
from hybridcert.certificates.closed_form import observer_mode_matrices, tyre_load_rate_offset
from hybridcert.certificates.records import matrix
from hybridcert.observer.gainfile import CertificateRecord, GainDocument, as_gain_document

MODEL_TOLERANCE = 1e-9


@dataclass(frozen=True)
class CheckResult:
    id: str
    kind: str
    time: str
    mode: str | None
    lhs: float
    rhs: float
    holds: bool
    stored_holds: bool | None
    note: str

    @property
    def margin(self) -> float:
        return float(self.rhs - self.lhs)

    def to_dict(self) -> dict[str, Any]:
        return {"id": self.id, "kind": self.kind, "time": self.time, "mode": self.mode, "lhs": self.lhs,
                "rhs": self.rhs, "margin": self.margin, "holds": self.holds, "note": self.note}


def _rate(data: dict) -> float:
    return float(data["rate_per_s"] if data["time"] == "continuous" else data["contraction"])


def _certified(data: dict, A, C, G, P) -> float:
    """The rate (continuous: beta, larger is better) or contraction (discrete: r, smaller) that P certifies."""
    if data["time"] == "continuous":
        return bounds.certified_rate_continuous(A, C, G, P)
    return bounds.certified_contraction_discrete(A, C, G, P)


def _decay_ok(data: dict, A, C, G, P, tol: float) -> tuple[bool, float]:
    claimed = _rate(data)
    got = _certified(data, A, C, G, P)
    if data["time"] == "continuous":
        return claimed <= got - tol, got
    return got <= claimed - tol, got


def check_decay(data: dict, tol: float) -> tuple[float, float, str]:
    A, C, G, P = (matrix(data, k) for k in ("A", "C", "gain", "P"))
    _positive_definite(P)
    got = _certified(data, A, C, G, P)
    if data["time"] == "continuous":
        return _rate(data), got, "lhs: claimed beta; rhs: the rate P certifies"
    return got, _rate(data), "lhs: ||P^1/2 (A - LC) P^-1/2||; rhs: claimed r"


def _forcing(data: dict, P, G) -> tuple[float, float]:
    """(W_P, n_bar): noise and load-rate forcing in P-norm."""
    n_bar = float(data["noise_radius"])
    F = matrix(data, "F")
    return bounds.noise_forcing_P_norm(P, G, n_bar, F, float(data["load_rate_bound"])), n_bar


def _floor(data: dict, A, C, G, P) -> float:
    return bounds.residual_noise_floor(data["time"], A - G @ C, C, G, matrix(data, "F"), P, _rate(data),
                                       float(data["noise_radius"]), float(data["load_rate_bound"]))


def check_threshold(data: dict, tol: float) -> tuple[float, float, str]:
    A, C, G, P = (matrix(data, k) for k in ("A", "C", "gain", "P"))
    ok, _ = _decay_ok(data, A, C, G, P, 0.0)
    lhs = float(data["threshold_factor"]) * _floor(data, A, C, G, P) if ok else math.inf
    return lhs, float(data["sigma"]), "lhs: factor x certified residual noise floor; rhs: sigma"


def check_detection_delay(data: dict, tol: float) -> tuple[float, float, str]:
    A, C, G, P = (matrix(data, k) for k in ("A", "C", "gain", "P"))
    ok, _ = _decay_ok(data, A, C, G, P, 0.0)
    if not ok:
        return math.inf, float(data["sigma"]), "the decay claim it rests on does not hold"
    time, rate = data["time"], _rate(data)
    W_P, _ = _forcing(data, P, G)
    mism = [{k: np.asarray(v, dtype=float) if k != "plant_mode" else v for k, v in m.items()}
            for m in data["mismatches"]]
    Z0_P = (bounds.mismatch_forcing_P_norm(P, mism) + W_P) * bounds.ultimate_factor(time, rate)
    lhs = bounds.detection_delay_lhs(C, P, Z0_P, _floor(data, A, C, G, P), time, rate, float(data["delay_s"]),
                                     float(data["sample_time_s"]))
    return lhs, float(data["sigma"]), "lhs: bound on ||delta_i|| after Delta in mode i; rhs: sigma"


def check_dwell_time(data: dict, tol: float) -> tuple[float, float, str]:
    P = matrix(data, "P")
    _positive_definite(P)
    time, rate = data["time"], _rate(data)
    closed, vertices, vertex_gains = [], [], []
    scheduled = any("loaded_gain" in block for block in data["blocks"])
    for block in data["blocks"]:
        W, A_o, C_o, G_o = (matrix(block, k) for k in ("W", "A", "C", "gain"))
        Po = W.T @ P @ W
        sub = dict(block, time=time, rate_per_s=data.get("rate_per_s"), contraction=data.get("contraction"))
        family = [G_o] + ([matrix(block, "loaded_gain")] if scheduled else [])
        for G in family:
            ok, _ = _decay_ok(sub, A_o, C_o, G, Po, 0.0)
            if not ok:
                return math.inf, float(data["rho_required"]), f"the common-P decay of {block['mode']} does not hold"
            # the observer's closed loop on the whole space: nothing moves off the mode's subspace
            vertices.append(W @ (A_o - G @ C_o) @ W.T)
            vertex_gains.append(W @ G)
        closed.append(vertices[-len(family)])
    growth, forcing = bounds.worst_window(time, vertices, P, float(data["delay_s"]), float(data["sample_time_s"]),
                                          rate if scheduled else None)
    entry_closed = []  # per block: (closed loops of the entry schedule, its gains on the whole space)
    for block in data["blocks"]:
        W, A_o, C_o = (matrix(block, k) for k in ("W", "A", "C"))
        sched = [np.asarray(G, dtype=float) for G in block.get("entry_gains", [])]
        entry_closed.append(([W @ (A_o - G @ C_o) @ W.T for G in sched], [W @ G for G in sched]))
    resets = [(int(r["to"]), int(r["from"]), matrix(r, "R")) for r in data["resets"]]
    mu = bounds.switching_gain_mu([P] * 3, resets)
    V_P = max(bounds.mismatch_forcing_P_norm(
        P, [{k: np.asarray(v, dtype=float) if k != "plant_mode" else v for k, v in m.items()} for m in items])
        for items in data["mismatches"])
    n_bar, F = float(data["noise_radius"]), matrix(data, "F")
    W_P = max(bounds.noise_forcing_P_norm(P, G, n_bar, F, float(data["load_rate_bound"])) for G in vertex_gains)
    J_P = bounds.ball_forcing_P_norm(P, matrix(data, "jump_direction"), float(data["jump_magnitude"]))
    entry = None
    if any(sched for sched, _ in entry_closed):
        if time != "discrete":
            return math.inf, float(data["rho_required"]), "an entry gain schedule is a discrete-time construct"
        n_right = bounds.right_mode_samples(float(data["dwell_s"]), float(data["delay_s"]),
                                            float(data["sample_time_s"]))
        try:
            entry = bounds.worst_entry_schedule_terms(P, entry_closed, closed, n_bar, F, float(data["load_rate_bound"]),
                                                      W_P, rate, n_right, steady_varies=scheduled)
        except ValueError as err:
            return math.inf, float(data["rho_required"]), f"entry schedule: {err}"
    rho, Z = bounds.dwell_time_bound(
        time=time, rate=rate, window_growth=growth, window_forcing=forcing, mu=mu, dwell_s=float(data["dwell_s"]),
        delay_s=float(data["delay_s"]), sample_time_s=float(data["sample_time_s"]), V_P=V_P, W_P=W_P, J_P=J_P,
        P_inv_sqrt_norm=bounds.spectral_norm(bounds.inv_sqrtm_psd(P)), entry=entry,
    )
    stored_Z = float(data.get("ultimate_bound", math.inf))
    if not math.isfinite(Z) or Z > stored_Z * (1 + 1e-9) + 1e-12:
        return math.inf, float(data["rho_required"]), f"ultimate bound Z = {Z:.6g} exceeds the stored {stored_Z:.6g}"
    return rho, float(data["rho_required"]), f"lhs: rho = sqrt(mu) decay(D - Delta) growth(Delta); Z = {Z:.6g}"


def _positive_definite(P: np.ndarray) -> None:
    if not np.allclose(P, P.T, rtol=0, atol=1e-12 * max(1.0, np.abs(P).max())):
        raise ValueError("P is not symmetric")
    if np.min(np.linalg.eigvalsh(bounds.sym(P))) <= 0:
        raise ValueError("P is not positive definite")


CHECKS = {
    "decay": check_decay,
    "threshold": check_threshold,
    "detection_delay": check_detection_delay,
    "dwell_time": check_dwell_time,
}


def check_record(record: CertificateRecord | dict[str, Any]) -> CheckResult:
    """Recompute one record (never trusting its stored lhs/holds).

    Parameters
    ----------
    record : CertificateRecord or dict
        A record of a gain file (validated by the schema), or a record's plain mapping: only ``kind``, ``time``
        and ``data`` are needed to recheck it (``id``, ``mode``, ``tolerance``, ``holds`` are reported if given).

    Returns
    -------
    CheckResult
        Failed (``lhs = inf``) with the reason when the record's data are missing or malformed.
    """
    if isinstance(record, CertificateRecord):
        kind, time, data_in = record.kind, record.time, record.data
        base = dict(id=record.id, kind=kind, time=time, mode=record.mode, stored_holds=record.holds)
        tol = record.tolerance
    else:
        kind, time, data_in = record.get("kind"), record.get("time"), record.get("data")
        base = dict(id=str(record.get("id", "?")), kind=str(kind), time=str(time), mode=record.get("mode"),
                    stored_holds=record.get("holds"))
        tol = float(record.get("tolerance", 0.0))
    try:
        fn = CHECKS[kind]
        data = dict(data_in, time=time)
        lhs, rhs, note = fn(data, tol)
    except KeyError as err:
        return CheckResult(lhs=math.inf, rhs=0.0, holds=False, note=f"malformed record: {err}", **base)
    except (ValueError, TypeError, np.linalg.LinAlgError) as err:
        return CheckResult(lhs=math.inf, rhs=0.0, holds=False, note=f"cannot recheck: {err}", **base)
    holds = bool(math.isfinite(lhs) and lhs <= rhs - tol)
    return CheckResult(lhs=float(lhs), rhs=float(rhs), holds=holds, note=note, **base)


def check_models(doc: GainDocument, parameters: dict | None = None) -> list[CheckResult]:
    """The stored observer-coordinate matrices against the closed form of ``parameters`` (default: the file's)."""
    params = parameters if parameters is not None else doc.parameters.to_dict()
    tyre_speed = doc.spec.tyre_speed_m_s
    expected = observer_mode_matrices(params, tyre_speed)
    source = "the given parameters" if parameters is not None else "the file's parameters"
    out = []
    for label, ref in expected.items():
        stored = doc.modes[label].continuous
        worst = 0.0
        for key in ("A", "B", "C", "F"):
            S = getattr(stored, key)
            R = ref[key]
            if S.shape != R.shape:
                worst = math.inf
                break
            worst = max(worst, float(np.max(np.abs(S - R)) / max(1.0, float(np.max(np.abs(R))))))
        out.append(CheckResult(
            id=f"model_consistency/{label}", kind="model_consistency", time="continuous", mode=label,
            lhs=worst, rhs=MODEL_TOLERANCE, holds=worst <= MODEL_TOLERANCE, stored_holds=None,
            note=f"max relative difference of the stored A, B, C, F from the closed form of {source}",
        ))
    stored_d0 = doc.runtime.load_rate_offset_N_m_per_s
    ref_d0 = tyre_load_rate_offset(params, tyre_speed)
    diff = abs(stored_d0 - ref_d0) / max(1.0, abs(ref_d0))
    out.append(CheckResult(
        id="model_consistency/load_rate_offset", kind="model_consistency", time="continuous", mode=None,
        lhs=diff, rhs=MODEL_TOLERANCE, holds=diff <= MODEL_TOLERANCE, stored_holds=None,
        note=(f"relative difference of the stored load-rate offset {stored_d0:.6g} N m/s (drag and rolling "
              f"resistance through the tyre model) from the closed form of {source}, {ref_d0:.6g}"),
    ))
    return out


def scaled_models(doc: GainDocument) -> dict[str, dict[str, dict[str, np.ndarray]]]:
    """{mode: {time: {A, B, F, C}}} in the scaled observer coordinates, from the stored physical models."""
    S = doc.S_x
    S_inv = np.diag(1.0 / np.diag(S))
    S_y = doc.S_y
    out = {}
    for label, entry in doc.modes.items():
        out[label] = {}
        for time, m in (("continuous", entry.continuous), ("discrete", entry.sampled)):
            out[label][time] = {"A": S_inv @ m.A @ S, "B": S_inv @ m.B, "F": S_inv @ m.F,
                                "C": np.linalg.solve(S_y, m.C @ S)}
    return out


def _envelope_map(doc: GainDocument) -> np.ndarray:
    """x~ = E xi for the envelope coordinates [T_m, omega_m, omega_m / i - omega_w, T_hs, T_load]."""
    i = float(doc.parameters.driveline["gear_ratio"])
    E_phys = np.eye(5)
    E_phys[2] = [0, 1 / i, -1, 0, 0]
    return np.linalg.solve(doc.S_x, E_phys)


def _close(a: np.ndarray, b: np.ndarray, rtol: float = 1e-9) -> bool:
    return a.shape == b.shape and bool(np.all(np.abs(a - b) <= rtol * max(1.0, float(np.max(np.abs(b))))))


def check_links(doc: GainDocument, record: CertificateRecord,
                models: dict[str, dict[str, dict[str, np.ndarray]]] | None = None) -> str | None:
    """None if the record's matrices are those of the file's models (A, C on the stored subspace; mismatches
    W^T (A_j - A_i) E); else what differs. ``models``: :func:`scaled_models` of ``doc``, if already computed."""
    data, mode, time = record.data, record.mode, record.time
    models = models if models is not None else scaled_models(doc)
    E = _envelope_map(doc)
    if mode is not None and "A" in data and "W" in data:
        W = matrix(data, "W")
        m = models[mode][time]
        if not _close(matrix(data, "A"), W.T @ m["A"] @ W) or not _close(matrix(data, "C"), m["C"] @ W):
            return f"the record's A or C is not the {time} model of {mode} in the file"
        for item in data.get("mismatches", []):
            j = models[item["plant_mode"]][time]
            if not _close(np.asarray(item["M"], dtype=float), W.T @ (j["A"] - m["A"]) @ E) or not _close(
                    np.asarray(item["N"], dtype=float), W.T @ (j["B"] - m["B"])):
                return f"a stored mismatch (plant in {item['plant_mode']}) is not the file's models' difference"
    if record.kind == "dwell_time":
        for block in data["blocks"]:
            W = matrix(block, "W")
            m = models[block["mode"]][time]
            if not _close(matrix(block, "A"), W.T @ m["A"] @ W) or not _close(matrix(block, "C"), m["C"] @ W):
                return f"block {block['mode']}: A or C is not the file's {time} model"
        for label, items in zip(doc.modes, data["mismatches"], strict=True):
            for item in items:
                j = models[item["plant_mode"]][time]
                if not _close(np.asarray(item["M"], dtype=float), (j["A"] - models[label][time]["A"]) @ E):
                    return f"a stored mismatch of {label} is not the file's models' difference"
    return None


def sampled_consistency(doc: GainDocument) -> list[CheckResult]:
    """The stored sampled models are the ZOH of the stored continuous ones at the file's sample time."""
    from scipy.linalg import expm

    Ts = doc.sample_time_s
    out = []
    for label, entry in doc.modes.items():
        A = entry.continuous.A
        BF = np.hstack([entry.continuous.B, entry.continuous.F])
        n, m = A.shape[0], BF.shape[1]
        Mx = np.zeros((n + m, n + m))
        Mx[:n, :n], Mx[:n, n:] = A, BF
        Ex = expm(Mx * Ts)
        Ad = entry.sampled.A
        BFd = np.hstack([entry.sampled.B, entry.sampled.F])
        worst = max(float(np.max(np.abs(Ad - Ex[:n, :n]))), float(np.max(np.abs(BFd - Ex[:n, n:]))))
        out.append(CheckResult(
            id=f"model_consistency/sampled/{label}", kind="model_consistency", time="discrete", mode=label,
            lhs=worst, rhs=MODEL_TOLERANCE, holds=worst <= MODEL_TOLERANCE, stored_holds=None,
            note=f"max difference of the stored sampled model from the ZOH of the continuous one at {Ts:g} s",
        ))
    return out


def check_gain_file(gain_file: GainDocument | dict[str, Any], parameters: dict | None = None) -> list[CheckResult]:
    """Every model-consistency check and every certificate record of a gain file.

    A record whose matrices are not those of the file's models fails, whatever its inequality says.

    Parameters
    ----------
    gain_file : GainDocument or dict
        The gain file (:func:`~hybridcert.observer.gainfile.read_gain_document`; a plain mapping is read through
        the schema).
    parameters : dict, optional
        A parameter set to check the models against instead of the file's.

    Returns
    -------
    list of CheckResult
        The model checks, then one result per record.

    Raises
    ------
    GainFileError
        A mapping that is not a valid gain file.
    """
    doc = as_gain_document(gain_file)
    results = check_models(doc, parameters) + sampled_consistency(doc)
    models = scaled_models(doc)
    for record in doc.certificates:
        result = check_record(record)
        try:
            broken = check_links(doc, record, models)
        except (KeyError, ValueError, TypeError) as err:
            broken = f"cannot link the record to the file's models: {err}"
        if broken:
            result = CheckResult(id=result.id, kind=result.kind, time=result.time, mode=result.mode,
                                 lhs=math.inf, rhs=result.rhs, holds=False, stored_holds=result.stored_holds,
                                 note=broken)
        results.append(result)
    return results
