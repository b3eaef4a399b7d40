"""Validated powertrain parameters (docs/design.md §2). Every key carries its unit; the YAML keys are the contract.

A user's parameter file may be partial: it is merged onto the bundled default key by key, then validated as a whole.
Validation errors become one :class:`~.errors.ParameterError` line that names the file and the field path.
"""

from __future__ import annotations

import hashlib
import json
from importlib import resources
from pathlib import Path
from typing import Annotated, Any

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from hybridcert.base import deep_merge, read_mapping, validation_error_line
from hybridcert.models.errors import ParameterError

DEFAULT_PARAMS_RESOURCE = "params/ev_powertrain.yaml"
GRAVITY_M_PER_S2 = 9.81

Positive = Annotated[float, Field(gt=0)]
NonNegative = Annotated[float, Field(ge=0)]


class _Group(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)


class MotorParams(_Group):
    time_constant_s: Positive
    inertia_kg_m2: Positive
    viscous_friction_N_m_s_per_rad: NonNegative
    max_torque_N_m: Positive
    peak_power_W: Positive


class DrivelineParams(_Group):
    gear_ratio: Positive
    efficiency: Annotated[float, Field(gt=0, le=1)]
    backlash_half_gap_rad: NonNegative
    half_shaft_count: Annotated[int, Field(ge=1, strict=True)]
    half_shaft_stiffness_N_m_per_rad: Positive
    half_shaft_damping_N_m_s_per_rad: NonNegative


class WheelParams(_Group):
    inertia_kg_m2: Positive
    viscous_friction_N_m_s_per_rad: NonNegative
    radius_m: Positive


class VehicleParams(_Group):
    mass_kg: Positive
    wheelbase_m: Positive
    drag_coefficient: NonNegative
    frontal_area_m2: NonNegative
    rolling_resistance_coefficient: NonNegative
    air_density_kg_per_m3: NonNegative
    front_axle_load_fraction: Annotated[float, Field(gt=0, le=1)]


class TyreParams(_Group):
    B: Positive
    C: Positive
    D: Positive
    E: Annotated[float, Field(le=1)]
    slip_speed_floor_m_s: Positive


class BrakeParams(_Group):
    pad_friction_coefficient: NonNegative
    piston_radius_m: Positive
    effective_radius_m: Positive
    wheel_cylinder_stiffness_N_per_m: Positive
    valve_flow_coefficient: Positive
    valve_area_m2: Positive
    fluid_density_kg_per_m3: Positive
    pressure_regularisation_Pa: Positive


class SensorParams(_Group):
    sample_time_s: Positive
    T_m_noise_std_N_m: NonNegative
    omega_m_noise_std_rad_s: NonNegative
    omega_w_noise_std_rad_s: NonNegative
    p_FW_noise_std_Pa: NonNegative
    T_m_quantum_N_m: NonNegative
    omega_m_quantum_rad_s: NonNegative
    omega_w_quantum_rad_s: NonNegative
    p_FW_quantum_Pa: NonNegative


class PowertrainParams(_Group):
    """The whole parameter file: groups motor, driveline, wheel, vehicle, tyre, brake, sensors."""

    motor: MotorParams
    driveline: DrivelineParams
    wheel: WheelParams
    vehicle: VehicleParams
    tyre: TyreParams
    brake: BrakeParams
    sensors: SensorParams

    def to_dict(self) -> dict[str, dict[str, float | int]]:
        """Nested plain dictionary with the YAML key names."""
        return self.model_dump()

    def content_hash(self) -> str:
        """SHA-256 of the resolved parameters (canonical JSON): identifies what a result was made for."""
        blob = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":")).encode()
        return hashlib.sha256(blob).hexdigest()

    def with_overrides(self, overrides: dict[str, Any], source: str = "overrides") -> PowertrainParams:
        """A new parameter set with ``overrides`` (nested, partial) merged key by key, validated."""
        return _validate(deep_merge(self.to_dict(), overrides, source, ParameterError), source)


def _validate(data: dict[str, Any], source: str) -> PowertrainParams:
    try:
        return PowertrainParams.model_validate(data)
    except ValidationError as err:
        raise ParameterError(validation_error_line(err, source)) from None


def default_params() -> PowertrainParams:
    """The bundled default EV powertrain (Table I plus documented assumptions)."""
    text = resources.files("hybridcert.models").joinpath(DEFAULT_PARAMS_RESOURCE).read_text(encoding="utf-8")
    return _validate(yaml.safe_load(text), "default parameters")


def load_params(path: str | Path | None = None) -> PowertrainParams:
    """Resolve a parameter file: the default merged with the (possibly partial) file at ``path``."""
    base = default_params()
    if path is None:
        return base
    path = Path(path)
    return base.with_overrides(read_mapping(path, "parameter file", ParameterError), source=str(path))


def params_json_schema() -> dict[str, Any]:
    """JSON Schema of a complete parameter file (a user's file may omit any key)."""
    return PowertrainParams.model_json_schema()
