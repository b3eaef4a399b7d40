"""The runtime's view of a gain file: the discrete-time matrices it runs, as frozen numpy data.

Depends on nothing of hybridcert's but the gain-file format (docs/design.md §1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hybridcert.base import HybridcertInputError, read_mapping
from hybridcert.observer.gainfile import MODE_LABELS

SIDE = {"negative_contact": -1, "traverse": 0, "positive_contact": +1}


class ObserverConfigError(HybridcertInputError):
    """A gain file the runtime cannot use (one line naming the file and the field)."""


@dataclass(frozen=True)
class Generator:
    """A deviation generator z+ = A z + B u + L (y~ - C z), residual delta = C z - y~ (scaled units)."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    L: np.ndarray
    W: np.ndarray  # observable-subspace basis in the scaled state
    sigma: float
    F: np.ndarray | None = None  # the load rate's input column (per N m/s); None in older files

    def load_rate_drift(self, d0: float) -> np.ndarray:
        """``F d0``: the per-sample offset of this generator from the known mean load rate (zero without F)."""
        if self.F is None or d0 == 0.0:
            return np.zeros(self.A.shape[0])
        return np.asarray(self.F, dtype=float)[:, 0] * d0


@dataclass(frozen=True)
class Estimator:
    """The continuous-state observer in one mode: x~+ = A x~ + B u + G (y~ - C x~)."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    G: np.ndarray
    G_entry: tuple[np.ndarray, ...] = ()  # the gain schedule of the first samples after an identified switch
    G_loaded: np.ndarray | None = None  # the steady gain under tyre load (None: G at every load)


@dataclass(frozen=True)
class ObserverGains:
    sample_time_s: float
    state_names: tuple[str, ...]
    output_names: tuple[str, ...]
    S_x: np.ndarray  # diagonal scaling: x = S_x x~
    S_y: np.ndarray
    generators: dict[str, Generator]
    estimators: dict[str, Estimator]
    T_hb_N_m_per_Pa: float
    gear_ratio: float
    backlash_half_gap_rad: float
    source: str
    shaft_relaxation_s: float = 0.0  # c / k of the half-shaft: how the twist relaxes in the gap (Eq. 6)
    shaft_damping_N_m_s_per_rad: float = 0.0  # c: the shaft torque at an impact is c (omega_m / i - omega_w)
    load_rate_offset_N_m_per_s: float = 0.0  # d0, the known mean of the load rate (tyre model); 0 in older files
    # |T_load^| [N m] below which the steady gain is G, above which G_loaded, blended in between
    load_schedule_N_m: tuple[float, float] | None = None

    def model_drift(self, label: str) -> np.ndarray:
        """``W F d0`` of mode ``label``: the per-sample offset of its estimator's model (the generator's model,
        lifted by W) from the known mean load rate of the tyre model, in the scaled coordinates."""
        g = self.generators[label]
        return g.W @ g.load_rate_drift(self.load_rate_offset_N_m_per_s)

    @property
    def i_T_hs(self) -> int:
        return self.state_names.index("T_hs_N_m")


def _arr(doc: dict, key: str, where: str, source: str) -> np.ndarray:
    try:
        value = np.asarray(doc[key], dtype=float)
    except KeyError:
        raise ObserverConfigError(f"{source}: missing '{where}.{key}'") from None
    except (TypeError, ValueError):
        raise ObserverConfigError(f"{source}: '{where}.{key}' is not a numeric matrix") from None
    if value.ndim == 1:
        value = value.reshape(-1, 1)
    if not np.all(np.isfinite(value)):
        raise ObserverConfigError(f"{source}: '{where}.{key}' has non-finite entries")
    return value


def _relaxation(runtime: dict, source: str) -> float:
    k = float(runtime.get("half_shaft_stiffness_N_m_per_rad", 0.0) or 0.0)
    c = float(runtime.get("half_shaft_damping_N_m_s_per_rad", 0.0) or 0.0)
    if not (math.isfinite(k) and math.isfinite(c) and k >= 0 and c >= 0):
        raise ObserverConfigError(f"{source}: 'runtime' half-shaft stiffness and damping must be finite and >= 0")
    return c / k if k > 0 else 0.0


def _finite(runtime: dict, key: str, source: str) -> float:
    """An optional finite number of the 'runtime' section (0 when absent: older files)."""
    try:
        value = float(runtime.get(key, 0.0) or 0.0)
    except (TypeError, ValueError):
        value = math.nan
    if not math.isfinite(value):
        raise ObserverConfigError(f"{source}: 'runtime.{key}' must be a finite number")
    return value


def _finite_nonnegative(runtime: dict, key: str, source: str) -> float:
    value = _finite(runtime, key, source)
    if value < 0:
        raise ObserverConfigError(f"{source}: 'runtime.{key}' must be >= 0")
    return value


def _loaded_gain(est: dict, where: str, source: str) -> np.ndarray | None:
    if "G_loaded" not in est:
        return None
    G, M = _arr(est, "G", where, source), _arr(est, "G_loaded", where, source)
    if M.shape != G.shape or not np.all(np.isfinite(M)):
        raise ObserverConfigError(f"{source}: '{where}.G_loaded' must be a finite {G.shape} matrix")
    return M


def _load_schedule(runtime: dict, estimators: dict, source: str) -> tuple[float, float] | None:
    loaded = [e.G_loaded is not None for e in estimators.values()]
    raw = runtime.get("load_schedule_N_m")
    if not any(loaded):
        return None
    if not all(loaded) or raw is None:
        raise ObserverConfigError(f"{source}: 'G_loaded' needs every mode's and 'runtime.load_schedule_N_m'")
    try:
        lo, hi = (float(v) for v in raw)
    except (TypeError, ValueError):
        lo = hi = math.nan
    if not (math.isfinite(lo) and math.isfinite(hi) and 0 <= lo < hi):
        raise ObserverConfigError(f"{source}: 'runtime.load_schedule_N_m' must be two numbers 0 <= low < high")
    return lo, hi


def _entry_gains(est: dict, where: str, source: str) -> tuple[np.ndarray, ...]:
    raw = est.get("G_entry", [])
    if not isinstance(raw, list):
        raise ObserverConfigError(f"{source}: '{where}.G_entry' must be a list of gain matrices")
    G = _arr(est, "G", where, source)
    out = []
    for j, item in enumerate(raw):
        try:
            M = np.asarray(item, dtype=float)
        except (TypeError, ValueError):
            raise ObserverConfigError(f"{source}: '{where}.G_entry[{j}]' is not a numeric matrix") from None
        if M.shape != G.shape or not np.all(np.isfinite(M)):
            raise ObserverConfigError(f"{source}: '{where}.G_entry[{j}]' must be a finite {G.shape} matrix")
        out.append(M)
    return tuple(out)


def gains_from_document(doc: dict[str, Any], source: str = "gain file") -> ObserverGains:
    """Build the runtime configuration from a loaded gain file (the discrete-time families)."""
    try:
        names = tuple(doc["coordinates"]["states"])
        outs = tuple(doc["coordinates"]["outputs"])
        S_x = np.diag([float(doc["scaling"]["states"][n]) for n in names])
        S_y = np.diag([float(doc["scaling"]["outputs"][n]) for n in outs])
        runtime = doc["runtime"]
        modes = doc["modes"]
        Ts = float(doc["sample_time_s"])
    except (KeyError, TypeError) as err:
        raise ObserverConfigError(f"{source}: not a gain file the observer can run (missing {err})") from None
    generators, estimators = {}, {}
    for label in MODE_LABELS:
        if label not in modes:
            raise ObserverConfigError(f"{source}: missing 'modes.{label}'")
        det = modes[label].get("detection_discrete", {})
        est = modes[label].get("estimation_discrete", {})
        where = f"modes.{label}"
        generators[label] = Generator(
            A=_arr(det, "A", f"{where}.detection_discrete", source),
            B=_arr(det, "B", f"{where}.detection_discrete", source),
            C=_arr(det, "C", f"{where}.detection_discrete", source),
            L=_arr(det, "L", f"{where}.detection_discrete", source),
            W=_arr(modes[label], "observable_basis", where, source),
            sigma=float(det.get("sigma", np.nan)),
            F=_arr(det, "F", f"{where}.detection_discrete", source) if "F" in det else None,
        )
        estimators[label] = Estimator(
            A=_arr(est, "A", f"{where}.estimation_discrete", source),
            B=_arr(est, "B", f"{where}.estimation_discrete", source),
            C=_arr(est, "C", f"{where}.estimation_discrete", source),
            G=_arr(est, "G", f"{where}.estimation_discrete", source),
            G_entry=_entry_gains(est, f"{where}.estimation_discrete", source),
            G_loaded=_loaded_gain(est, f"{where}.estimation_discrete", source),
        )
        if not np.isfinite(generators[label].sigma) or generators[label].sigma <= 0:
            raise ObserverConfigError(f"{source}: '{where}.detection_discrete.sigma' must be a positive number")
    return ObserverGains(
        sample_time_s=Ts, state_names=names, output_names=outs, S_x=S_x, S_y=S_y, generators=generators,
        estimators=estimators, T_hb_N_m_per_Pa=float(runtime["T_hb_N_m_per_Pa"]),
        gear_ratio=float(runtime["gear_ratio"]), backlash_half_gap_rad=float(runtime["backlash_half_gap_rad"]),
        source=source, shaft_relaxation_s=_relaxation(runtime, source),
        shaft_damping_N_m_s_per_rad=_finite_nonnegative(runtime, "half_shaft_damping_N_m_s_per_rad", source),
        load_rate_offset_N_m_per_s=_finite(runtime, "load_rate_offset_N_m_per_s", source),
        load_schedule_N_m=_load_schedule(runtime, estimators, source),
    )


def read_gain_document(path: str | Path) -> dict[str, Any]:
    """A gain file as plain data (YAML), with one-line :class:`ObserverConfigError` for a missing or bad file."""
    return read_mapping(path, "gain file", ObserverConfigError, empty_ok=False)


def load_observer_gains(path: str | Path) -> ObserverGains:
    """Read a gain file for the runtime (YAML), with one-line errors."""
    return gains_from_document(read_gain_document(path), str(path))
