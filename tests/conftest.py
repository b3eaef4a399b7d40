"""Shared fixtures: plants and simulations are built once per test session (they are frozen)."""

from __future__ import annotations

import functools

import pytest

from hybridcert.models.parameters import load_params
from hybridcert.models.plant import build_plant
from hybridcert.models.scenarios import get_scenario
from hybridcert.models.simulate import simulate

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


@pytest.fixture(scope="session")
def tip_out():
    return cached_simulation("default", "tip-out")
