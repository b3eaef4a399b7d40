"""Certificate records: one claimed inequality each, with every matrix and number needed to recheck it.

A record is a plain mapping (it lives in the gain YAML): ``id, kind, time, mode, statement, lhs, rhs, margin,
holds, tolerance, assumptions, data``. ``holds`` means ``lhs <= rhs - tolerance``; ``margin = rhs - lhs``.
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
            "tolerance": float(self.tolerance), "assumptions": self.assumptions, "data": self.data,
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
