"""CSV files of trajectories and measurements (docs/design.md §6 column names, SI units in the names)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hybridcert.base import atomic_write
from hybridcert.models.automaton import Mode
from hybridcert.models.sensors import Measurements, sample_indices
from hybridcert.models.simulate import SimulationResult

TRAJECTORY_COLUMNS: tuple[str, ...] = (
    "t_s", "mode", "T_m_ref_N_m", "T_m_N_m", "omega_m_rad_s", "omega_w_rad_s", "theta_d_rad", "theta_b_rad",
    "T_hs_N_m", "p_FW_Pa", "T_hb_N_m", "v_m_s",
)


def recorded_rows(result: SimulationResult, sample_time_s: float | None) -> np.ndarray:
    """Rows to record: every row, or the grid points at multiples of ``sample_time_s`` plus every switch instant."""
    if sample_time_s is None:
        return np.arange(result.t_s.size)
    return np.union1d(sample_indices(result, sample_time_s), np.flatnonzero(~result.on_grid))


def trajectory_table(result: SimulationResult, sample_time_s: float | None = None) -> dict[str, np.ndarray]:
    """The truth as named columns (``mode`` as mode names), on :func:`recorded_rows`."""
    rows = recorded_rows(result, sample_time_s)
    table = {
        "t_s": result.t_s,
        "mode": np.array([Mode(int(m)).label for m in result.mode]),
        "T_m_ref_N_m": result.signal("T_m_ref_limited"),
        "T_m_N_m": result.state("T_m"),
        "omega_m_rad_s": result.state("omega_m"),
        "omega_w_rad_s": result.state("omega_w"),
        "theta_d_rad": result.state("theta_d"),
        "theta_b_rad": result.state("theta_b"),
        "T_hs_N_m": result.signal("T_hs"),
        "p_FW_Pa": result.state("p_FW"),
        "T_hb_N_m": result.signal("T_hb"),
        "v_m_s": result.state("v"),
    }
    return {name: col[rows] for name, col in table.items()}


def _write_columns(path: Path, columns: dict[str, np.ndarray]) -> None:
    names = list(columns)
    n = len(next(iter(columns.values())))
    formatted = [
        col.astype(str) if col.dtype.kind in "UO" else np.char.mod("%.10g", col) for col in columns.values()
    ]
    lines = [",".join(row) for row in zip(*formatted, strict=True)] if n else []
    with atomic_write(path) as handle:
        handle.write(",".join(names) + "\n")
        if lines:
            handle.write("\n".join(lines) + "\n")


def write_trajectory_csv(path: str | Path, result: SimulationResult, sample_time_s: float | None = None) -> None:
    """The truth CSV; with ``sample_time_s``, at that rate plus every switching instant."""
    _write_columns(Path(path), trajectory_table(result, sample_time_s))


def write_measurements_csv(path: str | Path, measurements: Measurements) -> None:
    _write_columns(Path(path), measurements.columns)
