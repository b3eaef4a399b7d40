"""The design spec: what the gains must guarantee, with units in the names (YAML, validated by pydantic).

A spec file may be partial; it overrides the defaults (:func:`default_spec`, read from ``default_spec.yaml``) key
by key. The defaults and one reason each; the measurements behind them and the alternatives tried are in
docs/calibration.md ("Design spec defaults"):

- ``sample_time_s = 0.001`` [s]: the ECU task rate and the sensor rate.
- ``detection_delay_s = 0.010`` [s] (Delta): a small part of the shortest traverse and of the paper's 15 ms
  convergence claim.
- ``min_dwell_s = 0.020`` [s] (D): below the shortest stay the bundled scenarios show, and D > Delta with a
  margin of 2.
- ``convergence_rate_per_s = 50`` [1/s] (lambda_req): sets the per-cycle requirement rho_required = e^(-lambda_req D)
  (e^-1 at D = 20 ms) on the dwell-time contraction over each stay of at least D; not a rate inside a stay.
- ``estimation_rate_per_s = 150`` [1/s]: the design decay rate of the ``least_gain`` method (least gain at that
  rate); above the ~100 1/s the dwell-time certificate needs, and faster would pass more noise.
- ``noise_sigmas = 5``: the sensor-noise bound n_bar is 5 standard deviations per channel (plus half a quantum).
- ``threshold_factor = 2``: sigma is twice the certified residual noise floor.
- ``envelope``: what the plant does, declared (torques within the motor limit reflected to a shaft, motor speed up
  to the top speed, the relative speed across the lash within ``twist_rate_rad_s``; units in the names).
- ``load_model = tyre``, ``tyre_linearisation_speed_m_s = 11.111`` [m/s] (40 km/h): the observer's model of T_load,
  the tyre's slip curve linearised at that speed (the tyre answers the wheel's speed within milliseconds, which a
  constant-load model could follow only with a large, noisy gain). ``constant`` is the paper's model; ``verify``
  measures how far a run strays from the linearisation speed.
- ``estimation_method = kalman``: the continuous-state gains are a Kalman filter of the observer model (steady-state
  gain, plus a short gain schedule from ``kalman.entry_std`` at each identified switch), certified afterwards with a
  common P like any given gain. The sensor-noise covariance is the parameter file's (std^2 plus quantum^2 / 12).
  ``least_gain`` is the former design: the LMI's least gain at ``estimation_rate_per_s``.

  - ``kalman.process_noise`` [unit^2/s]: T_load 3e3 N^2 m^2/s (the residual load rate the tyre model leaves near
    free rolling), T_m 1 N^2 m^2/s, nothing on the other states, whose models are exact.
  - ``kalman.loaded``: under tyre load the linearisation is worse, so the steady gain goes over to the Kalman gain of
    ``T_load_process_noise = 3e4`` [N^2 m^2/s] as ``|T_load^|`` rises from 150 to 300 N m (``schedule_N_m``).
  - ``kalman.entry_std``: T_hs 10 N m (the runtime starts an impact's contact at its shaft torque), T_load 10 N m,
    both speeds 0.2 rad/s (an impact identified a few samples late has moved them), T_m 0.5 N m (its noise).
  - ``kalman.entry_samples = 10`` = (D - Delta) / T_s, so the dwell-time certificate covers the whole schedule.
- ``error_scale``: the scaled coordinates. Each state error is divided by the magnitude at which it matters: the
  measured ones by their sensor-noise level, T_hs and T_load by 1 % of the nominal shaft torque.
- ``uncertainty``: the parameter box the gain file is meant to cover (``hybridcert.certificates.parameter_box``),
  per parameter a fraction ``f`` of the car's nominal value (``[p (1 - f), p (1 + f)]``, ``0`` for a parameter held
  at its nominal value) or an absolute ``[lower, upper]`` in the parameter's unit that contains the nominal value.
  Default: +-10 % on the twelve parameters the Monte Carlo has always perturbed (motor time constant, inertia and
  friction; backlash half gap, shaft stiffness and damping; wheel inertia and friction; vehicle mass; tyre B and D;
  brake pad friction), the other supported parameters at 0; ``uncertainty: null`` declares no box (the gain file
  then covers its own parameters only). The box adds data and a check to the gain file; it changes no gain.
"""

from __future__ import annotations

import math
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, PlainValidator, ValidationError, field_validator

from hybridcert.base import HybridcertInputError, deep_merge, read_mapping, validation_error_line

Positive = Annotated[float, Field(gt=0)]
NonNegative = Annotated[float, Field(ge=0)]


class SpecError(HybridcertInputError):
    """A spec file that is unreadable or invalid."""


class _Group(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)


class Envelope(_Group):
    """Declared bounds ||x||_inf <= X, ||u||_inf <= U of the plant while it is observed."""

    T_m_N_m: Positive
    omega_m_rad_s: Positive
    twist_rate_rad_s: Positive
    T_hs_N_m: Positive
    T_load_N_m: Positive
    T_m_ref_N_m: Positive
    T_hb_N_m: Positive
    T_hs_jump_N_m: NonNegative  # the shaft torque's jump at an impact, c * (relative speed)
    # how fast |T_hs| falls as contact is lost: the most it can be at the last sample before the lash opens is this
    # times T_s (the T_hs error band's test for "the plant may have left contact")
    T_hs_loss_rate_N_m_per_s: NonNegative = 10000.0
    # until a loss of contact is identified: the most torque the contact law gives at the plant's motion, k times
    # the lash opened plus c times its opening speed (the window out of contact may then last any time)
    loss_window_torque_N_m: Positive = 60.0
    # from an impact until it is identified: the most |T_hs| of the plant (the window into contact, any time)
    entry_window_torque_N_m: Positive = 150.0
    # what the plant's parameter error inside the box acts through (the robust band): |T_m_ref - T_m|, the
    # motor's and the wheel's accelerations
    T_m_lag_N_m: Positive = 144.0
    motor_acceleration_rad_s2: Positive = 1500.0
    wheel_acceleration_rad_s2: Positive = 150.0
    # how fast the inputs the runtime holds over a sample move (the robust band's held-input terms)
    T_m_ref_rate_N_m_per_s: NonNegative = 3000.0
    p_FW_rate_Pa_per_s: NonNegative = 2.0e7


class ErrorScale(_Group):
    """Magnitudes that make the error coordinates dimensionless (x = S x~)."""

    T_m_N_m: Positive
    omega_m_rad_s: Positive
    omega_w_rad_s: Positive
    T_hs_N_m: Positive
    T_load_N_m: Positive


class StatePerUnit(_Group):
    """One value per observer-coordinate state (units in the state's name; squared per second for noise)."""

    T_m_N_m: NonNegative
    omega_m_rad_s: NonNegative
    omega_w_rad_s: NonNegative
    T_hs_N_m: NonNegative
    T_load_N_m: NonNegative


class LoadedGain(_Group):
    """A second steady-state Kalman gain for the tyre under load (``kalman.loaded``).

    The tyre model is linearised at free rolling; under load (braking, hard drive or regeneration) the slip curve's
    slope and the speed move away from it, so the model's load rate is wrong by more. The loaded gain is the Kalman
    filter with ``T_load_process_noise`` (instead of ``process_noise.T_load_N_m``). At run time the steady gain is
    ``G`` below ``|T_load^| = schedule_N_m[0]``, ``G_loaded`` above ``schedule_N_m[1]``, and the convex blend in
    between; one common P certifies both, so every blend is certified too (the P-norm is convex in the gain).
    """

    T_load_process_noise: Positive
    schedule_N_m: tuple[NonNegative, NonNegative]

    @field_validator("schedule_N_m")
    @classmethod
    def _rising(cls, value: tuple[float, float]) -> tuple[float, float]:
        if not value[0] < value[1]:
            raise ValueError("must rise: [low, high] with low < high")
        return value


class KalmanSpec(_Group):
    """The estimation gains as a Kalman filter of the observer model (``estimation_method: kalman``).

    ``process_noise``: white-noise intensity driving each state [unit^2/s] (the unknown in the model: the residual
    load rate on T_load, actuator deviations on T_m). ``entry_std``: the estimate's uncertainty when a mode is
    entered (the impact: T_hs and T_load are unknown to tens of N m). ``entry_samples``: how many samples of the
    Riccati recursion from that uncertainty are run as a gain schedule at each identified switch before the
    steady-state gain; the design uses at most ``(D - Delta) / T_s`` of them, so that the dwell-time certificate
    covers the whole schedule.
    """

    process_noise: StatePerUnit
    entry_std: StatePerUnit
    entry_samples: Annotated[int, Field(ge=0, le=1000)]
    loaded: LoadedGain | None = None


def _interval(value: Any) -> float | tuple[float, float]:
    """A box interval as written in the spec: a fraction in [0, 1) or ``[lower, upper]`` with lower <= upper."""
    if isinstance(value, int | float) and not isinstance(value, bool):
        if not (math.isfinite(value) and 0 <= value < 1):
            raise ValueError("a fraction must be in [0, 1)")
        return float(value)
    if isinstance(value, list | tuple) and len(value) == 2 and all(
            isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) for v in value):
        if not value[0] <= value[1]:
            raise ValueError("expected [lower, upper] with lower <= upper")
        return (float(value[0]), float(value[1]))
    raise ValueError("expected a fraction in [0, 1) or [lower, upper]")


Interval = Annotated[float | tuple[float, float], PlainValidator(_interval)]
"""One parameter's interval in the box: a fraction of its nominal value, or ``[lower, upper]`` in its unit."""


class MotorUncertainty(_Group):
    time_constant_s: Interval = 0.0
    inertia_kg_m2: Interval = 0.0
    viscous_friction_N_m_s_per_rad: Interval = 0.0


class DrivelineUncertainty(_Group):
    efficiency: Interval = 0.0
    backlash_half_gap_rad: Interval = 0.0
    half_shaft_stiffness_N_m_per_rad: Interval = 0.0
    half_shaft_damping_N_m_s_per_rad: Interval = 0.0


class WheelUncertainty(_Group):
    inertia_kg_m2: Interval = 0.0
    viscous_friction_N_m_s_per_rad: Interval = 0.0


class VehicleUncertainty(_Group):
    mass_kg: Interval = 0.0
    front_axle_load_fraction: Interval = 0.0
    drag_coefficient: Interval = 0.0
    frontal_area_m2: Interval = 0.0
    rolling_resistance_coefficient: Interval = 0.0
    air_density_kg_per_m3: Interval = 0.0


class TyreUncertainty(_Group):
    B: Interval = 0.0
    C: Interval = 0.0
    D: Interval = 0.0
    slip_speed_floor_m_s: Interval = 0.0


class BrakeUncertainty(_Group):
    pad_friction_coefficient: Interval = 0.0
    piston_radius_m: Interval = 0.0
    effective_radius_m: Interval = 0.0


class Uncertainty(_Group):
    """The parameter box (``uncertainty``): per group, the parameters the box supports, each a fraction of its
    nominal value or ``[lower, upper]`` (0: held at the nominal value). Which parameters can be in a box, and why
    these: :mod:`hybridcert.certificates.parameter_box`."""

    motor: MotorUncertainty = MotorUncertainty()
    driveline: DrivelineUncertainty = DrivelineUncertainty()
    wheel: WheelUncertainty = WheelUncertainty()
    vehicle: VehicleUncertainty = VehicleUncertainty()
    tyre: TyreUncertainty = TyreUncertainty()
    brake: BrakeUncertainty = BrakeUncertainty()


class LmiBounds(_Group):
    detection_cond_max: Annotated[float, Field(ge=1)]
    estimation_cond_max: Annotated[float, Field(ge=1)]
    detection_gain_norm_max: Positive | None = None
    estimation_gain_norm_max: Positive | None = None


class DesignSpec(_Group):
    sample_time_s: Positive
    load_model: Literal["tyre", "constant"] = "tyre"
    tyre_linearisation_speed_m_s: Positive = 40.0 / 3.6
    detection_delay_s: Positive
    min_dwell_s: Positive
    convergence_rate_per_s: Positive
    estimation_rate_per_s: Positive
    estimation_method: Literal["kalman", "least_gain"] = "kalman"
    kalman: KalmanSpec | None = None
    noise_sigmas: Positive
    threshold_factor: Annotated[float, Field(gt=1)]
    threshold: Positive | None = None  # a declared sigma instead of the derived one
    load_rate_bound_N_m_per_s: NonNegative
    envelope: Envelope
    error_scale: ErrorScale
    lmi: LmiBounds
    uncertainty: Uncertainty | None = None
    # the runtime identifies the motor inertia in every traverse (the shaft carries no torque there) and runs the
    # estimators on its model; needs motor.inertia_kg_m2 in the uncertainty box
    motor_inertia_identification: bool = False

    def to_dict(self) -> dict[str, Any]:
        return self.model_dump()

    @property
    def tyre_speed_m_s(self) -> float | None:
        """The observer model's tyre linearisation speed (None: the constant-load model)."""
        return self.tyre_linearisation_speed_m_s if self.load_model == "tyre" else None


def _validate(data: dict, source: str) -> DesignSpec:
    try:
        return DesignSpec.model_validate(data)
    except ValidationError as err:
        raise SpecError(validation_error_line(err, source)) from None


def default_spec() -> DesignSpec:
    text = resources.files("hybridcert.synthesis").joinpath("default_spec.yaml").read_text(encoding="utf-8")
    return _validate(yaml.safe_load(text), "default spec")


def spec_from_mapping(data: dict, source: str = "spec") -> DesignSpec:
    """A complete spec mapping validated, with the cross-key rules (D > Delta; the Kalman section)."""
    spec = _validate(data, source)
    if spec.min_dwell_s <= spec.detection_delay_s:
        raise SpecError(
            f"min_dwell_s ({spec.min_dwell_s:g} s) must exceed detection_delay_s ({spec.detection_delay_s:g} s): "
            "a transition must be identified before the next one"
        )
    if spec.estimation_method == "kalman" and spec.kalman is None:
        raise SpecError(f"{source}: estimation_method 'kalman' needs the 'kalman' section")
    return spec


def read_spec_overrides(path: str | Path | None) -> dict[str, Any]:
    """The partial spec mapping of the file at ``path`` (empty for None), its keys checked against the spec's."""
    if path is None:
        return {}
    path = Path(path)
    given = read_mapping(path, "spec file", SpecError)
    deep_merge(default_spec().to_dict(), given, str(path), SpecError)  # unknown keys are errors here already
    return given


def load_spec(path: str | Path | None = None, base: DesignSpec | dict | None = None, **overrides: Any) -> DesignSpec:
    """``base`` (default: :func:`default_spec`; e.g. a spec derived from the car), merged with the partial file at
    ``path`` and then with top-level ``overrides`` (None skipped)."""
    if base is None:
        data = default_spec().to_dict()
    else:
        data = base.to_dict() if isinstance(base, DesignSpec) else dict(base)
    if path is not None:
        path = Path(path)
        data = deep_merge(data, read_mapping(path, "spec file", SpecError), str(path), SpecError)
    given = {k: v for k, v in overrides.items() if v is not None}
    data = deep_merge(data, given, "command line", SpecError)
    return spec_from_mapping(data, str(path) if path is not None else "spec")
