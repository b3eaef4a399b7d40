"""Structural analysis: PBH test, Kalman decomposition, indistinguishable modes, scaling.

See docs/design.md §4.1, §4.2, §4.4.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
import pytest
import yaml
from numpy.testing import assert_allclose
from scipy.linalg import subspace_angles

from hybridcert.models.automaton import MODES, Mode
from hybridcert.models.mode_models import COORDINATES, mode_models
from hybridcert.models.parameters import load_params
from hybridcert.synthesis.structure import (
    SCALING_CONVENTION,
    StructureInputError,
    analyse,
    indistinguishable_mode_pairs,
    kalman_observable_decomposition,
    nominal_scaling,
    pbh_observability,
)

CONTACT = (Mode.NEGATIVE_CONTACT, Mode.POSITIVE_CONTACT)


@functools.cache
def _params():
    return load_params()


@functools.cache
def _models(coordinates: str):
    return mode_models(_params(), coordinates)


@functools.cache
def _analysis(scaled: bool = True):
    return analyse(_params(), scaled=scaled)


def _unobservable_at_zero(report):
    zero = [e for e in report.unobservable if e.eigenvalue == 0]
    assert len(zero) == 1
    return zero[0]


def _weights(eig) -> dict[str, float]:
    return {s.name: s.weight for s in eig.states}


def _assert_same_multiset(a, b, atol):
    a, b = list(np.asarray(a, dtype=complex)), list(np.asarray(b, dtype=complex))
    assert len(a) == len(b)
    for z in a:
        j = int(np.argmin([abs(z - w) for w in b]))
        assert abs(z - b[j]) <= atol, (z, b)
        b.pop(j)


# ---------------------------------------------------------------------------------------------------- default plant


@pytest.mark.parametrize("scaled", [True, False])
def test_paper_contact_rank_4_of_6_unobservable_zero_on_theta_d_theta_b(scaled):
    for mode in CONTACT:
        entry = _analysis(scaled).mode("paper", mode.label)
        pbh = entry.pbh
        assert (pbh.observability_rank, pbh.n_x) == (4, 6)
        assert not pbh.observable and not pbh.detectable and pbh.consistent
        assert len(pbh.unobservable) == 1
        zero = _unobservable_at_zero(pbh)
        assert (zero.algebraic_multiplicity, zero.pbh_nullity, zero.unobservable_multiplicity) == (2, 2, 2)
        assert not zero.stable
        w = _weights(zero)
        assert set(w) == {"theta_d_rad", "theta_b_rad"}
        assert_allclose([w["theta_d_rad"], w["theta_b_rad"]], [1.0, 1.0], rtol=0, atol=1e-12)
        assert pbh.unobservable_states == ("theta_d_rad", "theta_b_rad")
        assert (entry.kalman.rank, entry.kalman.n_unobservable) == (4, 2)


@pytest.mark.parametrize("scaled", [True, False])
def test_paper_traverse_rank_3_of_6_unobservable_zero_on_theta_d_theta_b_T_hs(scaled):
    p = _params().driveline
    pbh = _analysis(scaled).mode("paper", "traverse").pbh
    assert (pbh.observability_rank, pbh.n_x) == (3, 6)
    assert not pbh.observable and not pbh.detectable and pbh.consistent
    zero = _unobservable_at_zero(pbh)
    assert (zero.algebraic_multiplicity, zero.pbh_nullity, zero.unobservable_multiplicity) == (2, 2, 2)
    w = _weights(zero)
    assert set(w) == {"theta_d_rad", "theta_b_rad", "T_hs_N_m"}
    # span{theta_d = theta_b (the gap dynamics' fixed point), T_hs}: projector diagonal 1/2, 1/2, 1
    # (theta_d and theta_b share one nominal magnitude, so this holds scaled and unscaled)
    assert_allclose([w["theta_d_rad"], w["theta_b_rad"], w["T_hs_N_m"]], [0.5, 0.5, 1.0], rtol=0, atol=1e-12)
    # the gap dynamics theta_b' = ... - (k/c) theta_b: unobservable but stable
    gap = [e for e in pbh.unobservable if e.eigenvalue != 0]
    assert len(gap) == 1
    k_over_c = p.half_shaft_stiffness_N_m_per_rad / p.half_shaft_damping_N_m_s_per_rad
    assert_allclose(gap[0].eigenvalue, -k_over_c, rtol=1e-12)
    assert gap[0].stable
    assert set(_weights(gap[0])) == {"theta_b_rad"}
    assert pbh.unobservable_states == ("theta_d_rad", "theta_b_rad", "T_hs_N_m")


def test_paper_traverse_undamped_dead_zone_has_a_triple_zero():
    p = _params().with_overrides({"driveline": {"half_shaft_damping_N_m_s_per_rad": 0.0}})
    pbh = analyse(p, coordinates=("paper",)).mode("paper", "traverse").pbh
    assert pbh.observability_rank == 3
    assert len(pbh.unobservable) == 1
    zero = _unobservable_at_zero(pbh)
    assert (zero.algebraic_multiplicity, zero.pbh_nullity, zero.unobservable_multiplicity) == (3, 3, 3)
    assert_allclose(sorted(_weights(zero).values()), [1.0, 1.0, 1.0], rtol=0, atol=1e-12)


@pytest.mark.parametrize("scaled", [True, False])
def test_observer_contact_observable_traverse_not_detectable(scaled):
    a = _analysis(scaled)
    for mode in CONTACT:
        pbh = a.mode("observer", mode.label).pbh
        assert (pbh.observability_rank, pbh.n_x) == (5, 5)
        assert pbh.observable and pbh.detectable and pbh.consistent
        assert pbh.unobservable == ()
        assert min(e.sigma_observable for e in pbh.eigenvalues) > 1e3 * dict(pbh.tolerances)["rank_tol"]
    pbh = a.mode("observer", "traverse").pbh
    assert (pbh.observability_rank, pbh.n_x) == (4, 5)
    assert not pbh.observable and not pbh.detectable and pbh.consistent
    assert len(pbh.unobservable) == 1
    zero = _unobservable_at_zero(pbh)
    # 0 is a double eigenvalue (T_hs and T_load); only T_hs is unobservable
    assert (zero.algebraic_multiplicity, zero.pbh_nullity, zero.unobservable_multiplicity) == (2, 1, 1)
    assert set(_weights(zero)) == {"T_hs_N_m"}
    assert_allclose(_weights(zero)["T_hs_N_m"], 1.0, rtol=0, atol=1e-12)


def test_eigenvalues_of_the_report_are_those_of_A():
    for coords in COORDINATES:
        for mode, model in _models(coords).items():
            pbh = _analysis().mode(coords, mode.label).pbh
            listed = [e.eigenvalue for e in pbh.eigenvalues for _ in range(e.algebraic_multiplicity)]
            _assert_same_multiset(listed, np.linalg.eigvals(model.A), atol=1e-9)


# ---------------------------------------------------------------------------------------------------- hand-made cases


def test_diagonal_stable_unobservable_eigenvalue_is_detectable():
    A = np.diag([-1.0, -2.0, -3.0])
    C = np.array([[1.0, 1.0, 0.0]])
    r = pbh_observability(A, C, ["a", "b", "c"])
    assert r.observability_rank == 2
    assert not r.observable and r.detectable and r.consistent
    (u,) = r.unobservable
    assert u.eigenvalue == -3.0 and u.stable
    assert [(s.name, s.weight) for s in u.states] == [("c", pytest.approx(1.0, abs=1e-14))]
    assert_allclose(np.abs(u.basis.ravel()), [0.0, 0.0, 1.0], atol=1e-14)


def test_diagonal_unstable_unobservable_eigenvalue_is_not_detectable():
    A = np.diag([-1.0, 2.0])
    C = np.array([[1.0, 0.0]])
    r = pbh_observability(A, C, ["a", "b"])
    assert r.observability_rank == 1 and not r.observable and not r.detectable
    (u,) = r.unobservable
    assert u.eigenvalue == 2.0 and not u.stable
    assert u.state_names == ("b",)


def test_eigenvalue_on_the_imaginary_axis_is_not_stable():
    A = np.array([[0.0, 1.0, 0.0], [-4.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # oscillator at +/- 2j, unmeasured
    C = np.array([[0.0, 0.0, 1.0]])
    r = pbh_observability(A, C)
    assert r.observability_rank == 1 and not r.detectable
    assert sorted(e.eigenvalue.imag for e in r.unobservable) == pytest.approx([-2.0, 2.0], abs=1e-12)
    assert all(not e.stable for e in r.unobservable)
    for e in r.unobservable:
        assert set(e.state_names) == {"x0", "x1"}
        assert_allclose(sum(s.weight for s in e.states), 1.0, atol=1e-12)
        M = np.vstack([e.eigenvalue * np.eye(3) - A, C])
        assert np.linalg.norm(M @ e.basis) < 1e-12


def test_repeated_eigenvalue_partly_observable():
    A = -np.eye(2)
    r = pbh_observability(A, np.array([[1.0, 0.0]]))
    (e,) = r.eigenvalues
    assert (e.algebraic_multiplicity, e.pbh_nullity, e.unobservable_multiplicity) == (2, 1, 1)
    assert e.state_names == ("x1",) and e.stable and r.detectable


def test_two_dimensional_unobservable_subspace_at_zero():
    A = np.diag([0.0, 0.0, -1.0])
    A[2, 0] = 1.0  # x0 drives the measured x2; x1 is unmeasured and isolated
    r = pbh_observability(A, np.array([[0.0, 0.0, 1.0]]))
    (zero,) = r.unobservable
    assert (zero.algebraic_multiplicity, zero.pbh_nullity) == (2, 1)
    assert zero.state_names == ("x1",)
    B = np.diag([0.0, 0.0, -1.0])
    r = pbh_observability(B, np.array([[0.0, 0.0, 1.0]]))
    (zero,) = r.unobservable
    assert (zero.algebraic_multiplicity, zero.pbh_nullity, zero.unobservable_multiplicity) == (2, 2, 2)
    assert zero.state_names == ("x0", "x1") and not zero.stable and r.observability_rank == 1


def _rotation(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(np.random.SeedSequence(seed))
    Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    return Q


@pytest.mark.parametrize("lam, detectable", [(-1.0, True), (0.0, False)])
def test_jordan_block_2_rotated(lam, detectable):
    J = np.array([[lam, 1.0], [0.0, lam]])
    Q = _rotation(2, 7)
    A = Q @ J @ Q.T  # eig() now splits the double eigenvalue by ~sqrt(eps)
    # measuring the head of the chain (x1' = lam x1 + x2) sees everything
    r = pbh_observability(A, np.array([[1.0, 0.0]]) @ Q.T)
    assert r.observable and r.observability_rank == 2 and r.consistent
    (e,) = r.eigenvalues
    assert e.algebraic_multiplicity == 2
    assert_allclose(e.eigenvalue, lam, atol=1e-12)
    # measuring the tail sees only x2: the eigenvector e1 is unobservable
    r = pbh_observability(A, np.array([[0.0, 1.0]]) @ Q.T)
    assert r.observability_rank == 1 and not r.observable and r.detectable is detectable and r.consistent
    (e,) = r.unobservable
    assert (e.algebraic_multiplicity, e.pbh_nullity, e.unobservable_multiplicity) == (2, 1, 1)
    assert_allclose(np.abs(Q.T @ e.basis[:, 0]), [1.0, 0.0], atol=1e-8)


def test_jordan_block_3_unobservable_chain():
    J = np.array([[-1.0, 1.0, 0.0], [0.0, -1.0, 1.0], [0.0, 0.0, -1.0]])
    C = np.array([[0.0, 0.0, 1.0]])  # sees x3 only: x1, x2 form an unobservable Jordan chain of length 2
    r = pbh_observability(J, C)
    assert r.observability_rank == 1 and r.detectable and r.consistent
    (e,) = r.eigenvalues
    assert (e.algebraic_multiplicity, e.pbh_nullity, e.unobservable_multiplicity) == (3, 1, 2)
    assert e.state_names == ("x0",)
    assert "(x2, 1 eigenvector)" in e.describe()
    # rotated, rounding splits the triple eigenvalue by ~eps^(1/3): the default grouping is too tight, and says so
    Q = _rotation(3, 11)
    A, CQ = Q @ J @ Q.T, C @ Q.T
    assert not pbh_observability(A, CQ).consistent
    r = pbh_observability(A, CQ, eig_group_tol=1e-4)
    assert r.consistent and r.observability_rank == 1
    (e,) = r.eigenvalues
    assert (e.algebraic_multiplicity, e.pbh_nullity, e.unobservable_multiplicity) == (3, 1, 2)
    assert_allclose(e.eigenvalue, -1.0, atol=1e-12)
    assert_allclose(np.abs(Q.T @ e.basis[:, 0]), [1.0, 0.0, 0.0], atol=1e-6)


def test_bad_input_names_the_matrix():
    with pytest.raises(StructureInputError, match=r"^A: "):
        pbh_observability(np.zeros((2, 3)), np.zeros((1, 3)))
    with pytest.raises(StructureInputError, match=r"^C: "):
        pbh_observability(np.zeros((2, 2)), np.zeros((1, 3)))
    with pytest.raises(StructureInputError, match=r"^state_names: "):
        pbh_observability(np.zeros((2, 2)), np.zeros((1, 2)), ["a"])
    with pytest.raises(StructureInputError, match=r"^A: .*non-finite"):
        kalman_observable_decomposition(np.array([[np.nan]]), np.ones((1, 1)))
    with pytest.raises(StructureInputError, match=r"^tol: "):
        kalman_observable_decomposition(np.eye(2), np.ones((1, 2)), tol=0.0)
    assert issubclass(StructureInputError, ValueError)


# ---------------------------------------------------------------------------------------------------- Kalman


@pytest.mark.parametrize("coords", COORDINATES)
@pytest.mark.parametrize("scaled", [True, False])
def test_kalman_decomposition_of_the_mode_models(coords, scaled):
    S = nominal_scaling(_params())
    for mode, m in _models(coords).items():
        A, C = (S.scale_model(coords, m.A, m.B, m.C, m.F)[k] for k in (0, 2)) if scaled else (m.A, m.C)
        kd = kalman_observable_decomposition(A, C)
        assert kd.invariance_residual < 1e-10 and kd.kernel_residual < 1e-10 and kd.orthogonality_residual < 1e-12
        W = np.hstack([kd.W_o, kd.W_u])
        assert_allclose(W.T @ W, np.eye(m.n_x), atol=1e-12)
        assert_allclose(kd.A_o, kd.W_o.T @ A @ kd.W_o, rtol=0, atol=1e-12 * np.linalg.norm(A))
        assert_allclose(kd.C_o, C @ kd.W_o, rtol=0, atol=1e-12)
        sub = pbh_observability(kd.A_o, kd.C_o)
        assert sub.observable and sub.observability_rank == kd.rank
        eigs = np.concatenate([np.linalg.eigvals(kd.A_o), np.linalg.eigvals(kd.A_u)])
        _assert_same_multiset(eigs, np.linalg.eigvals(A), atol=1e-8 * np.linalg.norm(A, 2))
        expected_rank = {("paper", True): 4, ("paper", False): 3, ("observer", True): 5, ("observer", False): 4}
        assert kd.rank == expected_rank[coords, mode in CONTACT]
        assert_allclose(kd.A_uo, kd.W_u.T @ A @ kd.W_o, rtol=0, atol=1e-12 * np.linalg.norm(A))


def test_kalman_decomposition_recovers_a_planted_unobservable_subspace():
    rng = np.random.default_rng(np.random.SeedSequence(2024))
    n, r, p = 7, 4, 2
    Az = rng.standard_normal((n, n))
    Az[:r, r:] = 0.0  # the unobservable part does not drive the observable one
    Cz = np.hstack([rng.standard_normal((p, r)), np.zeros((p, n - r))])
    T = _rotation(n, 5)
    A, C = T @ Az @ T.T, Cz @ T.T
    kd = kalman_observable_decomposition(A, C)
    assert kd.rank == r
    assert kd.invariance_residual < 1e-12 and kd.kernel_residual < 1e-12
    assert np.max(subspace_angles(kd.W_u, T[:, r:])) < 1e-10
    _assert_same_multiset(np.linalg.eigvals(kd.A_u), np.linalg.eigvals(Az[r:, r:]), atol=1e-10)
    _assert_same_multiset(np.linalg.eigvals(kd.A_o), np.linalg.eigvals(Az[:r, :r]), atol=1e-10)


def test_kalman_decomposition_of_an_observable_pair_is_trivial():
    kd = kalman_observable_decomposition(np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([[1.0, 0.0]]))
    assert kd.rank == 2 and kd.W_u.shape == (2, 0) and kd.A_u.shape == (0, 0)
    assert kd.invariance_residual == 0.0 and kd.kernel_residual == 0.0


# ---------------------------------------------------------------------------------------------------- pairs


@pytest.mark.parametrize("coords", COORDINATES)
def test_negative_and_positive_contact_are_the_only_indistinguishable_pair(coords):
    pairs = indistinguishable_mode_pairs(_models(coords))
    assert [p.modes for p in pairs] == [("negative_contact", "positive_contact")]
    (pair,) = pairs
    assert pair.coordinates == coords and pair.relative_difference == 0.0 and pair.same_F
    for words in ("traverse", "omega_m/i - omega_w", "T_hs <= 0", "T_hs >= 0", "theta_b > +alpha",
                  "no edge joins negative_contact and positive_contact"):
        assert words in pair.tie_break
    assert all("traverse" not in p.modes for p in pairs)


def test_a_perturbed_contact_model_is_no_longer_paired():
    models = dict(_models("paper"))
    q3 = models[Mode.POSITIVE_CONTACT]
    A = q3.A.copy()
    A[5, 5] *= 1.0 + 1e-6
    models[Mode.POSITIVE_CONTACT] = dataclasses.replace(q3, A=A)
    assert indistinguishable_mode_pairs(models) == ()
    assert len(indistinguishable_mode_pairs(models, tol=1e-5)) == 1


def test_pairs_refuse_mixed_coordinates():
    models = {Mode.NEGATIVE_CONTACT: _models("paper")[Mode.NEGATIVE_CONTACT],
              Mode.POSITIVE_CONTACT: _models("observer")[Mode.POSITIVE_CONTACT]}
    with pytest.raises(StructureInputError, match="mixed coordinate sets"):
        indistinguishable_mode_pairs(models)


# ---------------------------------------------------------------------------------------------------- scaling


def test_nominal_magnitudes_follow_the_parameters():
    p = _params()
    S = nominal_scaling(p)
    i, eta, n = p.driveline.gear_ratio, p.driveline.efficiency, p.driveline.half_shaft_count
    T_hs = eta * i * p.motor.max_torque_N_m / n
    expected = {
        "T_m_N_m": 144.0,
        "omega_m_rad_s": 45000.0 / 144.0,
        "omega_w_rad_s": 45000.0 / 144.0 / i,
        "T_hs_N_m": T_hs,
        "T_load_N_m": T_hs,
        "theta_d_rad": p.driveline.backlash_half_gap_rad + T_hs / p.driveline.half_shaft_stiffness_N_m_per_rad,
        "theta_b_rad": p.driveline.backlash_half_gap_rad + T_hs / p.driveline.half_shaft_stiffness_N_m_per_rad,
    }
    for name, value in expected.items():
        assert_allclose(S.nominal(name), value, rtol=1e-14)
    assert_allclose(S.nominal("T_hs_N_m"), 544.73472, rtol=1e-12)
    assert all(m.value > 0.0 and m.justification for m in S.magnitudes)
    assert_allclose(nominal_scaling(p, nominal_motor_speed_rad_s=400.0).nominal("omega_w_rad_s"), 400.0 / i)
    with pytest.raises(StructureInputError, match="no nominal magnitude for signal 'speed'"):
        S.nominal("speed")


@pytest.mark.parametrize("coords", COORDINATES)
def test_scaling_matrices_and_scaled_model(coords):
    S = nominal_scaling(_params())
    S_x, S_y = S.matrices(coords)
    S_u, S_d = S.input_matrices(coords)
    for D in (S_x, S_y, S_u, S_d):
        assert_allclose(D, np.diag(np.diag(D)), rtol=0, atol=0)
        assert np.all(np.diag(D) > 0.0)
    for model in _models(coords).values():
        names = S.signal_names(coords)
        assert names.state_names == model.state_names and names.output_names == model.output_names
        assert names.input_names == model.input_names and names.disturbance_names == model.disturbance_names
        At, Bt, Ct, Ft = S.scale_model(coords, model.A, model.B, model.C, model.F)
        inv = np.linalg.inv
        assert_allclose(At, inv(S_x) @ model.A @ S_x, rtol=1e-14, atol=1e-14)
        assert_allclose(Bt, inv(S_x) @ model.B @ S_u, rtol=1e-14, atol=1e-14)
        assert_allclose(Ct, inv(S_y) @ model.C @ S_x, rtol=1e-14, atol=1e-14)
        assert_allclose(Ft, inv(S_x) @ model.F @ S_d, rtol=1e-14, atol=1e-14)
        # x = S_x x~: the scaled model maps scaled signals to scaled rates
        rng = np.random.default_rng(np.random.SeedSequence(3))
        xt, ut = rng.standard_normal(model.n_x), rng.standard_normal(model.n_u)
        assert_allclose(S_x @ (At @ xt + Bt @ ut), model.A @ (S_x @ xt) + model.B @ (S_u @ ut), rtol=1e-12,
                        atol=1e-9)
        _assert_same_multiset(np.linalg.eigvals(At), np.linalg.eigvals(model.A), atol=1e-8)
    assert "x = S_x x~" in SCALING_CONVENTION


# ---------------------------------------------------------------------------------------------------- analysis


def test_analysis_to_dict_is_plain_yaml():
    a = _analysis()
    d = a.to_dict()
    text = yaml.safe_dump(d)
    assert yaml.safe_load(text) == d
    trav = d["coordinates"]["paper"]["traverse"]
    assert trav["pbh"]["observability_rank"] == 3 and trav["kalman"]["n_unobservable"] == 3
    zero = trav["pbh"]["unobservable"][0]
    assert zero["eigenvalue"] == {"re": 0.0, "im": 0.0}
    assert set(zero["states"]) == {"theta_d_rad", "theta_b_rad", "T_hs_N_m"}
    complex_eig = [e["eigenvalue"] for e in d["coordinates"]["observer"]["positive_contact"]["pbh"]["eigenvalues"]
                   if e["eigenvalue"]["im"] != 0.0]
    assert len(complex_eig) == 2 and all(set(e) == {"re", "im"} for e in complex_eig)
    assert [p["modes"] for p in d["indistinguishable_pairs"]["observer"]] == [["negative_contact", "positive_contact"]]
    assert d["scaling"]["nominal"]["T_m_N_m"]["value"] == 144.0
    assert d["tolerances"]["rank_tol"] == 1e-9 and d["scaled"] is True


def test_analysis_summary_rows():
    rows = {(r["coordinates"], r["mode"]): r for r in _analysis().summary_rows()}
    assert len(rows) == len(COORDINATES) * len(MODES)
    assert rows[("paper", "negative_contact")]["rank"] == "4/6"
    assert rows[("paper", "traverse")]["rank"] == "3/6"
    assert rows[("observer", "positive_contact")]["rank"] == "5/5"
    assert rows[("observer", "traverse")]["rank"] == "4/5"
    assert rows[("observer", "traverse")]["unobservable"] == "0: T_hs_N_m 1"
    assert rows[("paper", "positive_contact")]["unobservable"] == "0 (x2): theta_d_rad 1, theta_b_rad 1"
    assert rows[("paper", "traverse")]["unobservable"] == (
        "0 (x2): theta_d_rad 0.5, theta_b_rad 0.5, T_hs_N_m 1; -266.7: theta_b_rad 1"
    )
    assert [rows[("observer", m.label)]["detectable"] for m in MODES] == ["yes", "no", "yes"]
    assert all(r["observable"] == "no" for (c, _), r in rows.items() if c == "paper")


def test_unobservable_eigenvalue_clustered_with_an_observable_one():
    """0 (unobservable) and -7e-4 (observable) fall in one cluster at eig_group_tol x ||[A; C]|| = 8.65e-4; at the
    cluster's mean [lam I - A; C] has full rank (its least singular value is 3.5e-4, above the rank tolerance), so
    the test runs at the Kalman decomposition's unobservable eigenvalue itself (the SUV's traverse, T_hs at 0)."""
    A = np.diag([0.0, -7e-4, -865.0])
    C = np.array([[0.0, 1.0, 1.0]])
    r = pbh_observability(A, C, ("a", "b", "c"))
    assert not r.observable and not r.detectable  # the unobservable eigenvalue is 0, not the cluster's -3.5e-4
    cluster = next(e for e in r.eigenvalues if e.algebraic_multiplicity == 2)
    assert cluster.eigenvalue == 0.0 and not cluster.stable
    assert cluster.pbh_nullity == 1 == cluster.unobservable_multiplicity
    assert [s.name for s in cluster.states] == ["a"]
    assert cluster.states[0].weight == pytest.approx(1.0, abs=1e-12)


def test_the_structural_analysis_imports_no_casadi():
    """pbh_observability on arrays needs no CasADi: the names come from the light coordinates module."""
    import subprocess
    import sys

    code = ("import sys, hybridcert.synthesis.structure\n"
            "print(sorted(m for m in ('casadi', 'control', 'cvxpy') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=60)
    assert out.stdout.strip() == "[]"
