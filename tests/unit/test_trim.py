"""The simulator's start-up trim: every valid car starts in the contact equilibrium of its t = 0 command, or the
trim refuses in one line that says why.

The property test draws cars over a wide box inside the parameter schema (every parameter that shapes the driveline
and the tyre, from a fifth to five times the bundled value; undamped shafts, no lash, one or two shafts), a scenario
and its start speed, and asserts the numbers: the relative-equilibrium residual of the state derivative
(:func:`~hybridcert.models.simulate.trim_residual`) within :data:`~hybridcert.models.simulate.TRIM_TOLERANCE`,
theta_b at the flank of T_hs's sign, and the first 20 ms of the simulation in that contact mode with T_hs within
a stated drift of its trimmed value. A refusal is accepted only as the tyre's (one line, a ScenarioError), and only
when the tyre cannot carry the start torque, which the test checks on its own (the wheel's torque balance at the
peak force).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hybridcert.models.automaton import Mode
from hybridcert.models.errors import ScenarioError
from hybridcert.models.parameters import GRAVITY_M_PER_S2, default_params, load_params
from hybridcert.models.plant import IX, build_plant
from hybridcert.models.scenarios import get_scenario
from hybridcert.models.simulate import TRIM_TOLERANCE, initial_state, peak_slip, simulate, trim, trim_residual

STEADY_START_S = 0.020
"""How long the default scenarios hold their t = 0 command (to within 0.03 % for the sine): the run must stay in
its start mode that long."""
DRIFT_N_M = 0.5
"""How far T_hs may move from its trimmed value in those 20 ms [N m], plus 1 % of it: the relative equilibrium
drifts only with the vehicle's speed (drag, the power limit) and the sine's command."""

SCALED = {  # (group, key): drawn log-uniformly from a fifth to five times the bundled value
    ("motor", "inertia_kg_m2"), ("motor", "time_constant_s"), ("motor", "viscous_friction_N_m_s_per_rad"),
    ("motor", "max_torque_N_m"), ("motor", "peak_power_W"), ("driveline", "backlash_half_gap_rad"),
    ("driveline", "half_shaft_stiffness_N_m_per_rad"), ("driveline", "half_shaft_damping_N_m_s_per_rad"),
    ("wheel", "inertia_kg_m2"), ("wheel", "viscous_friction_N_m_s_per_rad"), ("wheel", "radius_m"),
    ("vehicle", "mass_kg"), ("vehicle", "drag_coefficient"), ("vehicle", "frontal_area_m2"),
    ("vehicle", "rolling_resistance_coefficient"), ("tyre", "slip_speed_floor_m_s"),
}
BASE = default_params().to_dict()


@st.composite
def cars(draw):
    over: dict[str, dict] = {}
    for group, key in sorted(SCALED):
        factor = math.exp(draw(st.floats(math.log(0.2), math.log(5.0))))
        over.setdefault(group, {})[key] = BASE[group][key] * factor
    d = over["driveline"]
    d["gear_ratio"] = draw(st.floats(3.0, 14.0))
    d["efficiency"] = draw(st.floats(0.85, 1.0))
    d["half_shaft_count"] = draw(st.sampled_from([1, 2]))
    if draw(st.booleans()):
        d["half_shaft_damping_N_m_s_per_rad"] = draw(st.sampled_from([0.0, 0.5, 2.0]))  # the light-damping corner
    if draw(st.integers(0, 7)) == 0:
        d["backlash_half_gap_rad"] = 0.0
    over["vehicle"]["front_axle_load_fraction"] = draw(st.floats(0.4, 1.0))
    over["tyre"] = {**over.get("tyre", {}), "B": draw(st.floats(5.0, 15.0)), "C": draw(st.floats(0.8, 2.2)),
                    "D": draw(st.floats(0.6, 1.2)), "E": draw(st.floats(-1.0, 1.0))}
    scenario = get_scenario(draw(st.sampled_from(["tip-out", "sine", "tip-in", "tip-in-out"])),
                            initial_speed_m_s=draw(st.floats(2.0, 35.0)))
    return default_params().with_overrides(over), scenario


def _tyre_overloaded(plant, scenario) -> bool:
    """The test's own reading of a refusal: at the tyre's peak force (slip +-peak) the twist would still
    accelerate the same way, i.e. even the largest force the tyre can give does not hold the wheel with the motor.

    In the relative equilibrium the wheel and the motor accelerate together at a / r; the motor side's torque
    balance then gives T_hs, and the wheel side's gives the tyre force the wheel needs. The tyre is overloaded when
    that force lies outside +-F_z D sin(C atan(...)) at the peak slip for both signs of the imbalance.
    """
    K = plant.constants
    T_ref0, p0 = (float(np.asarray(a).reshape(-1)[0]) for a in scenario.inputs(np.array([0.0])))
    v = scenario.initial_speed_m_s
    kappa = peak_slip(K.B, K.C, K.E)

    def needed_minus_available(sign: float) -> float:
        Bk = K.B * sign * kappa
        F = K.F_z * K.D * math.sin(K.C * math.atan(Bk - K.E * (Bk - math.atan(Bk))))
        omega_w = (v + sign * kappa * math.hypot(v, K.v_floor)) / K.r
        omega_m = K.i * omega_w
        limit = min(K.T_max, K.P_max / max(abs(omega_m), 1e-6))
        T_m = min(max(T_ref0, -limit), limit)
        drag = 0.5 * K.rho_air * K.C_d * K.A_f * v * abs(v) + K.m * GRAVITY_M_PER_S2 * K.f_r * math.tanh(v / 0.1)
        a = (K.n * F - drag) / K.m
        T_hs = (T_m - K.b_m * omega_m - K.J_m * K.i * a / K.r) * K.eta * K.i / K.n
        T_hb = K.brake_gain * p0 * math.tanh(omega_w / 0.5)
        wheel_acc = (T_hs - K.b_w * omega_w - T_hb - K.r * F) / K.J_w
        return wheel_acc - a / K.r  # > 0: the wheel runs ahead of the car even at this force

    return needed_minus_available(+1.0) > 0.0 or needed_minus_available(-1.0) < 0.0


def _assert_trimmed(plant, scenario):
    K = plant.constants
    try:
        start = trim(plant, scenario)
    except ScenarioError as err:
        msg = str(err)
        assert "\n" not in msg and "tyre" in msg and f"scenario '{scenario.name}'" in msg
        assert _tyre_overloaded(plant, scenario), msg
        return None
    w0 = np.array([float(np.asarray(a).reshape(-1)[0]) for a in scenario.inputs(np.array([0.0]))])
    res = trim_residual(plant, start.x, start.mode, w0)
    for key in ("T_m_rate_N_m_per_s", "T_hs_rate_N_m_per_s", "twist_acceleration_N_m", "slip_acceleration_N_m"):
        assert res[key] <= TRIM_TOLERANCE, (key, res)
    assert res["theta_b_rate_rad_s"] == 0.0 and res["p_FW_rate_Pa_s"] == 0.0 and res["theta_b_off_flank_rad"] == 0.0
    side = 1 if start.mode == Mode.POSITIVE_CONTACT else -1
    assert start.mode in (Mode.POSITIVE_CONTACT, Mode.NEGATIVE_CONTACT)
    assert start.x[IX["theta_b"]] == side * K.alpha
    assert side * start.shaft_torque_N_m >= 0.0
    assert plant.contact_shaft_torque(side, start.x) == pytest.approx(start.shaft_torque_N_m, abs=1e-9, rel=1e-12)
    assert abs(start.slip) <= peak_slip(K.B, K.C, K.E)
    return start


@settings(max_examples=8, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(cars())
def test_random_valid_cars_start_in_their_contact_equilibrium(car):
    _check_car(*car)


@pytest.mark.slow
@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(cars())
def test_random_valid_cars_start_in_their_contact_equilibrium_many(car):
    _check_car(*car)


def _check_car(params, scenario):
    plant = build_plant(params)
    start = _assert_trimmed(plant, scenario)
    if start is None:
        return
    run = simulate(plant, scenario, duration_s=STEADY_START_S)
    assert run.switches == (), [(s.time_s, s.target.label) for s in run.switches]
    assert np.all(run.mode == int(start.mode))
    T_hs = run.signal("T_hs")
    drift = float(np.max(np.abs(T_hs - start.shaft_torque_N_m)))
    assert drift <= DRIFT_N_M + 0.01 * abs(start.shaft_torque_N_m), drift


LIGHT_LOW_DAMPING = {"motor": {"inertia_kg_m2": 0.217, "time_constant_s": 0.0131, "max_torque_N_m": 80.3,
                               "peak_power_W": 115688.0},
                     "driveline": {"gear_ratio": 4.347, "backlash_half_gap_rad": 0.0405,
                                   "half_shaft_stiffness_N_m_per_rad": 1793.0,
                                   "half_shaft_damping_N_m_s_per_rad": 6.74, "half_shaft_count": 1},
                     "wheel": {"inertia_kg_m2": 0.231, "radius_m": 0.966}, "vehicle": {"mass_kg": 796.0}}


def test_light_car_with_low_damping_starts_the_sine_in_contact():
    """The car on which the former trim's solver stopped short of its tolerance and fell back to mid-gap: the sine
    then began in the traverse for its first 30 ms. Its equilibrium is T_hs = 145.00 N m on the positive flank."""
    plant = build_plant(default_params().with_overrides(LIGHT_LOW_DAMPING))
    start = _assert_trimmed(plant, get_scenario("sine"))
    assert start.mode == Mode.POSITIVE_CONTACT
    assert start.shaft_torque_N_m == pytest.approx(144.999, abs=1e-3)
    run = simulate(plant, get_scenario("sine"), duration_s=STEADY_START_S)
    assert run.switches == ()


def test_bundled_car_trim_is_the_quasi_steady_state():
    """The bundled car's start states (T_hs on the tip-out 216.80 N m, the tip-in -78.44 N m), with the tip-out's
    twist and wheel speed reproduced from the torque balances by hand: T_m = 60 N m, omega_m = i omega_w."""
    plant = build_plant(load_params())
    tip_out = trim(plant, get_scenario("tip-out"))
    assert tip_out.mode == Mode.POSITIVE_CONTACT
    assert tip_out.shaft_torque_N_m == pytest.approx(216.804, abs=1e-3)
    assert tip_out.x[IX["T_m"]] == 60.0
    assert tip_out.x[IX["omega_m"]] == pytest.approx(7.881 * tip_out.x[IX["omega_w"]], rel=1e-15)
    tip_in = trim(plant, get_scenario("tip-in"))
    assert tip_in.mode == Mode.NEGATIVE_CONTACT
    assert tip_in.shaft_torque_N_m == pytest.approx(-78.440, abs=1e-3)
    assert initial_state(plant, get_scenario("tip-in"))[1] == Mode.NEGATIVE_CONTACT


def test_torque_beyond_the_inverter_limit_trims_at_the_limit():
    """A start command above the motor's limit: T_m is the limited command (dT_m/dt = 0), not the command."""
    plant = build_plant(load_params())
    start = trim(plant, get_scenario("tip-out", drive_torque_N_m=500.0))
    assert start.x[IX["T_m"]] == 144.0
    assert start.residual["T_m_rate_N_m_per_s"] == 0.0


def test_a_tyre_that_cannot_carry_the_start_torque_is_refused_in_one_line():
    """A light car with a single shaft, a small wheel and a 20:1 reduction: 60 N m at the motor needs about
    5900 N at the road, against the tyre's 2331 N; regenerating at 140 N m would lock the wheel."""
    over = {"motor": {"inertia_kg_m2": 0.0137, "peak_power_W": 118000.0},
            "driveline": {"gear_ratio": 20.1, "half_shaft_count": 1}, "wheel": {"radius_m": 0.195},
            "vehicle": {"mass_kg": 396.0}}
    plant = build_plant(default_params().with_overrides(over))
    with pytest.raises(ScenarioError) as err:
        initial_state(plant, get_scenario("tip-out"))
    msg = str(err.value)
    assert "\n" not in msg and "spin up" in msg and "tyre's peak force" in msg
    assert _tyre_overloaded(plant, get_scenario("tip-out"))
    with pytest.raises(ScenarioError, match="lock"):
        initial_state(plant, get_scenario("tip-in", regen_torque_N_m=-140.0))


@pytest.mark.parametrize(("B", "C", "E", "expected"), [(10.0, 1.9, 0.97, None), (10.0, 0.9, 0.5, 1.0),
                                                       (10.0, 1.2, 1.0, 1.0)])
def test_peak_slip_is_the_magic_formula_maximum(B, C, E, expected):
    kappa = peak_slip(B, C, E)
    if expected is not None:
        assert kappa == expected
        return

    def force(k):
        Bk = B * k
        return math.sin(C * math.atan(Bk - E * (Bk - math.atan(Bk))))

    grid = np.linspace(0.0, 1.0, 200_001)
    values = np.array([force(k) for k in grid])
    assert kappa == pytest.approx(grid[int(np.argmax(values))], abs=1e-5)
    assert force(kappa) == pytest.approx(1.0, abs=1e-12)
