"""What the test modules share, built once per test session: plants, simulations and the default design.

Plants, simulations and gain documents are frozen, so one copy serves every test; the plain-dict form of the gain
document is made fresh on each call, so a test may change it.
"""

from __future__ import annotations

import functools
from typing import Any

from hybridcert.models.parameters import load_params
from hybridcert.models.plant import build_plant
from hybridcert.models.scenarios import get_scenario
from hybridcert.models.simulate import simulate
from hybridcert.observer.gainfile import GainDocument
from hybridcert.synthesis.gainfile import SynthesisResult, synthesize
from hybridcert.synthesis.spec import load_spec

PARAM_SETS = {
    "default": {},
    "undamped_dead_zone": {"driveline": {"half_shaft_damping_N_m_s_per_rad": 0.0}},
    "one_shaft": {"driveline": {"half_shaft_count": 1}},
}


@functools.cache
def cached_plant(param_set: str):
    return build_plant(load_params().with_overrides(PARAM_SETS[param_set]))


@functools.cache
def cached_simulation(param_set: str, scenario: str):
    return simulate(cached_plant(param_set), get_scenario(scenario))


@functools.cache
def default_synthesis() -> SynthesisResult:
    """The default parameters and spec, synthesized once per test session."""
    return synthesize(load_params(), load_spec())


def default_gain_document() -> GainDocument:
    """The default design's typed gain document (immutable, shared)."""
    return default_synthesis().gains


def default_gain_dict() -> dict[str, Any]:
    """The default design's gain file as a plain mapping, a new copy on every call."""
    return default_synthesis().gains.to_dict()


@functools.cache
def inertia_synthesis() -> SynthesisResult:
    """The default design with the motor inertia identified in the traverse (``motor_inertia_identification``)."""
    spec = load_spec().model_copy(update={"motor_inertia_identification": True})
    return synthesize(load_params(), spec)
