"""Our fixed-step simulator against the independent reference (``solve_ivp`` with events, plain numpy).

The reference (:mod:`models.reference`) re-implements the plant from the equations without CasADi; here both
integrate the same scenario from the same initial state, and must agree on the mode sequence, on every switching
instant (10 us) and on every state and the half-shaft torque at our grid points (0.5 % of its range over the run).
"""

from __future__ import annotations

import functools
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from hybridcert.models.automaton import MODES, Mode
from hybridcert.models.parameters import load_params
from hybridcert.models.plant import STATE_NAMES, build_plant
from hybridcert.models.reference import (
    REFERENCE_STATE_NAMES,
    STATE_SCALE,
    ReferenceConstants,
    input_breakpoints,
    scalar_inputs,
    simulate_reference,
    vector_field,
)
from hybridcert.models.scenarios import SCENARIOS, get_scenario
from hybridcert.models.simulate import initial_state, simulate

REPO_ROOT = Path(__file__).resolve().parents[2]

PARAM_OVERRIDES = {
    "default": {},
    "undamped_dead_zone": {"driveline": {"half_shaft_damping_N_m_s_per_rad": 0.0}},
}
CASES = [
    ("tip-out", "default"),
    ("sine", "default"),
    ("tip-out", "undamped_dead_zone"),
    ("sine", "undamped_dead_zone"),
]

REFERENCE_METHOD = "Radau"
REFERENCE_RTOL = 1e-10  # the reference's own error is ~2e-10 of the states' ranges, ~1e-11 s on the switches
SWITCH_TIME_ATOL_S = 10e-6
STATE_RANGE_FRACTION = 0.005  # every state within 0.5 % of its range over the run
RANGE_FLOOR = 1e-9  # times STATE_SCALE: a state that stays constant (p_FW without braking) is compared to this
RHS_SEED = 20_240_611


@functools.cache
def _params(param_set: str):
    return load_params().with_overrides(PARAM_OVERRIDES[param_set])


@functools.cache
def _plant(param_set: str):
    return build_plant(_params(param_set))


@functools.cache
def _pair(scenario_name: str, param_set: str):
    """(our simulation, initial mode, the reference, the reference sampled on our grid points)."""
    plant = _plant(param_set)
    scenario = get_scenario(scenario_name)
    x0, mode0 = initial_state(plant, scenario)
    ours = simulate(plant, scenario)
    ref = simulate_reference(_params(param_set), scenario, x0, mode0, method=REFERENCE_METHOD, rtol=REFERENCE_RTOL)
    on_grid = ref.sample(ours.t_s[ours.on_grid])
    return ours, mode0, ref, on_grid


def _range_atol(values: np.ndarray, scale: float) -> float:
    return STATE_RANGE_FRACTION * max(float(np.ptp(values)), RANGE_FLOOR * scale)


def test_state_order_matches_the_plant():
    assert REFERENCE_STATE_NAMES == STATE_NAMES


@pytest.mark.parametrize("param_set", sorted(PARAM_OVERRIDES))
def test_vector_field_matches_the_plant_pointwise(param_set):
    """The hand-written right-hand side equals the CasADi one at random states, in every mode.

    The states cover the envelope and beyond it: reverse and standstill speeds (brake direction, rolling tanh,
    slip floor), motor-torque saturation and the power limit, wheel pressure above and below the master cylinder.
    """
    plant = _plant(param_set)
    K = ReferenceConstants.from_params(_params(param_set))
    rng = np.random.default_rng(np.random.SeedSequence(RHS_SEED))
    lo = np.array([-200.0, -50.0, -5.0, -0.1, -K.alpha, -2.0, 0.0])
    hi = np.array([200.0, 1200.0, 80.0, 0.1, K.alpha, 30.0, 5.0e6])
    X = rng.uniform(lo, hi, size=(200, 7))
    W = rng.uniform([-300.0, 0.0], [300.0, 5.0e6], size=(200, 2))
    for mode in MODES:
        ours = np.array([np.asarray(plant.modes[mode].rhs(x, w)).ravel() for x, w in zip(X, W, strict=True)])
        ref = np.array([vector_field(mode, x, w, K) for x, w in zip(X, W, strict=True)])
        assert_allclose(ref, ours, rtol=1e-11, atol=1e-8, err_msg=mode.label)


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_scalar_inputs_reproduce_the_scenario(name):
    scenario = get_scenario(name)
    t = np.linspace(0.0, scenario.duration_s, 20_001)
    expected = np.column_stack(scenario.inputs(t))
    f = scalar_inputs(scenario)
    got = np.array([f(float(tk)) for tk in t])
    assert_allclose(got, expected, rtol=1e-12, atol=1e-9)


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_input_breakpoints_are_the_kinks(name):
    """Every kink of the input (a jump of its slope) is within one grid step of a listed breakpoint, and back."""
    scenario = get_scenario(name)
    dt = 1e-5
    t = np.arange(0.0, scenario.duration_s, dt)
    u = np.column_stack(scenario.inputs(t)) / np.array([100.0, 1.0e6])  # N m, Pa -> order 1
    slope_jump = np.abs(np.diff(u, n=2, axis=0)).max(axis=1) / dt  # ~|slope change| at a kink, ~dt elsewhere
    kinks = t[1:-1][slope_jump > 1e-2]
    bps = np.array(input_breakpoints(scenario))
    for tk in kinks:
        assert bps.size and np.min(np.abs(bps - tk)) <= 1.5 * dt, f"{name}: kink at {tk} s not listed"
    for b in bps:
        assert kinks.size and np.min(np.abs(kinks - b)) <= 1.5 * dt, f"{name}: breakpoint {b} s is no kink"


def test_reference_pulls_no_casadi():
    """The reference is independent: importing it loads neither CasADi nor our CasADi plant or equations."""
    code = (
        "import sys, hybridcert.models.reference; "
        "print(sorted(m for m in ('casadi', 'hybridcert.models.plant', 'hybridcert.models.equations', "
        "'hybridcert.models.simulate') if m in sys.modules))"
    )
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO_ROOT), os.environ.get("PYTHONPATH", "")])}
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO_ROOT, env=env, capture_output=True, text=True,
                         check=True, timeout=60)
    assert out.stdout.strip() == "[]"


@pytest.mark.parametrize(("scenario", "param_set"), CASES)
def test_same_mode_sequence(scenario, param_set):
    ours, mode0, ref, _ = _pair(scenario, param_set)
    assert Mode(int(ours.mode[0])) == mode0 == Mode(int(ref.mode[0]))
    ours_edges = [(s.source, s.target) for s in ours.switches]
    ref_edges = [(s.source, s.target) for s in ref.switches]
    assert ours_edges == ref_edges
    assert len(ref_edges) >= 2  # the scenario does cross the gap


@pytest.mark.parametrize(("scenario", "param_set"), CASES)
def test_switching_times_agree(scenario, param_set):
    ours, _, ref, _ = _pair(scenario, param_set)
    t_ours = np.array([s.time_s for s in ours.switches])
    t_ref = np.array([s.time_s for s in ref.switches])
    assert t_ours.shape == t_ref.shape
    assert_allclose(t_ours, t_ref, rtol=0, atol=SWITCH_TIME_ATOL_S)


@pytest.mark.parametrize(("scenario", "param_set"), CASES)
def test_states_agree_on_the_grid(scenario, param_set):
    ours, _, _, ref = _pair(scenario, param_set)
    x_ours = ours.x[ours.on_grid]
    for j, name in enumerate(STATE_NAMES):
        atol = _range_atol(ref.x[:, j], STATE_SCALE[j])
        assert_allclose(x_ours[:, j], ref.x[:, j], rtol=0, atol=atol, err_msg=f"{scenario}/{param_set}: {name}")


@pytest.mark.parametrize(("scenario", "param_set"), CASES)
def test_shaft_torque_and_mode_agree_on_the_grid(scenario, param_set):
    ours, _, ref_result, ref = _pair(scenario, param_set)
    T_hs = ours.signal("T_hs")[ours.on_grid]
    assert_allclose(T_hs, ref.T_hs, rtol=0, atol=_range_atol(ref.T_hs, 100.0))
    # a grid point may carry another mode only between the two simulators' instants of the same switch
    t_grid = ref.t_s
    differ = t_grid[ours.mode[ours.on_grid] != ref.mode]
    t_switch = np.array([s.time_s for s in ref_result.switches])
    for t in differ:
        assert np.min(np.abs(t_switch - t)) <= SWITCH_TIME_ATOL_S, f"mode differs at t = {t} s"
