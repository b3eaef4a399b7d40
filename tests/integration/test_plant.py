"""The nonlinear plant through its simulator: shaft law, backlash invariants, dead zone, calibration."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from hybridcert.models.automaton import Mode
from hybridcert.models.mode_models import mode_models
from hybridcert.models.plant import IX
from tests.support import cached_plant, cached_simulation


def _k_c_alpha_i(plant):
    K = plant.constants
    return K.k, K.c, K.alpha, K.i


@pytest.mark.parametrize("param_set", ["default", "undamped_dead_zone", "one_shaft"])
@pytest.mark.parametrize("scenario", ["tip-out", "sine", "tip-in"])
def test_shaft_law_and_backlash_invariants(param_set, scenario):
    r = cached_simulation(param_set, scenario)
    k, c, alpha, i = _k_c_alpha_i(cached_plant(param_set))
    T_hs, th_d, th_b = r.signal("T_hs"), r.state("theta_d"), r.state("theta_b")
    w_m, w_w = r.state("omega_m"), r.state("omega_w")
    for mode, side in ((Mode.POSITIVE_CONTACT, 1), (Mode.NEGATIVE_CONTACT, -1)):
        rows = r.mode == int(mode)
        assert rows.any(), f"{scenario} never reaches {mode.label}"
        assert np.all(th_b[rows] == side * alpha)  # theta_b = +-alpha exactly in contact
        law = k * (th_d[rows] - th_b[rows]) + c * (w_m[rows] / i - w_w[rows])
        assert_allclose(T_hs[rows], law, rtol=1e-12, atol=1e-9)
        # the invariant T_hs >= 0 (positive) / <= 0 (negative) holds up to the event tolerance
        assert np.min(side * T_hs[rows]) > -1e-3
    gap = r.mode == int(Mode.TRAVERSE)
    assert gap.any()
    assert np.all(T_hs[gap] == 0.0)  # no torque in the gap
    assert np.max(np.abs(th_b[gap])) <= alpha * (1 + 1e-9)


def test_undamped_dead_zone_is_k_times_dz():
    """c = 0: T_hs = k dz(theta_d, alpha) at every instant, and theta_b follows theta_d in the gap."""
    r = cached_simulation("undamped_dead_zone", "tip-out")
    k, _, alpha, _ = _k_c_alpha_i(cached_plant("undamped_dead_zone"))
    th_d = r.state("theta_d")
    dz = np.where(th_d > alpha, th_d - alpha, np.where(th_d < -alpha, th_d + alpha, 0.0))
    assert_allclose(r.signal("T_hs"), k * dz, rtol=1e-9, atol=k * 1e-9)
    gap = r.mode == int(Mode.TRAVERSE)
    # equal up to the twist left at the located switching instant (|T_hs| < 1e-5 N m there)
    assert_allclose(r.state("theta_b")[gap], th_d[gap], rtol=0, atol=1e-9)


def test_tip_out_calibration_matches_the_paper():
    """positive contact -> traverse -> negative contact; traverse starts in [3.0, 3.15] s, lasts 20-100 ms."""
    r = cached_simulation("default", "tip-out")
    timeline = r.mode_timeline()
    assert [m for _, _, m in timeline[:3]] == [Mode.POSITIVE_CONTACT, Mode.TRAVERSE, Mode.NEGATIVE_CONTACT]
    start, end, _ = timeline[1]
    assert 3.0 <= start <= 3.15
    assert 0.020 <= end - start <= 0.100


def test_sine_traverse_near_four_seconds():
    r = cached_simulation("default", "sine")
    start, end, mode = r.mode_timeline()[1]
    assert mode == Mode.TRAVERSE
    assert 3.9 <= start <= 4.2
    assert 0.05 <= end - start <= 0.3


def test_switch_instants_lie_on_the_guards():
    """At each switch the leaving guard is zero to within the event tolerance times its rate."""
    plant = cached_plant("default")
    r = cached_simulation("default", "sine")
    alpha = plant.constants.alpha
    rows = np.flatnonzero(~r.on_grid)
    assert len(rows) == len(r.switches) >= 3
    for row, sw in zip(rows, r.switches, strict=True):
        assert r.t_s[row] == sw.time_s
        x = r.x[row]
        if sw.target == Mode.TRAVERSE:
            side = 1 if sw.source == Mode.POSITIVE_CONTACT else -1
            # T_hs changes by at most ~1e5 N m/s, so 1e-9 s of event tolerance leaves < 1e-3 N m
            assert abs(plant.contact_shaft_torque(side, x)) < 1e-3
        else:
            assert x[IX["theta_b"]] == (alpha if sw.target == Mode.POSITIVE_CONTACT else -alpha)


def test_full_plant_jacobian_agrees_with_mode_models():
    """Two derivations: the 7-state plant's Jacobian and the paper-coordinate A share the rows of T_m, omega_m,
    theta_d (omega_m's T_hs column reached through theta_d in contact: dT_hs/dtheta_d = k)."""
    plant = cached_plant("default")
    K = plant.constants
    A = mode_models(plant.params, "paper")[Mode.POSITIVE_CONTACT].A
    x = np.array([20.0, 300.0, 38.0, 0.03, K.alpha, 12.0, 0.0])
    J = np.array(plant.modes[Mode.POSITIVE_CONTACT].jacobian(x, np.array([20.0, 0.0])))
    assert_allclose(J[0, 0], A[0, 0], rtol=1e-12)
    assert_allclose(J[1, 0], A[1, 0], rtol=1e-12)
    assert_allclose(J[1, IX["theta_d"]], A[1, 5] * K.k, rtol=1e-12)
    assert_allclose(J[3, [1, 2]], A[3, [1, 2]], rtol=1e-12)


def test_grid_is_aligned_with_the_sample_time(tip_out):
    Ts = 1e-3
    ratio = round(Ts / tip_out.step_s)
    assert abs(ratio * tip_out.step_s - Ts) < 1e-15
    grid_t = tip_out.t_s[tip_out.on_grid]
    assert_allclose(np.diff(grid_t), tip_out.step_s, rtol=1e-9)
    assert np.all(np.diff(tip_out.t_s) > 0)


def test_vehicle_decelerates_under_braking(tip_out):
    v = tip_out.state("v")
    t = tip_out.t_s
    assert v[np.searchsorted(t, 3.0)] > v[0]  # driving at 60 N m accelerates
    assert v[-1] < v[np.searchsorted(t, 3.0)]  # 3 MPa and regen decelerate
    p = tip_out.state("p_FW")
    assert_allclose(p[-1], 3.0e6, rtol=1e-3)  # the wheel cylinder reaches the master-cylinder pressure
