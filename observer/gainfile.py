"""The gain file as one typed contract (docs/design.md §6): frozen dataclasses for the whole document.

``synthesize`` builds a :class:`GainDocument` and writes it with :func:`write_gain_document`; every reader (the
runtime observer, ``check``, ``verify``, the baselines, ``codegen``, the commands) gets it from
:func:`read_gain_document` or :meth:`GainDocument.from_dict`. Arrays are numpy (read-only) in the dataclasses and
nested lists in the plain mapping: ``GainDocument.from_dict(d).to_dict() == d`` for a synthesized file.

Every defect is one :class:`GainFileError` whose one-line message names the file and the field by its dotted
path (``gains.yaml: modes.traverse.detection_discrete.L: expected a 4x3 matrix, got 4x2``). A file of an older
schema is refused with ``<file>: schema 1: re-run synthesize``: no field has a silent default.

This module depends on numpy, PyYAML and :mod:`hybridcert.base` only, so that the numpy-only runtime can import it.
"""

from __future__ import annotations

import functools
import math
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, is_dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import yaml

from hybridcert.base import HybridcertInputError, atomic_write, read_mapping

__all__ = [
    "MODE_LABELS",
    "SCHEMA_VERSION",
    "TIMES",
    "Analysis",
    "Automaton",
    "CertificateRecord",
    "Coordinates",
    "DetectionData",
    "ErrorBandData",
    "EstimationData",
    "EstimationSummary",
    "GainDocument",
    "GainFileError",
    "LinearModel",
    "ModeData",
    "MotorInertiaData",
    "ParameterBoxData",
    "Parameters",
    "Provenance",
    "RuntimeConstants",
    "Scaling",
    "Spec",
    "as_gain_document",
    "dump_gain_document",
    "read_gain_document",
    "write_gain_document",
]

SCHEMA_VERSION = 4
"""The version this module reads and writes (1: files before the typed schema, 2: records that did not name their
runtime arrays, 3: files without the T_hs error band; they are refused)."""

MODE_LABELS: tuple[str, ...] = ("negative_contact", "traverse", "positive_contact")
"""The discrete modes, in the automaton's order q1, q2, q3 (the one definition every package imports)."""

TIMES: tuple[str, ...] = ("continuous", "discrete")
"""The two design families of every gain (the runtime runs the discrete one)."""

RECORD_TIMES = ("continuous", "discrete", "both")


class GainFileError(HybridcertInputError):
    """A gain file that is missing, unreadable, of another schema, or with a missing or malformed field.

    The message is one line: the file, then the field's dotted path, then what is wrong.
    """


# ---------------------------------------------------------------------------------------------------------------
# the generic part: each dataclass field's annotation says how it is read and written


class _Invalid(Exception):
    """A defect at a dotted path (turned into :class:`GainFileError` with the file name at the top)."""

    def __init__(self, path: str, problem: str):
        super().__init__(f"{path}: {problem}")
        self.path, self.problem = path, problem


_OPTIONAL = {"omit_if_none": True}
"""Field metadata: the key may be absent from the file (``None`` here, and then left out of the mapping)."""

_NON_FINITE_OK = {"finite": False}
"""Field metadata: a number that may be infinite (a record's lhs when its claim cannot be evaluated)."""


def _join(path: str, key: str | int) -> str:
    if isinstance(key, int):
        return f"{path}[{key}]"
    return f"{path}.{key}" if path else key


def _shape_text(shape: tuple[int, ...]) -> str:
    return "x".join(str(n) for n in shape)


def _parse(tp: Any, value: Any, path: str, finite: bool = True) -> Any:
    """``value`` read as type ``tp`` (raises :class:`_Invalid` naming ``path``)."""
    origin = typing.get_origin(tp)
    if origin is types.UnionType or origin is typing.Union:
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if value is None:
            return None
        return _parse(args[0], value, path, finite)
    if tp is Any or tp is object:
        return _freeze_plain(value)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise _Invalid(path, f"expected a number, got {_kind(value)}")
        if finite and not math.isfinite(value):
            raise _Invalid(path, "expected a finite number")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise _Invalid(path, f"expected an integer, got {_kind(value)}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise _Invalid(path, f"expected true or false, got {_kind(value)}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise _Invalid(path, f"expected text, got {_kind(value)}")
        return value
    if tp is complex:
        node = _mapping(value, path)
        _no_unknown(node, ("re", "im"), path)
        return complex(_parse(float, _key(node, "re", path), _join(path, "re")),
                       _parse(float, _key(node, "im", path), _join(path, "im")))
    if tp is np.ndarray:
        return _matrix(value, path)
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, list | tuple):
            raise _Invalid(path, f"expected a list, got {_kind(value)}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_parse(args[0], v, _join(path, j), finite) for j, v in enumerate(value))
        if len(value) != len(args):
            raise _Invalid(path, f"expected a list of {len(args)} items, got {len(value)}")
        return tuple(_parse(a, v, _join(path, j), finite) for j, (a, v) in enumerate(zip(args, value, strict=True)))
    if origin is dict:
        _, item = typing.get_args(tp)
        node = _mapping(value, path)
        return {str(k): _parse(item, v, _join(path, str(k)), finite) for k, v in node.items()}
    if isinstance(tp, type) and is_dataclass(tp):
        return tp._read(value, path)
    raise TypeError(f"no reader for {tp!r} at {path}")  # a bug of this module, not of the file


def _dump(value: Any) -> Any:
    """The plain (YAML- and JSON-safe) form of a parsed value."""
    if isinstance(value, _Record):
        return value.to_dict()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, complex):
        return {"re": value.real, "im": value.imag}
    if isinstance(value, Mapping):
        return {k: _dump(v) for k, v in value.items()}
    if isinstance(value, tuple | list):
        return [_dump(v) for v in value]
    return value


def _freeze_plain(value: Any) -> Any:
    """A copy of plain data (mappings, lists, scalars), so that the document does not share the caller's."""
    if isinstance(value, Mapping):
        return {str(k): _freeze_plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_freeze_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


def _kind(value: Any) -> str:
    if value is None:
        return "nothing (null)"
    if isinstance(value, bool):
        return "true/false"
    if isinstance(value, int | float):
        return "a number"
    if isinstance(value, str):
        return "text"
    if isinstance(value, Mapping):
        return "a mapping"
    if isinstance(value, list | tuple):
        return "a list"
    return type(value).__name__


def _mapping(value: Any, path: str) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise _Invalid(path or "(top level)", f"expected a mapping, got {_kind(value)}")
    return value


def _key(node: Mapping[str, Any], key: str, path: str) -> Any:
    if key not in node:
        raise _Invalid(_join(path, key), "missing")
    return node[key]


def _no_unknown(node: Mapping[str, Any], known: typing.Iterable[str], path: str) -> None:
    extra = [str(k) for k in node if k not in set(known)]
    if extra:
        raise _Invalid(_join(path, extra[0]), "unknown field")


def _matrix(value: Any, path: str) -> np.ndarray:
    if not isinstance(value, list | tuple) or not all(isinstance(row, list | tuple) for row in value):
        raise _Invalid(path, f"expected a matrix (a list of rows), got {_kind(value)}")
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise _Invalid(path, "expected a matrix of numbers (rows of equal length)") from None
    if arr.ndim != 2:
        raise _Invalid(path, "expected a matrix of numbers (rows of equal length)")
    if not np.all(np.isfinite(arr)):
        raise _Invalid(path, "expected finite numbers (the matrix has inf or nan entries)")
    arr.setflags(write=False)
    return arr


@functools.cache
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


class _Record:
    """The mapping <-> dataclass conversion every schema class shares (the field names are the file's keys)."""

    _checks: ClassVar[tuple[str, ...]] = ()

    @classmethod
    def _read(cls, value: Any, path: str) -> Any:
        node = _mapping(value, path)
        hints = _hints(cls)
        stored = [f for f in fields(cls) if not f.metadata.get("not_in_file")]  # type: ignore[arg-type]
        _no_unknown(node, [f.name for f in stored], path)
        kwargs = {}
        for f in stored:
            where = _join(path, f.name)
            if f.name not in node:
                if f.metadata.get("omit_if_none"):
                    kwargs[f.name] = None
                    continue
                raise _Invalid(where, "missing")
            kwargs[f.name] = _parse(hints[f.name], node[f.name], where, f.metadata.get("finite", True))
        obj = cls(**kwargs)
        obj._validate(path)
        return obj

    def _validate(self, path: str) -> None:
        """Checks across fields (shapes, signs); raises :class:`_Invalid`."""

    def to_dict(self) -> dict[str, Any]:
        """The plain mapping of this part of the document (matrices as nested lists).

        Returns
        -------
        dict
            Keys in the file's order; fields absent from the file (``None`` where the key is optional) left out.
        """
        out = {}
        for f in fields(self):  # type: ignore[arg-type]
            if f.metadata.get("not_in_file"):
                continue
            value = getattr(self, f.name)
            if value is None and f.metadata.get("omit_if_none"):
                continue
            out[f.name] = _dump(value)
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], source: str = "gain file") -> Any:
        """Read this part of a gain file from its plain mapping.

        Parameters
        ----------
        data : Mapping
            The mapping as loaded from YAML or JSON.
        source : str
            The file (or other origin) named at the start of an error message.

        Returns
        -------
        The dataclass.

        Raises
        ------
        GainFileError
            A missing, unknown or malformed field, named by its dotted path.
        """
        try:
            return cls._read(data, "")
        except _Invalid as err:
            raise GainFileError(f"{source}: {err}") from None

    def __eq__(self, other: object) -> bool:
        return type(self) is type(other) and self.to_dict() == other.to_dict()  # type: ignore[attr-defined]

    __hash__ = None  # type: ignore[assignment]


def _expect(M: np.ndarray, shape: tuple[int, int], path: str) -> None:
    if M.shape != shape:
        raise _Invalid(path, f"expected a {_shape_text(shape)} matrix, got {_shape_text(M.shape)}")


def _rate_key(obj: Any, time: str, path: str) -> None:
    """Exactly the rate key of its family: ``rate_per_s`` (continuous) or ``contraction`` (discrete)."""
    want, other = ("rate_per_s", "contraction") if time == "continuous" else ("contraction", "rate_per_s")
    if getattr(obj, other) is not None:
        raise _Invalid(_join(path, other), f"not a {time}-time field (expected '{want}')")
    if getattr(obj, want) is None:
        raise _Invalid(_join(path, want), "missing")


# ---------------------------------------------------------------------------------------------------------------
# provenance, runtime constants, coordinates


@dataclass(frozen=True, eq=False)
class LmiOptionsRecord(_Record):
    """The LMI solver settings one gain family was designed with."""

    cond_max: float
    gain_norm_max: float | None
    strictness: float
    bisection_rel_tol: float
    backoff: float
    check_margin: float
    solver: str
    solver_options: dict[str, Any]


@dataclass(frozen=True, eq=False)
class Provenance(_Record):
    """Where the gains came from: package versions, solver, inputs' hashes, time (not used by any computation)."""

    packages: dict[str, str]
    solver: str
    solver_settings: Any  # "Clarabel defaults" or the solver's settings mapping
    lmi_options: dict[str, LmiOptionsRecord]  # "detection", "estimation"
    git_revision: str | None
    parameter_file: str | None
    parameter_file_sha256: str | None
    parameters_sha256: str
    spec_file: str | None
    seed: int | None
    seed_note: str
    created_utc: str
    synthesis_wall_time_s: float
    baseline: dict[str, Any] | None = field(metadata=_OPTIONAL)  # set when a baseline design replaced the gains


DEFAULT_IMPACT_SHAFT_TORQUE = True
"""The runtime option ``impact_shaft_torque`` synthesis certifies and writes to ``runtime`` (T_hs^ starts at the
impact's shaft torque on an entry into contact confirmed by the impact)."""

DEFAULT_IMPACT_BACKDATE_SAMPLES = 1
"""The runtime option ``impact_backdate_samples`` synthesis certifies and writes to ``runtime``."""


@dataclass(frozen=True, eq=False)
class RuntimeConstants(_Record):
    """What the runtime observer needs beyond the matrices, in SI units.

    ``load_schedule_N_m`` is ``(low, high)`` of ``|T_load^|`` between which the steady gain blends from ``G`` to
    ``G_loaded``; absent (None) when the estimators have no ``G_loaded``. ``impact_shaft_torque`` and
    ``impact_backdate_samples`` are the runtime's impact settings the dwell-time certificate covers (the reset
    ``T_hs^ := c (omega_m^ / i - omega_w^)`` on an entry into contact confirmed by the impact, and the samples
    re-run from the stored estimate); the runtime reads them from here.
    """

    note: str
    T_hb_N_m_per_Pa: float
    gear_ratio: float
    backlash_half_gap_rad: float
    half_shaft_stiffness_N_m_per_rad: float
    half_shaft_damping_N_m_s_per_rad: float
    load_rate_offset_N_m_per_s: float
    load_schedule_N_m: tuple[float, float] | None = field(metadata=_OPTIONAL)
    load_rate_offset_note: str
    impact_shaft_torque: bool
    impact_backdate_samples: int

    def _validate(self, path: str) -> None:
        if self.impact_backdate_samples < 0:
            raise _Invalid(_join(path, "impact_backdate_samples"), "expected an integer >= 0")
        for name in ("T_hb_N_m_per_Pa", "gear_ratio", "backlash_half_gap_rad"):
            if not getattr(self, name) > 0:
                raise _Invalid(_join(path, name), "expected a number > 0")
        for name in ("half_shaft_stiffness_N_m_per_rad", "half_shaft_damping_N_m_s_per_rad"):
            if getattr(self, name) < 0:
                raise _Invalid(_join(path, name), "expected a number >= 0")
        if self.load_schedule_N_m is not None:
            lo, hi = self.load_schedule_N_m
            if not 0 <= lo < hi:
                raise _Invalid(_join(path, "load_schedule_N_m"), "expected two numbers 0 <= low < high")

    @property
    def shaft_relaxation_s(self) -> float:
        """``c / k`` of the half-shaft: how its twist relaxes in the gap (Eq. 6); 0 for a rigid shaft."""
        k, c = self.half_shaft_stiffness_N_m_per_rad, self.half_shaft_damping_N_m_s_per_rad
        return c / k if k > 0 else 0.0


def runtime_impact_settings(document: GainDocument, options: Any) -> tuple[int, bool, tuple[str, ...]]:
    """The impact settings the runtime runs: the gain file's runtime constants, unless the options override them.

    Parameters
    ----------
    document : GainDocument
        The gain file (``runtime.impact_backdate_samples``, ``runtime.impact_shaft_torque``).
    options : ObserverOptions
        The runtime settings (any object with ``impact_backdate_samples`` and ``impact_shaft_torque``); ``None``
        (the default) for an impact setting means the file's.

    Returns
    -------
    backdate : int
        The samples re-run on an entry into contact confirmed by the impact (>= 0).
    shaft_torque : bool
        Whether that entry starts T_hs^ at the impact's shaft torque.
    differ : tuple of str
        ``"name: file -> run"`` for each setting that is not the file's.
    """
    rt = document.runtime
    file_backdate, file_torque = int(rt.impact_backdate_samples), bool(rt.impact_shaft_torque)
    backdate = file_backdate if options.impact_backdate_samples is None else \
        max(0, int(options.impact_backdate_samples))
    shaft_torque = file_torque if options.impact_shaft_torque is None else bool(options.impact_shaft_torque)
    differ = tuple(f"{name}: {a} -> {b}" for name, a, b in (
        ("impact_backdate_samples", file_backdate, backdate), ("impact_shaft_torque", file_torque, shaft_torque))
        if a != b)
    return backdate, shaft_torque, differ


@dataclass(frozen=True, eq=False)
class Coordinates(_Record):
    """The observer coordinates' names (units in the names)."""

    states: tuple[str, ...]
    outputs: tuple[str, ...]
    inputs: tuple[str, ...]
    disturbances: tuple[str, ...]
    note: str

    def _validate(self, path: str) -> None:
        for name in ("states", "outputs", "inputs", "disturbances"):
            names = getattr(self, name)
            if not names:
                raise _Invalid(_join(path, name), "expected at least one name")
            if len(set(names)) != len(names):
                raise _Invalid(_join(path, name), "a name appears twice")


@dataclass(frozen=True, eq=False)
class Scaling(_Record):
    """The diagonal scaling of the observer coordinates: ``x = S_x x~``, ``y = S_y y~``."""

    convention: str
    states: dict[str, float]
    outputs: dict[str, float]

    def _validate(self, path: str) -> None:
        for group in ("states", "outputs"):
            for name, value in getattr(self, group).items():
                if not value > 0:
                    raise _Invalid(_join(_join(path, group), name), "expected a scale > 0")


@dataclass(frozen=True, eq=False)
class AutomatonMode(_Record):
    """One discrete mode in words."""

    q: str
    invariant: str
    description: str


@dataclass(frozen=True, eq=False)
class Automaton(_Record):
    """The hybrid automaton in words: its modes and its edges (guards and reset maps)."""

    modes: dict[str, AutomatonMode]
    edges: tuple[str, ...]


@dataclass(frozen=True, eq=False)
class Parameters(_Record):
    """The powertrain parameter set the models were built from (SI units; groups of named numbers)."""

    motor: dict[str, float]
    driveline: dict[str, float]
    wheel: dict[str, float]
    vehicle: dict[str, float]
    tyre: dict[str, float]
    brake: dict[str, float]
    sensors: dict[str, float]


# ---------------------------------------------------------------------------------------------------------------
# the design spec


@dataclass(frozen=True, eq=False)
class LoadedGainSpec(_Record):
    """The tyre-load gain of the Kalman design and its schedule ``(low, high)`` on ``|T_load^|`` [N m]."""

    T_load_process_noise: float
    schedule_N_m: tuple[float, float]


@dataclass(frozen=True, eq=False)
class KalmanSpec(_Record):
    """Noise intensities and the entry schedule of the Kalman estimator design."""

    process_noise: dict[str, float]
    entry_std: dict[str, float]
    entry_samples: int
    loaded: LoadedGainSpec | None


@dataclass(frozen=True, eq=False)
class LmiBounds(_Record):
    """Bounds on the LMI designs' conditioning and gain norm."""

    detection_cond_max: float
    estimation_cond_max: float
    detection_gain_norm_max: float | None
    estimation_gain_norm_max: float | None


ENVELOPE_KEYS = ("T_m_N_m", "omega_m_rad_s", "twist_rate_rad_s", "T_hs_N_m", "T_load_N_m", "T_m_ref_N_m", "T_hb_N_m",
                 "T_hs_jump_N_m", "T_hs_loss_rate_N_m_per_s", "loss_window_torque_N_m", "entry_window_torque_N_m",
                 "T_m_lag_N_m", "motor_acceleration_rad_s2", "wheel_acceleration_rad_s2", "T_m_ref_rate_N_m_per_s",
                 "p_FW_rate_Pa_per_s")
"""The envelope's bounds that the certificates and ``check`` read (the spec's ``envelope``)."""


@dataclass(frozen=True, eq=False)
class Spec(_Record):
    """The design spec the gains were synthesized and certified for."""

    sample_time_s: float
    load_model: str  # "tyre" or "constant"
    tyre_linearisation_speed_m_s: float
    detection_delay_s: float
    min_dwell_s: float
    convergence_rate_per_s: float
    estimation_rate_per_s: float
    estimation_method: str
    kalman: KalmanSpec | None
    noise_sigmas: float
    threshold_factor: float
    threshold: float | None
    load_rate_bound_N_m_per_s: float
    envelope: dict[str, float]
    error_scale: dict[str, float]
    lmi: LmiBounds
    # identify the motor inertia in the traverse and run its model (the ``motor_inertia`` section); absent: no
    motor_inertia_identification: bool | None = field(default=None, metadata=_OPTIONAL)

    def _validate(self, path: str) -> None:
        if self.load_model not in ("tyre", "constant"):
            raise _Invalid(_join(path, "load_model"), f"expected 'tyre' or 'constant', got '{self.load_model}'")
        missing = [k for k in ENVELOPE_KEYS if k not in self.envelope]
        if missing:
            raise _Invalid(_join(path, "envelope"), f"missing {', '.join(missing)}")

    @property
    def tyre_speed_m_s(self) -> float | None:
        """The observer model's tyre linearisation speed (None: the constant-load model)."""
        return self.tyre_linearisation_speed_m_s if self.load_model == "tyre" else None


# ---------------------------------------------------------------------------------------------------------------
# the structural analysis


@dataclass(frozen=True, eq=False)
class EigenvalueGroup(_Record):
    """One eigenvalue of a mode's ``A`` with its PBH observability test."""

    eigenvalue: complex
    algebraic_multiplicity: int
    pbh_nullity: int
    unobservable_multiplicity: int
    observable: bool
    stable: bool
    sigma_observable: float
    sigma_null: float
    states: dict[str, float]  # the states the unobservable direction lies on, with weights


@dataclass(frozen=True, eq=False)
class PbhReport(_Record):
    """PBH observability and detectability of one mode's ``(A, C)``."""

    n_x: int
    state_names: tuple[str, ...]
    observability_rank: int
    observable: bool
    detectable: bool
    consistent: bool
    eigenvalues: tuple[EigenvalueGroup, ...]
    unobservable: tuple[EigenvalueGroup, ...]
    tolerances: dict[str, float]


@dataclass(frozen=True, eq=False)
class KalmanDecompositionReport(_Record):
    """Sizes and residuals of one mode's Kalman observable decomposition."""

    n_x: int
    n_observable: int
    n_unobservable: int
    invariance_residual: float
    kernel_residual: float
    orthogonality_residual: float
    tol: float


@dataclass(frozen=True, eq=False)
class ModeAnalysis(_Record):
    """The structure of one mode in one coordinate set."""

    pbh: PbhReport
    kalman: KalmanDecompositionReport


@dataclass(frozen=True, eq=False)
class IndistinguishablePair(_Record):
    """Two modes whose residuals no test can tell apart, and how the automaton breaks the tie."""

    modes: tuple[str, ...]
    coordinates: str
    relative_difference: float
    same_F: bool
    tie_break: str
    tol: float


@dataclass(frozen=True, eq=False)
class NominalScale(_Record):
    """One signal's nominal magnitude and why."""

    value: float
    justification: str


@dataclass(frozen=True, eq=False)
class CoordinateSet(_Record):
    """The names of one coordinate set's signals."""

    states: tuple[str, ...]
    inputs: tuple[str, ...]
    disturbances: tuple[str, ...]
    outputs: tuple[str, ...]


@dataclass(frozen=True, eq=False)
class AnalysisScaling(_Record):
    """The nominal-magnitude scaling the analysis ran in."""

    convention: str
    nominal: dict[str, NominalScale]
    coordinates: dict[str, CoordinateSet]


@dataclass(frozen=True, eq=False)
class Analysis(_Record):
    """The structural analysis (observability per mode, indistinguishable pairs) in the paper's and the
    observer's coordinates (keys ``paper``, ``observer``)."""

    scaled: bool
    tolerances: dict[str, float]
    coordinates: dict[str, dict[str, ModeAnalysis]]
    indistinguishable_pairs: dict[str, tuple[IndistinguishablePair, ...]]
    scaling: AnalysisScaling


# ---------------------------------------------------------------------------------------------------------------
# the modes: models, generators, estimators


@dataclass(frozen=True, eq=False)
class LinearModel(_Record):
    """``x' = A x + B u + F d``, ``y = C x`` (continuous) or its zero-order hold (sampled), physical units."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    F: np.ndarray


@dataclass(frozen=True, eq=False)
class DetectionData(_Record):
    """A deviation generator on the mode's observable subspace, scaled: ``z+ = A z + B u + L (y~ - C z) + F d``.

    ``rate_per_s`` (continuous family) or ``contraction`` (discrete) is the decay its ``P`` certifies; the other
    is None. ``sigma`` is the certified residual threshold.
    """

    A: np.ndarray
    B: np.ndarray
    F: np.ndarray
    C: np.ndarray
    L: np.ndarray
    P: np.ndarray
    rate_per_s: float | None = field(metadata=_OPTIONAL)
    contraction: float | None = field(metadata=_OPTIONAL)
    sigma: float
    noise_floor: float
    shortest_certified_delay_s: float

    def _validate(self, path: str) -> None:
        if not self.sigma > 0:
            raise _Invalid(_join(path, "sigma"), "expected a number > 0")


@dataclass(frozen=True, eq=False)
class EstimationData(_Record):
    """The continuous-state observer of one mode, scaled: ``x~+ = A x~ + B u + G (y~ - C x~)``.

    ``G_entry`` is the gain schedule of the first samples after an identified switch (None: no schedule),
    ``G_loaded`` the steady gain under tyre load (None: ``G`` at every load).
    """

    G: np.ndarray
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    G_entry: tuple[np.ndarray, ...] | None = field(metadata=_OPTIONAL)
    G_loaded: np.ndarray | None = field(metadata=_OPTIONAL)

    @property
    def entry_gains(self) -> tuple[np.ndarray, ...]:
        """The entry schedule (empty without one)."""
        return self.G_entry or ()


@dataclass(frozen=True, eq=False)
class ModeData(_Record):
    """Everything stored for one mode: its models, observable subspace, and both families' gains."""

    continuous: LinearModel
    sampled: LinearModel
    observable_basis: np.ndarray  # W: orthonormal basis of the observable subspace in the scaled state
    observable_states: tuple[str, ...]
    detection_continuous: DetectionData
    estimation_continuous: EstimationData
    detection_discrete: DetectionData
    estimation_discrete: EstimationData

    def detection(self, time: str) -> DetectionData:
        """The deviation generator of one family.

        Parameters
        ----------
        time : str
            ``"continuous"`` or ``"discrete"``.

        Returns
        -------
        DetectionData
        """
        return self.detection_continuous if time == "continuous" else self.detection_discrete

    def estimation(self, time: str) -> EstimationData:
        """The continuous-state estimator of one family.

        Parameters
        ----------
        time : str
            ``"continuous"`` or ``"discrete"``.

        Returns
        -------
        EstimationData
        """
        return self.estimation_continuous if time == "continuous" else self.estimation_discrete

    @property
    def W(self) -> np.ndarray:
        """The observable basis (alias of ``observable_basis``)."""
        return self.observable_basis


@dataclass(frozen=True, eq=False)
class EstimationSummary(_Record):
    """The estimator family's certificate data: common ``P``, rate, switching gain mu, dwell-time rho, bound Z."""

    P: np.ndarray
    rate_per_s: float | None = field(metadata=_OPTIONAL)
    contraction: float | None = field(metadata=_OPTIONAL)
    mu: float
    rho: float
    ultimate_bound: float
    rho_required: float
    method: str
    note: str
    entry_samples: int


@dataclass(frozen=True, eq=False)
class ErrorBandData(_Record):
    """The certified band of the T_hs error the runtime outputs per sample, and its calibrated standard deviation.

    ``band_N_m[mode][age]``: the bound on ``|T_hs - T_hs^|`` [N m] at ``age`` samples after the observer's entry
    into ``mode`` (the last entry for every later age; the start is an entry into contact). In contact the runtime
    raises it to ``|T_hs^|`` from a sample at which the plant may be in the gap (``side T_hs^ <= band +
    loss_step_N_m``) for as long as ``side T_hs^ <= band + loss_margin_N_m`` (what the plant in the gap, not yet
    identified, allows); in the traverse it is at least ``traverse_window_N_m``. The runtime holds each identified
    mode for ``switch_possible_after_samples`` after a switch (D - Delta: the band's stays last that long).
    ``std_N_m[mode][age]``: the filter's own T_hs error standard deviation; with a tyre-load schedule the steady
    part blends towards ``std_loaded_N_m[mode]`` like the gain. ``terms_N_m`` splits the band by its sources
    (noise, load rate, mismatch, impact, start) at the steady contact, the contact entry and the traverse window.
    ``check`` rebuilds all of it from the runtime arrays, the parameters and the spec.
    """

    band_N_m: dict[str, tuple[float, ...]]
    std_N_m: dict[str, tuple[float, ...]]
    std_loaded_N_m: dict[str, float]
    traverse_window_N_m: float
    loss_margin_N_m: float
    switch_possible_after_samples: int
    loss_step_N_m: float
    terms_N_m: dict[str, dict[str, float]]
    entry_box: dict[str, tuple[float, ...]]
    # the band over the gain file's parameter box (a plant anywhere in it): band_N_m, traverse_window_N_m,
    # loss_margin_N_m, terms_N_m (with the parameter term), entry_box and parameter_forcing (the coefficients'
    # deviations over the box and the forcing channels' amplitudes); absent without a box
    robust: dict[str, Any] | None = field(default=None, metadata=_OPTIONAL)

    def _validate(self, path: str) -> None:
        for key in ("band_N_m", "std_N_m"):
            tables = getattr(self, key)
            if set(tables) != set(MODE_LABELS):
                raise _Invalid(_join(path, key), f"expected the modes {', '.join(MODE_LABELS)}")
            for label, table in tables.items():
                if not table or any(not v >= 0 for v in table):
                    raise _Invalid(_join(_join(path, key), label), "expected a list of numbers >= 0")
        if self.switch_possible_after_samples < 1:
            raise _Invalid(path, "expected switch_possible_after_samples >= 1")
        if not (self.traverse_window_N_m >= 0 and self.loss_step_N_m >= 0 and self.loss_margin_N_m >= 0):
            raise _Invalid(path, "expected traverse_window_N_m, loss_step_N_m and loss_margin_N_m >= 0")


@dataclass(frozen=True, eq=False)
class ParameterBoxData(_Record):
    """The parameter box the gain file is meant to cover, and its per-mode vertex models (``parameter_box``).

    ``uncertainty``: the spec's box as written (per group and parameter a fraction of the nominal value or
    ``[lower, upper]``); ``box``: the resolved intervals ``[lower, upper]`` of the parameters of positive width
    (``group.key``), around the file's ``parameters``; ``coordinate_ranges``: the ranges of the coordinates in
    which the continuous models are multilinear (``1/J_m``, ``k``, ...); ``runtime_ranges``: the runtime constants
    over the box (brake gain, load-rate offset, backlash half gap). Per mode, ``mode_coordinates[mode]`` orders
    the vertex index bits, ``A[mode][v]``, ``B[mode][v]`` are the ZOH vertex models in the scaled coordinates, and
    ``remainder_A[mode]``, ``remainder_B[mode]`` bound entry by entry, and ``remainder[mode]`` in the 2-norm, how
    far a sampled model in the box is from the convex combination of the vertex models (``remainder_method``).
    Nothing here is read by the runtime; ``check`` rebuilds all of it
    from the parameters, the spec and ``uncertainty`` (``parameter_box/vertices``).
    """

    note: str
    uncertainty: dict[str, Any]
    box: dict[str, tuple[float, float]]
    coordinate_ranges: dict[str, tuple[float, float]]
    runtime_ranges: dict[str, tuple[float, float]]
    remainder_method: str
    mode_coordinates: dict[str, tuple[str, ...]]
    # the vertex models and remainders, when the file keeps them (512 + 128 + 512 matrices on the default box:
    # 0.8 MB of YAML that nothing the runtime runs reads; synthesis leaves them out unless asked)
    A: dict[str, tuple[np.ndarray, ...]] | None = field(default=None, metadata=_OPTIONAL)
    B: dict[str, tuple[np.ndarray, ...]] | None = field(default=None, metadata=_OPTIONAL)
    remainder: dict[str, float] | None = field(default=None, metadata=_OPTIONAL)
    remainder_A: dict[str, np.ndarray] | None = field(default=None, metadata=_OPTIONAL)
    remainder_B: dict[str, np.ndarray] | None = field(default=None, metadata=_OPTIONAL)

    @property
    def has_vertices(self) -> bool:
        return self.A is not None

    def _validate(self, path: str) -> None:
        vertex_keys = ("A", "B", "remainder", "remainder_A", "remainder_B")
        present = [k for k in vertex_keys if getattr(self, k) is not None]
        if present and len(present) != len(vertex_keys):
            missing = [k for k in vertex_keys if getattr(self, k) is None]
            raise _Invalid(_join(path, missing[0]), "missing (the vertex data come all together)")
        for key in ("mode_coordinates", *present):
            if set(getattr(self, key)) != set(MODE_LABELS):
                raise _Invalid(_join(path, key), f"expected the modes {', '.join(MODE_LABELS)}")
        for name, (lower, upper) in self.box.items():
            if not lower <= upper:
                raise _Invalid(_join(_join(path, "box"), name), "expected [lower, upper] with lower <= upper")
        if not present:
            return
        for label in MODE_LABELS:
            n_v = 2 ** len(self.mode_coordinates[label])
            for key in ("A", "B"):
                mats = getattr(self, key)[label]
                if len(mats) != n_v:
                    raise _Invalid(_join(_join(path, key), label), f"expected {n_v} vertex matrices (2^"
                                                                   f"{len(self.mode_coordinates[label])})")
                if len({m.shape for m in mats}) > 1:
                    raise _Invalid(_join(_join(path, key), label), "expected matrices of one shape")
            if not self.remainder[label] >= 0:
                raise _Invalid(_join(_join(path, "remainder"), label), "expected a number >= 0")
            for key in ("remainder_A", "remainder_B"):
                if np.any(getattr(self, key)[label] < 0):
                    raise _Invalid(_join(_join(path, key), label), "expected entries >= 0")


@dataclass(frozen=True, eq=False)
class MotorInertiaData(_Record):
    """The motor inertia the runtime identifies in the traverse, and the estimator models it blends (``motor_inertia``).

    In the traverse the shaft carries no torque, so ``J_m omega_m' = T_m - b_m omega_m`` exactly. Over each
    identified traverse the runtime fits ``omega_m[k] = a + theta I[k]``, ``I`` the trapezoidal integral of the
    measured ``T_m - b_m omega_m`` (``viscous_friction_N_m_s_per_rad``), by least squares for ``theta = 1 / J_m``,
    leaving out the first ``trim_start_samples`` and the last ``trim_end_samples`` samples (the guard's lead and
    the impact's confirmation), and only with at least ``min_samples`` left. Its information is ``1 / (sigma^2 / S +
    (theta db |mean omega_m|)^2 S_t / S)`` (``S``, ``S_t`` the centred sums of squares of the regressor and of the
    time, ``sigma`` = ``omega_m_noise_std_rad_s``, ``db`` = ``viscous_friction_uncertainty_N_m_s_per_rad``: the bias
    an unmodelled friction torque may cause, as a variance); it is added to the earlier
    estimate's, weighted by ``forgetting`` per traverse; the prior is the nominal ``1 / J_m`` with the variance of
    a uniform draw in ``[lower_kg_m2, upper_kg_m2]``; the estimate is clipped to that interval. The estimators then
    run the model of the estimated inertia: per mode ``A + s (A_low - A)`` (``B`` likewise) when ``1 / J^`` lies
    between ``1 / nominal`` and ``1 / lower`` (``s`` its fraction of the way), ``A + s (A_high - A)`` towards
    ``1 / upper``: ``A_low``, ``A_high`` are the estimator models (scaled, sampled, on the observable subspace like
    ``estimation_discrete.A``) at the interval's ends, every other parameter nominal. The gains are the file's.
    ``check`` rebuilds the models from the parameters and the interval from the parameter box.
    """

    note: str
    nominal_kg_m2: float
    lower_kg_m2: float
    upper_kg_m2: float
    viscous_friction_N_m_s_per_rad: float
    viscous_friction_uncertainty_N_m_s_per_rad: float
    omega_m_noise_std_rad_s: float
    forgetting: float
    trim_start_samples: int
    trim_end_samples: int
    min_samples: int
    A_low: dict[str, np.ndarray]
    B_low: dict[str, np.ndarray]
    A_high: dict[str, np.ndarray]
    B_high: dict[str, np.ndarray]
    # the in-stay decay over the interval: per mode a P and the contraction r every steady closed loop the runtime
    # may run (any load blend, any inertia in the interval) has in it; absent when the synthesis found none
    P: dict[str, np.ndarray] | None = field(default=None, metadata=_OPTIONAL)
    contraction: dict[str, float] | None = field(default=None, metadata=_OPTIONAL)

    def _validate(self, path: str) -> None:
        if (self.P is None) != (self.contraction is None):
            raise _Invalid(_join(path, "P" if self.P is None else "contraction"), "missing (P and contraction come "
                                                                                  "together)")
        if not 0 < self.lower_kg_m2 <= self.nominal_kg_m2 <= self.upper_kg_m2:
            raise _Invalid(path, "expected 0 < lower_kg_m2 <= nominal_kg_m2 <= upper_kg_m2")
        if not 0 < self.forgetting <= 1:
            raise _Invalid(_join(path, "forgetting"), "expected a number in (0, 1]")
        if not self.omega_m_noise_std_rad_s > 0:
            raise _Invalid(_join(path, "omega_m_noise_std_rad_s"), "expected a number > 0")
        for key in ("viscous_friction_N_m_s_per_rad", "viscous_friction_uncertainty_N_m_s_per_rad"):
            if getattr(self, key) < 0:
                raise _Invalid(_join(path, key), "expected a number >= 0")
        if min(self.trim_start_samples, self.trim_end_samples) < 0 or self.min_samples < 2:
            raise _Invalid(path, "expected trim_start_samples, trim_end_samples >= 0 and min_samples >= 2")
        for key in ("A_low", "B_low", "A_high", "B_high", *(("P", "contraction") if self.P is not None else ())):
            if set(getattr(self, key)) != set(MODE_LABELS):
                raise _Invalid(_join(path, key), f"expected the modes {', '.join(MODE_LABELS)}")


# ---------------------------------------------------------------------------------------------------------------
# certificate records


@dataclass(frozen=True, eq=False)
class CertificateRecord(_Record):
    """One claimed inequality ``lhs <= rhs - tolerance`` with the data to recheck it.

    ``runtime_arrays`` are the dotted paths into the gain file of the arrays and numbers the record is about
    (``modes.traverse.detection_discrete.L``, ``estimation.discrete.P``, ...): ``check`` recomputes the inequality
    from those, and the copies in ``data`` must equal them. The fields every record has are typed and validated;
    ``assumptions`` and ``data`` (whose keys depend on the
    kind: matrices as nested lists) stay plain mappings, read by the kind's checker.
    """

    id: str
    kind: str
    time: str
    mode: str | None
    statement: str
    lhs: float = field(metadata=_NON_FINITE_OK)
    rhs: float = field(metadata=_NON_FINITE_OK)
    margin: float = field(metadata=_NON_FINITE_OK)
    holds: bool
    tolerance: float
    runtime_arrays: tuple[str, ...]
    assumptions: dict[str, Any]
    data: dict[str, Any]

    def _validate(self, path: str) -> None:
        if self.time not in RECORD_TIMES:
            raise _Invalid(_join(path, "time"), f"expected one of {', '.join(RECORD_TIMES)}, got '{self.time}'")
        if not math.isfinite(self.rhs):
            raise _Invalid(_join(path, "rhs"), "expected a finite number")
        if not self.tolerance >= 0:
            raise _Invalid(_join(path, "tolerance"), "expected a number >= 0")



# ---------------------------------------------------------------------------------------------------------------
# the document


@dataclass(frozen=True, eq=False)
class GainDocument(_Record):
    """A whole gain file.

    ``modes`` is keyed by :data:`MODE_LABELS` (in that order), ``estimation`` by :data:`TIMES`. ``source`` (the
    file it was read from, for messages) is not part of the document.
    """

    schema_version: int
    provenance: Provenance
    sample_time_s: float
    runtime: RuntimeConstants
    coordinates: Coordinates
    scaling: Scaling
    noise_radius: float
    automaton: Automaton
    parameters: Parameters
    spec: Spec
    analysis: Analysis
    modes: dict[str, ModeData]
    estimation: dict[str, EstimationSummary]
    certificates: tuple[CertificateRecord, ...]
    error_band: ErrorBandData | None = field(default=None, metadata=_OPTIONAL)
    parameter_box: ParameterBoxData | None = field(default=None, metadata=_OPTIONAL)
    motor_inertia: MotorInertiaData | None = field(default=None, metadata=_OPTIONAL)
    source: str = field(default="gain file", compare=False, repr=False, metadata={"not_in_file": True})

    @classmethod
    def _read(cls, value: Any, path: str) -> GainDocument:
        node = _mapping(value, path)
        version = node.get("schema_version")
        if version != SCHEMA_VERSION:
            if isinstance(version, int) and not isinstance(version, bool) and version < SCHEMA_VERSION:
                raise _SchemaTooOld(version)
            raise _Invalid("schema_version", f"expected {SCHEMA_VERSION}, got {version!r}")
        return super()._read(node, path)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], source: str = "gain file") -> GainDocument:
        """Read and validate a whole gain file from its plain mapping.

        Parameters
        ----------
        data : Mapping
            The document as loaded from YAML or JSON.
        source : str
            The file (or other origin) named at the start of an error message, kept as ``source``.

        Returns
        -------
        GainDocument

        Raises
        ------
        GainFileError
            ``<source>: schema N: re-run synthesize`` for a file of an older schema; otherwise one line naming
            the missing, unknown or malformed field by its dotted path.
        """
        try:
            doc = cls._read(data, "")
        except _SchemaTooOld as err:
            raise GainFileError(f"{source}: schema {err.version}: re-run synthesize") from None
        except _Invalid as err:
            raise GainFileError(f"{source}: {err}") from None
        object.__setattr__(doc, "source", str(source))
        return doc

    def to_dict(self) -> dict[str, Any]:
        """The plain mapping of the whole document (what the YAML file holds).

        Returns
        -------
        dict
            ``GainDocument.from_dict(d).to_dict() == d``; ``source`` is not included.
        """
        return super().to_dict()

    def _validate(self, path: str) -> None:
        c = self.coordinates
        n_x, n_y, n_u, n_d = len(c.states), len(c.outputs), len(c.inputs), len(c.disturbances)
        if not self.sample_time_s > 0:
            raise _Invalid("sample_time_s", "expected a number > 0")
        for group, names in (("states", c.states), ("outputs", c.outputs)):  # mappings: their order is free
            if set(getattr(self.scaling, group)) != set(names):
                raise _Invalid(f"scaling.{group}", f"expected the scales of coordinates.{group}: {', '.join(names)}")
        if set(self.modes) != set(MODE_LABELS):
            raise _Invalid("modes", f"expected the modes {', '.join(MODE_LABELS)} (got {', '.join(self.modes)})")
        if set(self.estimation) != set(TIMES):
            raise _Invalid("estimation", f"expected the families {', '.join(TIMES)}")
        # kept in the canonical order whatever the file's (a mapping's order carries no meaning)
        object.__setattr__(self, "modes", {label: self.modes[label] for label in MODE_LABELS})
        object.__setattr__(self, "estimation", {t: self.estimation[t] for t in TIMES})
        for label, mode in self.modes.items():
            where = f"modes.{label}"
            for key in ("continuous", "sampled"):
                m: LinearModel = getattr(mode, key)
                for name, shape in (("A", (n_x, n_x)), ("B", (n_x, n_u)), ("C", (n_y, n_x)), ("F", (n_x, n_d))):
                    _expect(getattr(m, name), shape, f"{where}.{key}.{name}")
            W = mode.observable_basis
            if W.shape[0] != n_x or not 0 < W.shape[1] <= n_x:
                raise _Invalid(f"{where}.observable_basis", f"expected a {n_x}xk matrix (0 < k <= {n_x}), got "
                                                            f"{_shape_text(W.shape)}")
            n_o = W.shape[1]
            if len(mode.observable_states) != n_o:
                raise _Invalid(f"{where}.observable_states", f"expected {n_o} names (the columns of W)")
            for time in TIMES:
                d, key = mode.detection(time), f"{where}.detection_{time}"
                for name, shape in (("A", (n_o, n_o)), ("B", (n_o, n_u)), ("F", (n_o, n_d)), ("C", (n_y, n_o)),
                                    ("L", (n_o, n_y)), ("P", (n_o, n_o))):
                    _expect(getattr(d, name), shape, f"{key}.{name}")
                _rate_key(d, time, key)
                e, key = mode.estimation(time), f"{where}.estimation_{time}"
                for name, shape in (("G", (n_x, n_y)), ("A", (n_x, n_x)), ("B", (n_x, n_u)), ("C", (n_y, n_x))):
                    _expect(getattr(e, name), shape, f"{key}.{name}")
                for j, G in enumerate(e.entry_gains):
                    _expect(G, (n_x, n_y), f"{key}.G_entry[{j}]")
                if e.G_loaded is not None:
                    _expect(e.G_loaded, (n_x, n_y), f"{key}.G_loaded")
        loaded = [m.estimation_discrete.G_loaded is not None for m in self.modes.values()]
        if any(loaded) and not all(loaded):
            label = MODE_LABELS[loaded.index(False)]
            raise _Invalid(f"modes.{label}.estimation_discrete.G_loaded", "missing (the other modes have one)")
        if all(loaded) and self.runtime.load_schedule_N_m is None:
            raise _Invalid("runtime.load_schedule_N_m", "missing (the estimators have G_loaded)")
        if not any(loaded) and self.runtime.load_schedule_N_m is not None:
            raise _Invalid("runtime.load_schedule_N_m", "no estimator has G_loaded to schedule")
        if self.motor_inertia is not None:
            for key, shape in (("A_low", (n_x, n_x)), ("B_low", (n_x, n_u)), ("A_high", (n_x, n_x)),
                               ("B_high", (n_x, n_u)), *((("P", (n_x, n_x)),) if self.motor_inertia.P else ())):
                for label, M in getattr(self.motor_inertia, key).items():
                    _expect(M, shape, f"motor_inertia.{key}.{label}")
        for time, est in self.estimation.items():
            _expect(est.P, (n_x, n_x), f"estimation.{time}.P")
            _rate_key(est, time, f"estimation.{time}")

    # -- conveniences -----------------------------------------------------------------------------------------

    @property
    def state_names(self) -> tuple[str, ...]:
        """The observer states (``coordinates.states``)."""
        return self.coordinates.states

    @property
    def output_names(self) -> tuple[str, ...]:
        """The measured outputs (``coordinates.outputs``)."""
        return self.coordinates.outputs

    @property
    def S_x(self) -> np.ndarray:
        """The diagonal state scaling as a matrix, ``x = S_x x~``."""
        return np.diag([self.scaling.states[n] for n in self.coordinates.states])

    @property
    def S_y(self) -> np.ndarray:
        """The diagonal output scaling as a matrix, ``y = S_y y~``."""
        return np.diag([self.scaling.outputs[n] for n in self.coordinates.outputs])

    def state_index(self, name: str) -> int:
        """The index of state ``name`` in the observer coordinates.

        Parameters
        ----------
        name : str
            A state name, e.g. ``"T_hs_N_m"``.

        Returns
        -------
        int

        Raises
        ------
        GainFileError
            The gain file has no such state (naming ``coordinates.states``).
        """
        try:
            return self.coordinates.states.index(name)
        except ValueError:
            raise GainFileError(f"{self.source}: coordinates.states: no state '{name}' (the observer needs it; "
                                f"the file has {', '.join(self.coordinates.states)})") from None

    def record(self, record_id: str) -> CertificateRecord:
        """The certificate record with this id.

        Parameters
        ----------
        record_id : str
            E.g. ``"dwell_time/discrete"``.

        Returns
        -------
        CertificateRecord

        Raises
        ------
        KeyError
            No record has this id.
        """
        for r in self.certificates:
            if r.id == record_id:
                return r
        raise KeyError(record_id)


class _SchemaTooOld(Exception):
    def __init__(self, version: int):
        super().__init__(version)
        self.version = version


# ---------------------------------------------------------------------------------------------------------------
# reading and writing


def as_gain_document(document: GainDocument | Mapping[str, Any], source: str = "gain file") -> GainDocument:
    """The typed document of ``document``: itself if it is one, else :meth:`GainDocument.from_dict`.

    Parameters
    ----------
    document : GainDocument or Mapping
        A typed document or the plain mapping of one.
    source : str
        Named in error messages when a mapping is read.

    Returns
    -------
    GainDocument

    Raises
    ------
    GainFileError
        The mapping is not a valid gain file of this schema.
    """
    if isinstance(document, GainDocument):
        return document
    return GainDocument.from_dict(document, source)


def read_gain_document(path: str | Path) -> GainDocument:
    """Read and validate a gain file (YAML, or JSON by suffix).

    Parameters
    ----------
    path : str or pathlib.Path
        The file.

    Returns
    -------
    GainDocument
        With ``source`` set to ``str(path)``.

    Raises
    ------
    GainFileError
        One line: the file is missing or unreadable, not YAML, of an older schema (``<path>: schema 1: re-run
        synthesize``), or has a missing or malformed field (named by its dotted path).
    """
    return GainDocument.from_dict(read_mapping(path, "gain file", GainFileError, empty_ok=False), str(path))


def _dumper() -> type:
    return getattr(yaml, "CSafeDumper", yaml.SafeDumper)


def dump_gain_document(document: GainDocument) -> str:
    """The YAML text of a gain file.

    Parameters
    ----------
    document : GainDocument
        The document.

    Returns
    -------
    str
        Keys in the schema's order, short lists on one line (what :func:`write_gain_document` writes).
    """
    return yaml.dump(document.to_dict(), Dumper=_dumper(), sort_keys=False, default_flow_style=None, width=160)


def write_gain_document(path: str | Path, document: GainDocument) -> None:
    """Write a gain file atomically (a temporary name in the same folder, then a rename).

    Parameters
    ----------
    path : str or pathlib.Path
        The file to write.
    document : GainDocument
        The document.
    """
    text = dump_gain_document(document)
    with atomic_write(path) as handle:
        handle.write(text)
