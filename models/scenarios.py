"""Named, parameterised input programs: the motor torque command and the master-cylinder pressure over time.

Every scenario is a frozen dataclass whose fields are its settings (units in the names) and whose
:meth:`inputs` maps an array of times to ``(T_m_ref_N_m, p_MC_Pa)``. Torque commands are rate-limited, as an EV's
vehicle control unit limits them for drivability.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from hybridcert.models.errors import ScenarioError


def _ramp(t: np.ndarray, t0: float, v0: float, v1: float, rate: float) -> np.ndarray:
    """v0 before t0, then a ramp at |rate| per second to v1, then v1."""
    if rate <= 0 or v0 == v1:
        return np.where(t < t0, v0, v1)
    duration = abs(v1 - v0) / rate
    frac = np.clip((t - t0) / duration, 0.0, 1.0)
    return v0 + (v1 - v0) * frac


@dataclass(frozen=True)
class Scenario:
    """Base: a name, a duration and the initial vehicle speed."""

    name: ClassVar[str] = ""
    summary: ClassVar[str] = ""
    duration_s: float = 5.0
    initial_speed_m_s: float = 40.0 / 3.6

    def inputs(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    def settings(self) -> dict[str, float]:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class TipOut(Scenario):
    """Paper Fig. 10: drive at 60 N m, then at 3 s the driver brakes (0 -> 3 MPa) and the motor goes to regen."""

    name: ClassVar[str] = "tip-out"
    summary: ClassVar[str] = "40 km/h, 60 N m drive, brake + regenerative torque at 3 s (paper Fig. 10)"
    drive_torque_N_m: float = 60.0
    tip_out_time_s: float = 3.0
    regen_torque_N_m: float = -25.0
    torque_rate_N_m_per_s: float = 1500.0
    brake_pressure_Pa: float = 3.0e6
    brake_rise_time_s: float = 0.3

    def inputs(self, t_s):
        t = np.asarray(t_s, dtype=float)
        T_ref = _ramp(t, self.tip_out_time_s, self.drive_torque_N_m, self.regen_torque_N_m,
                      self.torque_rate_N_m_per_s)
        p_rate = self.brake_pressure_Pa / self.brake_rise_time_s if self.brake_rise_time_s > 0 else 0.0
        p_MC = _ramp(t, self.tip_out_time_s, 0.0, self.brake_pressure_Pa, p_rate)
        return T_ref, p_MC


@dataclass(frozen=True)
class Sine(Scenario):
    """Paper Fig. 6: a sinusoidal torque command that crosses zero (drive -> brake near 4 s)."""

    name: ClassVar[str] = "sine"
    summary: ClassVar[str] = "sinusoidal torque command crossing zero, drive -> regen near 4 s (paper Fig. 6)"
    duration_s: float = 6.0
    amplitude_N_m: float = 35.0
    period_s: float = 16.0
    crossing_time_s: float = 4.0

    def inputs(self, t_s):
        t = np.asarray(t_s, dtype=float)
        # cos(2 pi (t - t_x)/P + pi/2) falls through zero at t = t_x
        T_ref = self.amplitude_N_m * np.cos(2 * np.pi * (t - self.crossing_time_s) / self.period_s + np.pi / 2)
        return T_ref, np.zeros_like(t)


@dataclass(frozen=True)
class TipIn(Scenario):
    """Coasting with light regen, then the driver presses the pedal: negative -> traverse -> positive contact."""

    name: ClassVar[str] = "tip-in"
    summary: ClassVar[str] = "light regen at 40 km/h, then 60 N m drive at 1 s"
    duration_s: float = 2.5
    regen_torque_N_m: float = -20.0
    tip_in_time_s: float = 1.0
    drive_torque_N_m: float = 60.0
    torque_rate_N_m_per_s: float = 1000.0

    def inputs(self, t_s):
        t = np.asarray(t_s, dtype=float)
        T_ref = _ramp(t, self.tip_in_time_s, self.regen_torque_N_m, self.drive_torque_N_m,
                      self.torque_rate_N_m_per_s)
        return T_ref, np.zeros_like(t)


@dataclass(frozen=True)
class TipInOut(Scenario):
    """Repeated tip-in / tip-out: a square-wave torque command, rate-limited, about zero."""

    name: ClassVar[str] = "tip-in-out"
    summary: ClassVar[str] = "repeated tip-in/out, +-40 N m square wave, 1 s period"
    duration_s: float = 4.0
    high_torque_N_m: float = 40.0
    low_torque_N_m: float = -30.0
    period_s: float = 1.0
    torque_rate_N_m_per_s: float = 800.0

    def inputs(self, t_s):
        t = np.asarray(t_s, dtype=float)
        half = self.period_s / 2
        phase = np.mod(t, self.period_s)
        span = self.high_torque_N_m - self.low_torque_N_m
        ramp_s = span / self.torque_rate_N_m_per_s
        rising = self.low_torque_N_m + span * np.clip(phase / ramp_s, 0.0, 1.0)
        rising = np.where(t < self.period_s, self.high_torque_N_m, rising)  # the first half period starts high
        falling = self.high_torque_N_m - span * np.clip((phase - half) / ramp_s, 0.0, 1.0)
        return np.where(phase < half, rising, falling), np.zeros_like(t)


SCENARIOS: dict[str, type[Scenario]] = {s.name: s for s in (TipOut, Sine, TipIn, TipInOut)}


def get_scenario(name: str, **settings: Any) -> Scenario:
    """The scenario called ``name``, with any of its settings overridden (unknown names are errors)."""
    try:
        cls = SCENARIOS[name]
    except KeyError:
        known = ", ".join(sorted(SCENARIOS))
        raise ScenarioError(f"unknown scenario '{name}' (known: {known})") from None
    fields = {f.name for f in dataclasses.fields(cls)}
    for key, value in settings.items():
        if key not in fields:
            raise ScenarioError(f"scenario '{name}': unknown setting '{key}' (known: {', '.join(sorted(fields))})")
        if not np.isfinite(value):
            raise ScenarioError(f"scenario '{name}': setting '{key}' must be finite (got {value!r})")
    scenario = cls(**settings)
    if scenario.duration_s <= 0:
        raise ScenarioError(f"scenario '{name}': duration_s must be > 0 (got {scenario.duration_s})")
    return scenario
