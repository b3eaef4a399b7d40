"""The sensor model: what an ECU sees of the truth.

Sampled at the sensor sample time (on the simulator's grid, which is aligned with it), with additive Gaussian
noise and quantisation, seeded through :class:`numpy.random.SeedSequence`. The torque command is the ECU's own
signal and is exact.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hybridcert.models.parameters import SensorParams
from hybridcert.models.simulate import SimulationResult

MEASUREMENT_COLUMNS: tuple[str, ...] = (
    "t_s", "T_m_ref_N_m", "T_m_N_m", "omega_m_rad_s", "omega_w_rad_s", "p_FW_Pa",
)
MEASURED_STATES: dict[str, tuple[str, str, str]] = {
    # column: (plant state, noise std field, quantum field)
    "T_m_N_m": ("T_m", "T_m_noise_std_N_m", "T_m_quantum_N_m"),
    "omega_m_rad_s": ("omega_m", "omega_m_noise_std_rad_s", "omega_m_quantum_rad_s"),
    "omega_w_rad_s": ("omega_w", "omega_w_noise_std_rad_s", "omega_w_quantum_rad_s"),
    "p_FW_Pa": ("p_FW", "p_FW_noise_std_Pa", "p_FW_quantum_Pa"),
}


@dataclass(frozen=True)
class Measurements:
    """The sampled sensor stream: one array per column of :data:`MEASUREMENT_COLUMNS`."""

    columns: dict[str, np.ndarray]
    seed: int | None
    noise: bool

    @property
    def t_s(self) -> np.ndarray:
        return self.columns["t_s"]


def sample_indices(result: SimulationResult, sample_time_s: float) -> np.ndarray:
    """Rows of ``result`` that are grid points at multiples of ``sample_time_s``."""
    grid_rows = np.flatnonzero(result.on_grid)
    ratio = round(sample_time_s / result.step_s)
    if abs(ratio * result.step_s - sample_time_s) > 1e-12 * sample_time_s:
        raise ValueError(f"sample time {sample_time_s} s is not a multiple of the step {result.step_s} s")
    return grid_rows[::ratio]


def quantise(values: np.ndarray, quantum: float) -> np.ndarray:
    """Round to the nearest multiple of ``quantum`` (no-op for 0)."""
    return values if quantum == 0 else np.round(values / quantum) * quantum


def measure(result: SimulationResult, sensors: SensorParams, *, seed: int | None = 0,
            noise: bool = True) -> Measurements:
    """Sample ``result`` as the ECU would; ``noise=False`` gives the exact sampled truth (no noise, no quanta)."""
    rows = sample_indices(result, sensors.sample_time_s)
    rng = np.random.default_rng(np.random.SeedSequence(seed))
    cols: dict[str, np.ndarray] = {"t_s": result.t_s[rows], "T_m_ref_N_m": result.signal("T_m_ref_limited")[rows]}
    for column, (state, std_field, quantum_field) in MEASURED_STATES.items():
        truth = result.state(state)[rows]
        if noise:
            noisy = truth + rng.normal(0.0, getattr(sensors, std_field), size=truth.size)
            cols[column] = quantise(noisy, getattr(sensors, quantum_field))
        else:
            cols[column] = truth.copy()
    return Measurements(columns={c: cols[c] for c in MEASUREMENT_COLUMNS}, seed=seed, noise=noise)
