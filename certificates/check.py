"""The independent re-check of a gain file, with numpy/scipy alone: one source of truth, checked whole.

No solver and no CasADi is imported here. :func:`check_gain_file` ties everything the runtime reads
(:func:`hybridcert.observer.packed.pack`) to what is certified:

- every record is recomputed from the arrays it names (``runtime_arrays``: the runtime's generators and estimators,
  the common ``P``), never from its own copy, with its assumptions (noise radius, load-rate bound, envelope boxes,
  jump, resets, Delta, D, T_s, threshold factor, required rho) rebuilt from the file's spec and parameters; every
  copy kept in a record's ``data`` and ``assumptions`` (for readers) must equal the rebuilt value, or the record
  fails naming the key;
- the records are complete for the file's spec (:func:`expected_records`) and unique by id;
- the runtime arrays no record is about are the file's models: the generators' ``B, F`` and the estimators'
  ``A, B, C`` are the models restricted to the observable basis ``W`` (orthonormal, spanning the observable
  subspace), and the estimators' gains act on that subspace only;
- the runtime constants (gear ratio, backlash gap, shaft stiffness and damping, brake gain, load-rate offset) are
  the closed form of the stored (or given) parameters, and the sample time, scaling, load schedule and noise radius
  are the spec's.

A record holds when its recomputed ``lhs <= rhs - tolerance``; the stored ``lhs``/``holds`` are never trusted.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from hybridcert.certificates import bounds, parameter_box
from hybridcert.certificates import records as rec
from hybridcert.certificates.closed_form import (
    brake_gain,
    noise_radius,
    observer_mode_matrices,
    tyre_load_rate_offset,
)
from hybridcert.certificates.records import matrix
from hybridcert.observer.gainfile import (
    MODE_LABELS,
    TIMES,
    CertificateRecord,
    GainDocument,
    as_gain_document,
    runtime_impact_settings,
)

MODEL_TOLERANCE = 1e-9
"""Largest relative difference of the stored models and load-rate offset from the closed form (CasADi and the
closed form agree to about 1e-12)."""

COPY_RTOL = 0.0
"""Entry-wise relative tolerance between a record's copy (or a runtime array) and the value rebuilt from the file:
``|a - b| <= COPY_RTOL |b| + COPY_ATOL_REL max |b|``. Default 0, bit for bit: both are computed by the same
operations on the same doubles (YAML round-trips every double), and the gains have entries of rounding size
(1e-17) whose edit still changes what the runtime outputs."""

COPY_ATOL_REL = 0.0
"""The absolute part of that tolerance, relative to the array's largest entry (default 0, as ``COPY_RTOL``)."""

SUBSPACE_RTOL = 1e-12
"""Largest entry of ``(I - W W^T) G`` relative to the largest entry of the gain ``G`` (an estimator's gain acts on
its mode's observable subspace; exactly 0 when ``W`` is made of coordinate axes, rounding otherwise)."""

BASIS_TOLERANCE = 1e-9
"""Largest entry of ``W^T W - I``, and of the difference between ``W W^T`` and the projector on the observable
subspace of the scaled continuous ``(A, C)`` (singular values below ``BASIS_TOLERANCE`` times the largest count as
zero)."""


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
    Z0_P = (bounds.mismatch_forcing_P_norm(P, mism) + W_P) * bounds.ultimate_factor(time, rate) \
        + bounds.ball_forcing_P_norm(P, matrix(data, "jump_direction"), float(data["jump_magnitude"]))
    lhs = bounds.detection_delay_lhs(C, P, Z0_P, _floor(data, A, C, G, P), time, rate, float(data["delay_s"]),
                                     float(data["sample_time_s"]))
    return lhs, float(data["sigma"]), "lhs: bound on ||delta_i|| after Delta in mode i; rhs: sigma"


class DwellTimeNotCertified(ValueError):
    """A dwell-time record's data do not certify (a failed inequality, not malformed data)."""


def check_dwell_time(data: dict, tol: float) -> tuple[float, float, str]:
    try:
        rho, Z = dwell_time_rho_Z(data)
    except DwellTimeNotCertified as err:
        return math.inf, float(data["rho_required"]), str(err)
    stored_Z = float(data.get("ultimate_bound", math.inf))
    if not math.isfinite(Z) or Z > stored_Z * (1 + 1e-9) + 1e-12:
        return math.inf, float(data["rho_required"]), f"ultimate bound Z = {Z:.6g} exceeds the stored {stored_Z:.6g}"
    return rho, float(data["rho_required"]), f"lhs: rho = sqrt(mu) decay(D - Delta) growth(Delta); Z = {Z:.6g}"


def dwell_time_rho_Z(data: dict) -> tuple[float, float]:
    """(rho, Z) of a dwell-time record's data, recomputed from its matrices at its ``dwell_s`` and ``delay_s``
    (discrete: with its windows of any length, ``loss_torque`` and ``entry_torque``).

    Raises
    ------
    DwellTimeNotCertified
        The data do not certify (a block's common-P decay fails, the entry schedule or the impact cycle cannot be
        bounded), with the reason.
    ValueError
        P is not symmetric positive definite.
    """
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
                raise DwellTimeNotCertified(f"the common-P decay of {block['mode']} does not hold")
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
            raise DwellTimeNotCertified("an entry gain schedule is a discrete-time construct")
        n_right = bounds.right_mode_samples(float(data["dwell_s"]), float(data["delay_s"]),
                                            float(data["sample_time_s"]))
        try:
            entry = bounds.worst_entry_schedule_terms(P, entry_closed, closed, n_bar, F, float(data["load_rate_bound"]),
                                                      W_P, rate, n_right, steady_varies=scheduled)
        except ValueError as err:
            raise DwellTimeNotCertified(f"entry schedule: {err}") from None
    impact = None
    if "impact_resets" in data:
        try:
            impact = _impact_cycle(data, P, rate, closed, vertices, entry_closed, scheduled, W_P, entry)
        except ValueError as err:
            raise DwellTimeNotCertified(f"impact cycle: {err}") from None
    windows = None
    if "loss_torque" in data:  # discrete: every switch identified at any time (bounds.dwell_time_bound)

        def forcings(key: str) -> list[tuple[np.ndarray, np.ndarray]]:
            return [(matrix(f, "directions"), np.asarray(f["box"], dtype=float)) for f in data[key]]

        i_hs = int(np.flatnonzero(matrix(data, "jump_direction")[:, 0])[0])
        windows = bounds.any_time_windows(P, vertices, i_hs, (forcings("loss_forcing"), float(data["loss_torque"])),
                                          (forcings("entry_forcing"), float(data["entry_torque"])))
    rho, Z = bounds.dwell_time_bound(
        time=time, rate=rate, window_growth=growth, window_forcing=forcing, mu=mu, dwell_s=float(data["dwell_s"]),
        delay_s=float(data["delay_s"]), sample_time_s=float(data["sample_time_s"]), V_P=V_P, W_P=W_P, J_P=J_P,
        P_inv_sqrt_norm=bounds.spectral_norm(bounds.inv_sqrtm_psd(P)), entry=entry, impact=impact, windows=windows,
    )
    return float(rho), float(Z)


def _impact_cycle(data: dict, P: np.ndarray, rate: float, closed: list[np.ndarray], vertices: list[np.ndarray],
                  entry_closed: list[tuple[list[np.ndarray], list[np.ndarray]]], scheduled: bool, W_P: float,
                  entry: tuple[float, float] | None) -> bounds.ImpactCycle:
    """The impact cycle of a discrete dwell-time record, from its resets into contact and the blocks' closed loops:
    per reset ``R`` into mode ``to``, the stay of ``right_mode_samples + beta`` samples after it for every re-run
    length ``beta <= impact_backdate_samples`` (:func:`bounds.impact_stay_terms`), the worst over the resets."""
    if data["time"] != "discrete":
        raise ValueError("the impact reset and re-run are the discrete runtime's")
    n_right = bounds.right_mode_samples(float(data["dwell_s"]), float(data["delay_s"]), float(data["sample_time_s"]))
    per_block = len(vertices) // len(closed)
    n = P.shape[0]
    i_hs = int(np.flatnonzero(matrix(data, "jump_direction")[:, 0])[0])
    e_hs = np.eye(n)[:, [i_hs]]
    contracts, forcings, mus = [], [], []
    for r in data["impact_resets"]:
        to, R = int(r["to"]), matrix(r, "R")
        steady = vertices[to * per_block:(to + 1) * per_block]
        c, f = bounds.impact_stay_terms(P, R, e_hs, entry_closed[to][0], steady, rate, n_right,
                                        int(data["impact_backdate_samples"]), scheduled)
        contracts.append(c)
        forcings.append(f)
        mus.append(bounds.switching_gain_mu([P], [(0, 0, R)]))
    noise = entry[1] if entry is not None else W_P * bounds.ultimate_factor("discrete", rate)
    return bounds.ImpactCycle(contract=max(contracts), noise_sum=noise, forcing_gain=max(forcings),
                              forcing_magnitude=float(data["impact_forcing_magnitude"]),
                              reset_gain=bounds.spectral_norm(bounds.sqrtm_psd(P) @ e_hs), mu=max(mus))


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



def _close(a: Any, b: Any, rtol: float = COPY_RTOL, atol_rel: float = COPY_ATOL_REL) -> bool:
    """Entry-wise equality to rounding: same shape, ``|a - b| <= rtol |b| + atol_rel max |b|``."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if a.shape != b.shape:
        return False
    if b.size == 0:
        return True
    scale = float(np.max(np.abs(b)))
    return bool(np.all(np.abs(a - b) <= rtol * np.abs(b) + atol_rel * scale))


def _differences(stored: Any, rebuilt: Any, path: str, rtol: float = COPY_RTOL,
                 atol_rel: float = COPY_ATOL_REL) -> list[str]:
    """The dotted paths where ``stored`` differs from ``rebuilt`` (numbers and arrays to rounding, text exactly).

    Mappings are compared key by key (a key of ``rebuilt`` missing from ``stored`` is a difference; extra stored
    keys are not compared); lists of mappings with a ``plant_mode`` or ``mode`` key are paired by that label, not
    by position.
    """
    if isinstance(rebuilt, dict):
        if not isinstance(stored, dict):
            return [path]
        out = []
        for key, value in rebuilt.items():
            where = f"{path}.{key}" if path else str(key)
            out += [f"{where} (missing)"] if key not in stored else _differences(stored[key], value, where, rtol,
                                                                                 atol_rel)
        return out
    if isinstance(rebuilt, str | bool) or rebuilt is None:
        return [] if stored == rebuilt and type(stored) is type(rebuilt) else [path]
    if isinstance(rebuilt, list | tuple) and rebuilt and all(isinstance(v, dict) for v in rebuilt):
        if not isinstance(stored, list | tuple) or not all(isinstance(v, dict) for v in stored):
            return [path]
        label = next((k for k in ("plant_mode", "mode") if all(k in v for v in rebuilt)), None)
        if label is None:
            if len(stored) != len(rebuilt):
                return [f"{path} (length)"]
            return [d for j, (a, b) in enumerate(zip(stored, rebuilt, strict=True))
                    for d in _differences(a, b, f"{path}[{j}]", rtol, atol_rel)]
        mine = [v.get(label) for v in stored]
        want = [v[label] for v in rebuilt]
        if sorted(map(str, mine)) != sorted(map(str, want)):
            return [f"{path} (the {label}s {', '.join(map(str, mine)) or 'none'} against "
                    f"{', '.join(map(str, want)) or 'none'})"]
        return [d for b in rebuilt for d in _differences(stored[mine.index(b[label])], b,
                                                          f"{path}[{label}={b[label]}]", rtol, atol_rel)]
    if isinstance(rebuilt, list | tuple) and rebuilt and isinstance(rebuilt[0], list | tuple | np.ndarray) \
            and np.asarray(rebuilt[0]).ndim == 2:  # a list of matrices (an entry schedule)
        if not isinstance(stored, list | tuple) or len(stored) != len(rebuilt):
            return [f"{path} (length)"]
        return [d for j, (a, b) in enumerate(zip(stored, rebuilt, strict=True))
                for d in _differences(a, b, f"{path}[{j}]", rtol, atol_rel)]
    try:
        a = np.asarray(stored, dtype=float)
    except (TypeError, ValueError):
        return [path]
    b = np.asarray(rebuilt, dtype=float)
    if a.shape != b.shape:
        return [f"{path} (shape)"]
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        return [] if np.array_equal(a, b) else [path]
    return [] if _close(a, b, rtol, atol_rel) else [path]


def resolve(doc: GainDocument, path: str) -> Any:
    """The value at a dotted path of the gain file (``modes.traverse.detection_discrete.L``).

    Parameters
    ----------
    doc : GainDocument
        The gain file.
    path : str
        Dotted path: mapping keys and schema field names.

    Returns
    -------
    The typed value (an array, a number, a tuple of arrays, or None for an absent optional field).

    Raises
    ------
    KeyError
        No such key or field.
    """
    obj: Any = doc
    for part in path.split("."):
        if isinstance(obj, dict):
            obj = obj[part]
        elif hasattr(obj, "__dataclass_fields__") and part in obj.__dataclass_fields__:
            obj = getattr(obj, part)
        else:
            raise KeyError(f"no '{part}' in {path}")
    return obj


@dataclass(frozen=True)
class ExpectedRecord:
    """A record the file's spec requires: its kind, time, mode, gain family and the paths it is about."""

    id: str
    kind: str
    time: str
    mode: str | None
    family: str | None
    subjects: dict[str, str]


def expected_records(doc: GainDocument) -> dict[str, ExpectedRecord]:
    """The records a gain file must hold, by id (the list of docs/certificates.md).

    Per time family and mode: ``decay/detection``, ``threshold`` (unless the spec fixes ``threshold``),
    ``detection_delay``, ``decay/estimation`` and, when the estimators have a loaded gain, ``decay/estimation_loaded``;
    per time family ``dwell_time``.

    Parameters
    ----------
    doc : GainDocument
        The gain file.

    Returns
    -------
    dict
        ``{id: ExpectedRecord}`` in the order synthesis writes them.
    """
    out: dict[str, ExpectedRecord] = {}
    for time in TIMES:
        for mode in MODE_LABELS:
            kinds = ["decay", "threshold", "detection_delay"] if doc.spec.threshold is None else \
                ["decay", "detection_delay"]
            for kind in kinds:
                rid = f"decay/detection/{time}/{mode}" if kind == "decay" else f"{kind}/{time}/{mode}"
                out[rid] = ExpectedRecord(rid, kind, time, mode, "detection" if kind == "decay" else None,
                                          rec.detection_subjects(kind, time, mode))
        for mode in MODE_LABELS:
            e = doc.modes[mode].estimation(time)
            for family in ("estimation", "estimation_loaded") if e.G_loaded is not None else ("estimation",):
                rid = f"decay/{family}/{time}/{mode}"
                out[rid] = ExpectedRecord(rid, "decay", time, mode, family, rec.estimation_subjects(family, time, mode))
        est = [doc.modes[m].estimation(time) for m in MODE_LABELS]
        subjects = rec.dwell_subjects(time, MODE_LABELS, any(e.G_loaded is not None for e in est),
                                      any(e.G_entry is not None for e in est))
        out[f"dwell_time/{time}"] = ExpectedRecord(f"dwell_time/{time}", "dwell_time", time, None, None,
                                                   {p: p for p in subjects})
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


ENVELOPE_COORDINATES = ("T_m_N_m", "omega_m_rad_s", "twist_rate_rad_s", "T_hs_N_m", "T_load_N_m")
"""The envelope's coordinates: ``[T_m, omega_m, omega_m / i - omega_w, T_hs, T_load]``."""


def _envelope_map(doc: GainDocument) -> np.ndarray:
    """x~ = E xi for the envelope coordinates [T_m, omega_m, omega_m / i - omega_w, T_hs, T_load]."""
    i = float(doc.parameters.driveline["gear_ratio"])
    E_phys = np.array([[1, 0, 0, 0, 0], [0, 1, 0, 0, 0], [0, 1 / i, -1, 0, 0], [0, 0, 0, 1, 0], [0, 0, 0, 0, 1]],
                      dtype=float)
    return np.linalg.solve(doc.S_x, E_phys)


def _mismatches(doc: GainDocument, models: dict, mode: str, W: np.ndarray, time: str) -> list[dict[str, Any]]:
    """The forcing ``W^T (A_j - A_i) E xi + W^T (B_j - B_i) u`` of an error in ``mode`` by a plant in each mode j
    whose model differs, with the spec's envelope boxes (``T_hs = 0`` in the traverse)."""
    env = doc.spec.envelope
    E = _envelope_map(doc)
    box = np.array([env[k] for k in ENVELOPE_COORDINATES], dtype=float)
    u_box = np.array([env["T_m_ref_N_m"], env["T_hb_N_m"]], dtype=float)
    Ai, Bi = models[mode][time]["A"], models[mode][time]["B"]
    items = []
    for j in MODE_LABELS:
        Aj, Bj = models[j][time]["A"], models[j][time]["B"]
        M, N = W.T @ (Aj - Ai) @ E, W.T @ (Bj - Bi)
        if not (np.any(M) or np.any(N)):
            continue
        x_box = box.copy()
        if j == "traverse":
            x_box[ENVELOPE_COORDINATES.index("T_hs_N_m")] = 0.0
        items.append({"plant_mode": j, "M": M, "x_box": x_box, "N": N, "u_box": u_box.copy()})
    return items


def _noise_radius(doc: GainDocument) -> float:
    return noise_radius(doc.parameters.to_dict(), doc.spec.noise_sigmas,
                        {n: doc.scaling.outputs[n] for n in doc.output_names})


def rebuild_record(doc: GainDocument, expected: ExpectedRecord, stored: CertificateRecord,
                   models: dict[str, dict[str, dict[str, np.ndarray]]] | None = None
                   ) -> tuple[dict[str, Any], dict[str, Any]]:
    """A record's ``data`` and ``assumptions`` rebuilt from the gain file: the arrays it names, the spec and the
    parameters (never from the record's copies).

    Parameters
    ----------
    doc : GainDocument
        The gain file.
    expected : ExpectedRecord
        What the record must be (:func:`expected_records`).
    stored : CertificateRecord
        The stored record; only its claimed ultimate bound is not rebuilt (it is read from ``estimation.<time>``).
    models : dict, optional
        :func:`scaled_models` of ``doc``, if already computed.

    Returns
    -------
    data, assumptions : dict
        Matrices as numpy arrays.
    """
    models = models if models is not None else scaled_models(doc)
    spec, time, mode = doc.spec, expected.time, expected.mode
    n_bar = _noise_radius(doc)
    d_bar = spec.load_rate_bound_N_m_per_s
    rk = rec.rate_key(time)
    get = {key: resolve(doc, path) for key, path in expected.subjects.items()}
    if expected.family == "detection" or expected.kind in ("threshold", "detection_delay"):
        data = {k: get[k] for k in ("A", "C", "gain", "P", "W", rk)}
        if expected.kind == "decay":
            data["gain_family"] = "detection"
            return data, rec.decay_assumptions()
        noise = {"F": get["F"], "noise_radius": n_bar, "load_rate_bound": d_bar}
        if expected.kind == "threshold":
            sigma = get["sigma"] * (1 + rec.THRESHOLD_RHS_SLACK)
            data.update(noise, threshold_factor=spec.threshold_factor, sigma=sigma)
            return data, rec.threshold_assumptions(n_bar, spec.noise_sigmas, d_bar)
        i_hs = doc.state_index("T_hs_N_m")
        jump = spec.envelope["T_hs_jump_N_m"] / doc.scaling.states["T_hs_N_m"] if mode != "traverse" else 0.0
        data.update(noise, mismatches=_mismatches(doc, models, mode, get["W"], time), delay_s=spec.detection_delay_s,
                    sample_time_s=spec.sample_time_s, sigma=get["sigma"],
                    jump_direction=get["W"].T @ np.eye(get["W"].shape[0])[:, [i_hs]], jump_magnitude=float(jump))
        return data, rec.detection_delay_assumptions(spec.detection_delay_s, get["sigma"], spec.envelope, n_bar, d_bar)
    if expected.kind == "decay":  # the continuous-state observer
        # A and C as synthesis computed them (the model on W); the runtime's A and C are tied to the same model
        # bit for bit by check_runtime_arrays
        W, m = get["W"], models[mode][time]
        data = {"A": W.T @ m["A"] @ W, "C": m["C"] @ W, "gain": W.T @ get["gain"], "P": W.T @ get["P"] @ W,
                "W": W, rk: get[rk], "gain_family": expected.family}
        return data, rec.decay_assumptions()
    # dwell time
    summary = doc.estimation[time]
    blocks, closed_loops, resets = [], [], []
    for label in MODE_LABELS:
        W = doc.modes[label].W
        e = doc.modes[label].estimation(time)
        m = models[label][time]
        block = {"mode": label, "A": W.T @ m["A"] @ W, "C": m["C"] @ W, "gain": W.T @ e.G, "W": W}
        if e.G_loaded is not None:
            block["loaded_gain"] = W.T @ e.G_loaded
        if e.G_entry is not None:
            block["entry_gains"] = [W.T @ G for G in e.G_entry]
        blocks.append(block)
        closed_loops.append({"mode": label, "A_cl": e.A - e.G @ e.C, "gain": e.G})
    n = summary.P.shape[0]
    for a, to in enumerate(MODE_LABELS):  # the observer's switch into ``to`` resets what its subspace excludes
        W = doc.modes[to].W
        for b, frm in enumerate(MODE_LABELS):
            if frm != to:
                resets.append({"to": a, "from": b, "R": W @ W.T if W.shape[1] < n else np.eye(n)})
    i_hs = doc.state_index("T_hs_N_m")
    data = {"P": summary.P, rk: getattr(summary, rk), "blocks": blocks, "closed_loops": closed_loops,
            "resets": resets, "mismatches": [_mismatches(doc, models, m, np.eye(n), time) for m in MODE_LABELS],
            "noise_radius": n_bar, "F": models["positive_contact"][time]["F"], "load_rate_bound": d_bar,
            "jump_direction": np.eye(n)[:, [i_hs]],
            "jump_magnitude": spec.envelope["T_hs_jump_N_m"] / doc.scaling.states["T_hs_N_m"],
            "dwell_s": spec.min_dwell_s, "delay_s": spec.detection_delay_s, "sample_time_s": spec.sample_time_s,
            "rho_required": math.exp(-spec.convergence_rate_per_s * spec.min_dwell_s),
            "ultimate_bound": summary.ultimate_bound * (1 + rec.ULTIMATE_BOUND_SLACK)
            if math.isfinite(summary.ultimate_bound) else math.inf}
    if time == "discrete":
        data.update(_impact_rebuilt(doc, n))
        from hybridcert.certificates.band import entry_forcing, loss_forcing

        Ts, S_hs = doc.sample_time_s, doc.scaling.states["T_hs_N_m"]
        contact = [m for m in MODE_LABELS if m != "traverse"]
        A_t = models["traverse"]["continuous"]["A"]
        data["loss_torque"] = spec.envelope["loss_window_torque_N_m"] / S_hs
        data["loss_forcing"] = [dict(zip(("directions", "box"), loss_forcing(models[m]["continuous"]["A"], i_hs, Ts),
                                         strict=True), mode=m) for m in contact]
        data["entry_torque"] = spec.envelope["entry_window_torque_N_m"] / S_hs
        data["entry_forcing"] = [dict(zip(("directions", "box"),
                                          entry_forcing(A_t, models[m]["continuous"]["A"], i_hs, Ts), strict=True),
                                      mode=m) for m in contact]
    del stored  # the claim is the summary's, not the record's copy (which must equal it)
    return data, rec.dwell_assumptions(spec.min_dwell_s, spec.detection_delay_s, spec.convergence_rate_per_s,
                                       spec.envelope, n_bar, d_bar)


def _impact_rebuilt(doc: GainDocument, n: int) -> dict[str, Any]:
    """The discrete dwell record's impact data from the runtime constants (``c``, ``i``, ``impact_shaft_torque``,
    ``impact_backdate_samples``), the scaling and the spec's envelope; empty when both settings are off."""
    rt, env = doc.runtime, doc.spec.envelope
    if not (rt.impact_shaft_torque or rt.impact_backdate_samples > 0):
        return {}
    S = doc.scaling.states
    i_hs, i_wm, i_ww = (doc.state_index(k) for k in ("T_hs_N_m", "omega_m_rad_s", "omega_w_rad_s"))
    R = bounds.impact_reset_map(n, i_hs, i_wm, i_ww, damping_N_m_s_per_rad=rt.half_shaft_damping_N_m_s_per_rad,
                                gear_ratio=rt.gear_ratio, S_T_hs=S["T_hs_N_m"], S_omega_m=S["omega_m_rad_s"],
                                S_omega_w=S["omega_w_rad_s"], shaft_torque=rt.impact_shaft_torque)
    frm = MODE_LABELS.index("traverse")
    return {"impact_shaft_torque": rt.impact_shaft_torque, "impact_backdate_samples": rt.impact_backdate_samples,
            "impact_resets": [{"to": a, "from": frm, "R": R} for a, m in enumerate(MODE_LABELS) if m != "traverse"],
            "impact_forcing_magnitude": bounds.impact_forcing_magnitude(
                entry_torque_N_m=env["entry_window_torque_N_m"], twist_rate_rad_s=env["twist_rate_rad_s"],
                damping_N_m_s_per_rad=rt.half_shaft_damping_N_m_s_per_rad, S_T_hs=S["T_hs_N_m"],
                shaft_torque=rt.impact_shaft_torque, T_hs_max_N_m=env["T_hs_N_m"])}


def _result(rid: str, kind: str, time: str, mode: str | None, problems: list[str], what: str) -> CheckResult:
    """A consistency result: holds when ``problems`` is empty, else names them."""
    ok = not problems
    note = what if ok else f"{what}: differs at " + ", ".join(problems)
    return CheckResult(id=rid, kind=kind, time=time, mode=mode, lhs=float(len(problems)), rhs=0.0, holds=ok,
                       stored_holds=None, note=note)


def check_record_set(doc: GainDocument) -> list[CheckResult]:
    """The records are those the file's spec requires (:func:`expected_records`), each once, none unknown."""
    expected = expected_records(doc)
    ids = [r.id for r in doc.certificates]
    missing = [rid for rid in expected if rid not in ids]
    unknown = [rid for rid in ids if rid not in expected]
    twice = sorted({rid for rid in ids if ids.count(rid) > 1})
    return [
        _result("record_set/complete", "record_set", "both", None,
                [f"{rid} (missing)" for rid in missing] + [f"{rid} (not a record of this spec)" for rid in unknown],
                f"the {len(expected)} records the spec requires (kinds x modes x time families)"),
        _result("record_set/unique", "record_set", "both", None, [f"{rid} (more than once)" for rid in twice],
                "every record id once"),
    ]


def _observable_projector(A: np.ndarray, C: np.ndarray, rank_rtol: float = BASIS_TOLERANCE) -> np.ndarray:
    """The orthogonal projector on the observable subspace of ``(A, C)`` (the row space of the observability
    matrix of ``(A / ||A||, C)``, which has the same subspace and a better conditioning)."""
    n = A.shape[0]
    An = A / max(float(np.linalg.norm(A, 2)), 1e-300)
    blocks, M = [], C
    for _ in range(n):
        blocks.append(M / max(float(np.linalg.norm(M, 2)), 1e-300))
        M = M @ An
    _, s, Vt = np.linalg.svd(np.vstack(blocks))
    r = int(np.sum(s > rank_rtol * s[0])) if s.size and s[0] > 0 else 0
    V = Vt[:r].T
    return V @ V.T


def check_runtime_arrays(doc: GainDocument, models: dict[str, dict[str, dict[str, np.ndarray]]] | None = None,
                         basis_tolerance: float = BASIS_TOLERANCE, subspace_rtol: float = SUBSPACE_RTOL
                         ) -> list[CheckResult]:
    """The runtime arrays that no record is about are the file's models, per mode.

    The observable basis ``W`` is orthonormal and spans the observable subspace of the scaled continuous
    ``(A, C)``; the generators' ``A, B, F, C`` are the scaled models restricted to ``W``; the estimators' ``A, B,
    C`` are ``W A_o W^T, W B_o`` and the scaled ``C``; the estimators' gains ``G``, ``G_entry``, ``G_loaded`` act on
    the observable subspace only (``(I - W W^T) G = 0``). The restrictions are compared entry for entry with
    :data:`COPY_RTOL` (bit for bit: synthesis wrote them with the same operations).

    Parameters
    ----------
    doc : GainDocument
        The gain file.
    models : dict, optional
        :func:`scaled_models` of ``doc``.
    basis_tolerance : float
        Tolerance of the basis tests (:data:`BASIS_TOLERANCE`).
    subspace_rtol : float
        Largest entry of ``(I - W W^T) G`` relative to the largest of ``G`` (:data:`SUBSPACE_RTOL`).

    Returns
    -------
    list of CheckResult
        One per mode, ``runtime_consistency/<mode>``.
    """
    models = models if models is not None else scaled_models(doc)
    out = []
    for label, entry in doc.modes.items():
        W, where, problems = entry.W, f"modes.{label}", []
        n, k = W.shape
        if not np.all(np.abs(W.T @ W - np.eye(k)) <= basis_tolerance):
            problems.append(f"{where}.observable_basis (not orthonormal)")
        m_c = models[label]["continuous"]
        if not np.all(np.abs(_observable_projector(m_c["A"], m_c["C"], basis_tolerance) - W @ W.T)
                      <= basis_tolerance):
            problems.append(f"{where}.observable_basis (not the observable subspace of the scaled (A, C))")
        off = np.eye(n) - W @ W.T
        for time in TIMES:
            m = models[label][time]
            A_o, B_o = W.T @ m["A"] @ W, W.T @ m["B"]
            d, base = entry.detection(time), f"{where}.detection_{time}"
            for key, want in (("A", A_o), ("B", B_o), ("F", W.T @ m["F"]), ("C", m["C"] @ W)):
                if not _close(getattr(d, key), want):
                    problems.append(f"{base}.{key}")
            e, base = entry.estimation(time), f"{where}.estimation_{time}"
            for key, want in (("A", W @ A_o @ W.T), ("B", W @ B_o), ("C", m["C"])):
                if not _close(getattr(e, key), want):
                    problems.append(f"{base}.{key}")
            gains = [("G", e.G)] + ([("G_loaded", e.G_loaded)] if e.G_loaded is not None else []) \
                + [(f"G_entry[{j}]", G) for j, G in enumerate(e.entry_gains)]
            for key, G in gains:
                if np.any(np.abs(off @ G) > subspace_rtol * float(np.max(np.abs(G), initial=0.0))):
                    problems.append(f"{base}.{key} (acts off the observable subspace)")
        out.append(_result(f"runtime_consistency/{label}", "runtime_consistency", "both", label, problems,
                           "the runtime's generators and estimators are the file's models on the observable basis"))
    return out


def check_runtime_constants(doc: GainDocument, parameters: dict | None = None,
                            tolerance: float = MODEL_TOLERANCE) -> list[CheckResult]:
    """The runtime constants against the parameters, and the sample time, scaling, load schedule, noise radius and
    required rho against the spec.

    Parameters
    ----------
    doc : GainDocument
        The gain file.
    parameters : dict, optional
        The parameter set to compare the constants with (default: the file's).
    tolerance : float
        Largest relative difference (:data:`MODEL_TOLERANCE`).

    Returns
    -------
    list of CheckResult
        ``model_consistency/runtime_constants`` (against the parameters) and ``runtime_consistency/spec``.
    """
    params = parameters if parameters is not None else doc.parameters.to_dict()
    source = "the given parameters" if parameters is not None else "the file's parameters"
    rt, spec, d = doc.runtime, doc.spec, params["driveline"]
    k, c = "half_shaft_stiffness_N_m_per_rad", "half_shaft_damping_N_m_s_per_rad"

    def differs(a: float, b: float) -> bool:
        return not abs(a - b) <= tolerance * max(abs(b), 1e-300)

    problems = [f"runtime.{name} ({value:.10g}, expected {want:.10g})" for name, value, want in (
        ("gear_ratio", rt.gear_ratio, d["gear_ratio"]),
        ("backlash_half_gap_rad", rt.backlash_half_gap_rad, d["backlash_half_gap_rad"]),
        (k, rt.half_shaft_stiffness_N_m_per_rad, d[k]),
        (c, rt.half_shaft_damping_N_m_s_per_rad, d[c]),
        ("T_hb_N_m_per_Pa", rt.T_hb_N_m_per_Pa, brake_gain(params)),
    ) if differs(value, want)]
    out = [_result("model_consistency/runtime_constants", "model_consistency", "continuous", None, problems,
                   f"the runtime constants (gear ratio, backlash gap, shaft stiffness and damping, brake gain) are "
                   f"those of {source}")]
    problems = []
    if differs(doc.sample_time_s, spec.sample_time_s):
        problems.append("sample_time_s")
    for group in ("states", "outputs"):
        for name, value in getattr(doc.scaling, group).items():
            if name not in spec.error_scale or differs(value, spec.error_scale[name]):
                problems.append(f"scaling.{group}.{name}")
    loaded = spec.kalman.loaded if spec.kalman is not None else None
    if rt.load_schedule_N_m is not None and (
            loaded is None or any(differs(a, b) for a, b in zip(rt.load_schedule_N_m, loaded.schedule_N_m,
                                                                strict=True))):
        problems.append("runtime.load_schedule_N_m")
    if differs(doc.noise_radius, _noise_radius(doc)):
        problems.append("noise_radius")
    for time in TIMES:
        if differs(doc.estimation[time].rho_required, math.exp(-spec.convergence_rate_per_s * spec.min_dwell_s)):
            problems.append(f"estimation.{time}.rho_required")
    out.append(_result("runtime_consistency/spec", "runtime_consistency", "both", None, problems,
                       "the sample time, scaling, load schedule, noise radius and required rho are the spec's"))
    return out


def sampled_consistency(doc: GainDocument) -> list[CheckResult]:
    """The stored sampled models are the ZOH of the stored continuous ones at the file's sample time (the
    exponential by :func:`bounds.expm`, numpy only)."""
    Ts = doc.sample_time_s
    out = []
    for label, entry in doc.modes.items():
        A = entry.continuous.A
        BF = np.hstack([entry.continuous.B, entry.continuous.F])
        n, m = A.shape[0], BF.shape[1]
        Mx = np.zeros((n + m, n + m))
        Mx[:n, :n], Mx[:n, n:] = A, BF
        Ex = bounds.expm(Mx * Ts)
        Ad = entry.sampled.A
        BFd = np.hstack([entry.sampled.B, entry.sampled.F])
        worst = max(float(np.max(np.abs(Ad - Ex[:n, :n]))), float(np.max(np.abs(BFd - Ex[:n, n:]))))
        out.append(CheckResult(
            id=f"model_consistency/sampled/{label}", kind="model_consistency", time="discrete", mode=label,
            lhs=worst, rhs=MODEL_TOLERANCE, holds=worst <= MODEL_TOLERANCE, stored_holds=None,
            note=f"max difference of the stored sampled model from the ZOH of the continuous one at {Ts:g} s",
        ))
    return out


def _sources(expected: ExpectedRecord) -> dict[str, str]:
    """``{data key path: the gain-file path it is rebuilt from}`` of a record (to name a difference)."""
    if expected.kind != "dwell_time":
        return {f"data.{key}": path for key, path in expected.subjects.items()}
    t = expected.time
    out = {"data.P": f"estimation.{t}.P", f"data.{rec.rate_key(t)}": f"estimation.{t}.{rec.rate_key(t)}",
           "data.ultimate_bound": f"estimation.{t}.ultimate_bound"}
    for mode in MODE_LABELS:
        e = f"modes.{mode}.estimation_{t}"
        for key, field in (("A", "A"), ("C", "C"), ("gain", "G"), ("loaded_gain", "G_loaded"),
                           ("entry_gains", "G_entry")):
            out[f"data.blocks[mode={mode}].{key}"] = f"{e}.{field}"
        out[f"data.blocks[mode={mode}].W"] = f"modes.{mode}.observable_basis"
        out[f"data.closed_loops[mode={mode}].gain"] = f"{e}.G"
        out[f"data.closed_loops[mode={mode}].A_cl"] = f"{e}.A - {e}.G {e}.C"
    return out


def _named(problems: list[str], sources: dict[str, str]) -> list[str]:
    """Each difference with the gain-file path its rebuilt value comes from (when it comes from one)."""
    out = []
    for p in problems:
        key = max((k for k in sources if p == k or p.startswith(k + "[") or p.startswith(k + " ")), key=len,
                  default=None)
        out.append(f"{p} (from {sources[key]})" if key else p)
    return out


def _failed(result: CheckResult, note: str) -> CheckResult:
    return CheckResult(id=result.id, kind=result.kind, time=result.time, mode=result.mode, lhs=math.inf,
                       rhs=result.rhs, holds=False, stored_holds=result.stored_holds, note=note)


def check_document_record(doc: GainDocument, record: CertificateRecord,
                          expected: dict[str, ExpectedRecord] | None = None,
                          models: dict[str, dict[str, dict[str, np.ndarray]]] | None = None) -> CheckResult:
    """One record of a gain file, recomputed from the runtime arrays it names and the spec.

    The record fails if it is not one the spec requires, if its kind, time, mode or ``runtime_arrays`` are not
    those of its id, if a copy in its ``data`` or ``assumptions`` differs from the rebuilt value (naming the key),
    or if the rebuilt inequality does not hold.

    Parameters
    ----------
    doc : GainDocument
        The gain file.
    record : CertificateRecord
        One of its records.
    expected, models : dict, optional
        :func:`expected_records` and :func:`scaled_models` of ``doc``, if already computed.

    Returns
    -------
    CheckResult
    """
    expected = expected if expected is not None else expected_records(doc)
    base = CheckResult(id=record.id, kind=record.kind, time=record.time, mode=record.mode, lhs=math.inf, rhs=0.0,
                       holds=False, stored_holds=record.holds, note="")
    want = expected.get(record.id)
    if want is None:
        return _failed(base, "not a record this spec requires")
    if (record.kind, record.time, record.mode) != (want.kind, want.time, want.mode):
        return _failed(base, f"kind, time or mode is not that of its id ({want.kind}, {want.time}, {want.mode})")
    named, wanted = list(record.runtime_arrays), list(want.subjects.values())
    problems = [] if named == wanted else \
        [f"runtime_arrays (names {', '.join(p for p in named if p not in wanted) or 'nothing extra'}, lacks "
         f"{', '.join(p for p in wanted if p not in named) or 'nothing'})"]
    try:
        data, assumptions = rebuild_record(doc, want, record, models)
    except (KeyError, ValueError, TypeError, AttributeError) as err:
        return _failed(base, f"cannot rebuild the record from the file: {err}")
    plain_data = rec.plain(data)
    stored = dict(record.data)
    if record.kind == "dwell_time":  # one list of mismatches per observer mode, in the automaton's order
        per_mode = stored.pop("mismatches", None)
        if not isinstance(per_mode, list) or len(per_mode) != len(MODE_LABELS):
            problems.append("data.mismatches (expected one list per mode)")
        else:
            for label, mine, rebuilt in zip(MODE_LABELS, per_mode, plain_data["mismatches"], strict=True):
                problems += _differences(mine, rebuilt, f"data.mismatches[{label}]")
        plain_data = {k: v for k, v in plain_data.items() if k != "mismatches"}
    problems += _differences(stored, plain_data, "data") \
        + _differences(dict(record.assumptions), rec.plain(assumptions), "assumptions")
    plain_data = rec.plain(data)
    result = check_record({"id": record.id, "kind": record.kind, "time": record.time, "mode": record.mode,
                           "holds": record.holds, "tolerance": record.tolerance, "data": plain_data})
    if problems:
        return _failed(result, "the record's copy differs from the value rebuilt from the file's runtime arrays, "
                               "spec and parameters: " + ", ".join(_named(problems, _sources(want))))
    if record.kind == "dwell_time" and result.holds:
        claimed = doc.estimation[record.time].rho
        if not abs(claimed - result.lhs) <= MODEL_TOLERANCE * max(1.0, abs(result.lhs)):
            return _failed(result, f"estimation.{record.time}.rho = {claimed:.10g} is not the recomputed "
                                   f"{result.lhs:.10g}")
    return result


def check_runtime_options(doc: GainDocument, runtime_options: Any) -> CheckResult:
    """The runtime's impact settings are the gain file's (``runtime.impact_shaft_torque``,
    ``runtime.impact_backdate_samples``), which the discrete dwell-time record covers.

    Parameters
    ----------
    doc : GainDocument
        The gain file.
    runtime_options : ObserverOptions or PackedObserver
        The options the observer runs with (``None`` for a setting: the file's), or the packed observer.

    Returns
    -------
    CheckResult
        ``runtime_consistency/options``, failed naming each setting that differs (``name: file -> run``).
    """
    differ = getattr(runtime_options, "runtime_options_differ", None)
    if differ is None:
        differ = runtime_impact_settings(doc, runtime_options)[2]
    return _result("runtime_consistency/options", "runtime_consistency", "discrete", None, list(differ),
                   "the runtime's impact settings (impact_shaft_torque, impact_backdate_samples) are the gain "
                   "file's, which the dwell-time certificate covers")


ERROR_BAND_ID = "error_band/discrete"
ROBUST_BAND_ID = "error_band/robust"


def check_error_band(doc: GainDocument) -> CheckResult:
    """``error_band``: rebuilt from the runtime arrays, the parameters and the spec (:mod:`certificates.band`), it
    must equal the stored section (to :data:`~hybridcert.certificates.band.BAND_RTOL`); lhs is the number of
    differing entries, rhs 0. The band over the parameter box (``error_band.robust``) is
    :func:`check_robust_band`'s.

    A missing section is rebuilt all the same, so that the note says why: the band cannot be certified for this
    file (the rebuild's reason), or it can and the section was removed or never written. Both fail (lhs 1): a
    file without its band is not a file whose every runtime output is certified."""
    return _band_results(doc)[0]


def check_robust_band(doc: GainDocument) -> CheckResult | None:
    """``error_band.robust``, the band over the gain file's parameter box: rebuilt from the box, the envelope and
    the same inputs as the band, it must equal the stored one (None: neither the file nor the rebuild has one)."""
    return _band_results(doc)[1]


def _band_results(doc: GainDocument) -> tuple[CheckResult, CheckResult | None]:
    from hybridcert.certificates import band as band_module

    what = ("the T_hs error band for the file's parameters (per mode and age)"
            if doc.error_band is not None and doc.error_band.robust is not None
            else "the T_hs error band the runtime outputs (per mode and age)")
    stored = doc.error_band
    robust_what = "the T_hs error band over the parameter box that the runtime outputs (error_band.robust)"

    def robust_result(diffs: list[str] | None, note: str | None = None) -> CheckResult:
        if diffs is None:
            return CheckResult(ROBUST_BAND_ID, "error_band", "discrete", None, 1.0, 0.0, False, None,
                               f"{robust_what}: {note}")
        return CheckResult(ROBUST_BAND_ID, "error_band", "discrete", None, float(len(diffs)), 0.0, not diffs, None,
                           f"{robust_what}: equal to the rebuilt band" if not diffs else
                           f"{robust_what}: differs from the band rebuilt from the gain file at "
                           + ", ".join(diffs[:5]) + (f" and {len(diffs) - 5} more" if len(diffs) > 5 else ""))

    try:
        rebuilt = band_module.error_band_data(doc)
    except band_module.BandError as err:
        outputs = "the runtime outputs no band" if stored is None else "the stored band is not certified"
        nominal = CheckResult(ERROR_BAND_ID, "error_band", "discrete", None, 1.0, 0.0, False, None,
                              f"error_band: not certified for this gain file: {err} ({outputs})")
        return nominal, (robust_result(None, f"not certified for this gain file: {err}")
                         if stored is not None and stored.robust is not None else None)
    if stored is None:  # red all the same: a file without its band is not certified in every output
        note = ("missing, although a band can be certified for this gain file (removed from it or never written; "
                "synthesize writes it)")
        return (CheckResult(ERROR_BAND_ID, "error_band", "discrete", None, 1.0, 0.0, False, None,
                            f"error_band: {note}"),
                robust_result(None, note) if rebuilt.robust is not None else None)
    diffs = _differences(stored.to_dict(), rebuilt.to_dict(), "error_band", rtol=band_module.BAND_RTOL,
                         atol_rel=band_module.BAND_RTOL)
    for key in ("band_N_m", "std_N_m"):  # the tables' lengths are part of the band
        for label, table in getattr(rebuilt, key).items():
            if len(getattr(stored, key).get(label, ())) != len(table):
                diffs.append(f"error_band.{key}.{label} (length)")
    robust_diffs = [d for d in diffs if d.startswith("error_band.robust")]
    diffs = [d for d in diffs if not d.startswith("error_band.robust")]
    note = (f"{what}: equal to the rebuilt band" if not diffs
            else f"{what}: differs from the band rebuilt from the gain file at " + ", ".join(diffs[:5])
            + (f" and {len(diffs) - 5} more" if len(diffs) > 5 else ""))
    nominal = CheckResult(ERROR_BAND_ID, "error_band", "discrete", None, float(len(diffs)), 0.0, not diffs, None,
                          note)
    if stored.robust is None and rebuilt.robust is None:
        return nominal, None
    if stored.robust is None:
        return nominal, robust_result(None, "missing, although the gain file has a parameter box (removed from the "
                                            "file or never written)")
    if rebuilt.robust is None:
        return nominal, robust_result(None, "stored, but the gain file has no parameter box to rebuild it from")
    return nominal, robust_result(robust_diffs)


def check_gain_file(gain_file: GainDocument | dict[str, Any], parameters: dict | None = None,
                    runtime_options: Any = None) -> list[CheckResult]:
    """Every consistency check and every certificate record of a gain file, recomputed from what the runtime runs.

    Parameters
    ----------
    gain_file : GainDocument or dict
        The gain file (:func:`~hybridcert.observer.gainfile.read_gain_document`; a plain mapping is read through
        the schema).
    parameters : dict, optional
        A parameter set to check the models and runtime constants against instead of the file's.
    runtime_options : ObserverOptions or PackedObserver, optional
        The options an observer runs the file with: adds ``runtime_consistency/options``, failed when its impact
        settings are not the file's (:func:`check_runtime_options`).

    Returns
    -------
    list of CheckResult
        The model checks (closed form, ZOH, runtime constants), the spec and runtime-array consistency (and the
        runtime options, if given), the record set (complete, unique), then one result per record.

    Raises
    ------
    GainFileError
        A mapping that is not a valid gain file.
    """
    doc = as_gain_document(gain_file)
    models = scaled_models(doc)
    results = (check_models(doc, parameters) + sampled_consistency(doc) + check_runtime_constants(doc, parameters)
               + check_runtime_arrays(doc, models)
               + ([check_runtime_options(doc, runtime_options)] if runtime_options is not None else [])
               + check_record_set(doc))
    expected = expected_records(doc)
    for record in doc.certificates:
        results.append(check_document_record(doc, record, expected, models))
    results += [r for r in _band_results(doc) if r is not None]
    results += parameter_box.check_parameter_box(doc, parameters)
    from hybridcert.certificates.motor_inertia import check_motor_inertia

    results += check_motor_inertia(doc)
    return results
