"""Per-mode affine models against Eq. (10) written out in closed form, and their StateSpace forms."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.linalg import expm

from hybridcert.models.automaton import Mode
from hybridcert.models.mode_models import mode_models
from hybridcert.models.parameters import load_params

RTOL = 1e-12


def _letters(p):
    d = p.driveline
    return dict(
        tau=p.motor.time_constant_s, Jm=p.motor.inertia_kg_m2, bm=p.motor.viscous_friction_N_m_s_per_rad,
        i=d.gear_ratio, eta=d.efficiency, n=d.half_shaft_count, k=d.half_shaft_stiffness_N_m_per_rad,
        c=d.half_shaft_damping_N_m_s_per_rad, Jw=p.wheel.inertia_kg_m2, bw=p.wheel.viscous_friction_N_m_s_per_rad,
    )


def closed_form_paper(p):
    """Eq. (10) per driven wheel (docs/design.md §2): A1 = A3, A2, B, F in x = [T_m, w_m, w_w, th_d, th_b, T_hs]."""
    s = _letters(p)
    tau, Jm, bm, i, eta, n, k, c, Jw, bw = (s[key] for key in ("tau", "Jm", "bm", "i", "eta", "n", "k", "c", "Jw",
                                                               "bw"))
    A_contact = np.array([
        [-1 / tau, 0, 0, 0, 0, 0],
        [1 / Jm, -bm / Jm, 0, 0, 0, -n / (eta * i * Jm)],
        [0, 0, -bw / Jw, 0, 0, 1 / Jw],
        [0, 1 / i, -1, 0, 0, 0],
        [0, 0, 0, 0, 0, 0],
        [c / (i * Jm), k / i - c * bm / (i * Jm), c * bw / Jw - k, 0, 0, -(n * c / (eta * i**2 * Jm) + c / Jw)],
    ])
    gap = k / c if c > 0 else 0.0  # c = 0: the classic dead zone, theta_b follows theta_d
    A_traverse = np.array([
        [-1 / tau, 0, 0, 0, 0, 0],
        [1 / Jm, -bm / Jm, 0, 0, 0, 0],
        [0, 0, -bw / Jw, 0, 0, 0],
        [0, 1 / i, -1, 0, 0, 0],
        [0, 1 / i, -1, gap, -gap, 0],
        [0, 0, 0, 0, 0, 0],
    ])
    B_contact = np.array([[1 / tau, 0], [0, 0], [0, -1 / Jw], [0, 0], [0, 0], [0, c / Jw]])
    B_traverse = np.array([[1 / tau, 0], [0, 0], [0, -1 / Jw], [0, 0], [0, 0], [0, 0]])
    F_contact = B_contact[:, [1]]
    F_traverse = B_traverse[:, [1]]
    return (A_contact, B_contact, F_contact), (A_traverse, B_traverse, F_traverse)


PARAM_CASES = {
    "default": {},
    "one_shaft_zero_damping": {"driveline": {"half_shaft_count": 1, "half_shaft_damping_N_m_s_per_rad": 0.0}},
    "other_ratio": {"driveline": {"gear_ratio": 9.7, "efficiency": 0.9}, "motor": {"inertia_kg_m2": 0.08},
                    "wheel": {"inertia_kg_m2": 1.6}},
}


@pytest.mark.parametrize("case", PARAM_CASES)
def test_paper_coordinates_match_eq10_closed_form(case):
    p = load_params().with_overrides(PARAM_CASES[case])
    (Ac, Bc, Fc), (At, Bt, Ft) = closed_form_paper(p)
    models = mode_models(p, "paper")
    for mode in (Mode.NEGATIVE_CONTACT, Mode.POSITIVE_CONTACT):
        assert_allclose(models[mode].A, Ac, rtol=RTOL, atol=0)
        assert_allclose(models[mode].B, Bc, rtol=RTOL, atol=0)
        assert_allclose(models[mode].F, Fc, rtol=RTOL, atol=0)
    assert_allclose(models[Mode.TRAVERSE].A, At, rtol=RTOL, atol=0)
    assert_allclose(models[Mode.TRAVERSE].B, Bt, rtol=RTOL, atol=0)
    assert_allclose(models[Mode.TRAVERSE].F, Ft, rtol=RTOL, atol=0)
    C = np.hstack([np.eye(3), np.zeros((3, 3))])
    for m in models.values():
        assert_allclose(m.C, C, rtol=0, atol=0)


def test_paper_printed_form_with_lumped_wheel():
    """With eta = 1 and the paper's lumped J_v = n J_w, b_v = n b_w, A1 is the matrix printed in Eq. (10)."""
    p = load_params().with_overrides({"driveline": {"efficiency": 1.0}})
    s = _letters(p)
    Jv, bv, i, Jm, bm, c, k, tau = s["n"] * s["Jw"], s["n"] * s["bw"], s["i"], s["Jm"], s["bm"], s["c"], s["k"], \
        s["tau"]
    printed = np.array([
        [-1 / tau, 0, 0, 0, 0, 0],
        [1 / Jm, -bm / Jm, 0, 0, 0, -2 / (i * Jm)],
        [0, 0, -bv / Jv, 0, 0, 2 / Jv],
        [0, 1 / i, -1, 0, 0, 0],
        [0, 0, 0, 0, 0, 0],
        [c / (i * Jm), (Jm * k - bm * c) / (i * Jm), (bv * c - Jv * k) / Jv, 0, 0, -(2 * c / (i**2 * Jm) + 2 * c / Jv)],
    ])
    assert_allclose(mode_models(p, "paper")[Mode.POSITIVE_CONTACT].A, printed, rtol=RTOL, atol=0)


def test_observer_coordinates_closed_form():
    p = load_params()
    (Ac, Bc, _), (At, Bt, _) = closed_form_paper(p)
    keep = [0, 1, 2, 5]  # T_m, w_m, w_w, T_hs of the paper's coordinates
    models = mode_models(p, "observer")
    for mode, A6, B6 in ((Mode.POSITIVE_CONTACT, Ac, Bc), (Mode.TRAVERSE, At, Bt)):
        A = np.zeros((5, 5))
        A[:4, :4] = A6[np.ix_(keep, keep)]
        A[:4, 4] = B6[keep, 1]  # T_load enters exactly like the brake torque
        assert_allclose(models[mode].A, A, rtol=RTOL, atol=0)
        assert_allclose(models[mode].B[:4], B6[keep], rtol=RTOL, atol=0)
        assert_allclose(models[mode].F.ravel(), [0, 0, 0, 0, 1], rtol=0, atol=0)


def test_contact_eigenvalues_are_the_torsional_mode():
    """Contact A has the torsional pair of the two-inertia system: det(s^2 + 2 zeta w s + w^2) closed form."""
    p = load_params()
    s = _letters(p)
    A = mode_models(p, "paper")[Mode.POSITIVE_CONTACT].A
    eig = np.linalg.eigvals(A)
    pair = eig[np.abs(eig.imag) > 1.0]
    # sub-block [w_m, w_w, T_hs] with b = 0 would give w^2 = k (n / (eta i^2 J_m) + 1 / J_w)
    char = np.poly(A[np.ix_([1, 2, 5], [1, 2, 5])])
    roots = np.roots(char)
    assert_allclose(np.sort_complex(pair), np.sort_complex(roots[np.abs(roots.imag) > 1.0]), rtol=1e-10)
    w2_undamped = s["k"] * (s["n"] / (s["eta"] * s["i"] ** 2 * s["Jm"]) + 1 / s["Jw"])
    assert_allclose(abs(pair[0]) ** 2, w2_undamped, rtol=0.02)  # small b_m, b_w shift it by < 2 %
    assert np.sum(np.abs(eig) < 1e-12) == 2  # theta_d and theta_b are unobservable integrators (docs/design.md §4.1)


@pytest.mark.parametrize("coordinates", ["paper", "observer"])
def test_zoh_sampling_is_the_matrix_exponential(coordinates):
    p = load_params()
    Ts = p.sensors.sample_time_s
    for m in mode_models(p, coordinates).values():
        sysd = m.sampled(Ts)
        n, BF = m.n_x, np.hstack([m.B, m.F])
        M = np.zeros((n + BF.shape[1], n + BF.shape[1]))
        M[:n, :n], M[:n, n:] = m.A, BF
        E = expm(M * Ts)
        assert sysd.dt == Ts
        assert_allclose(sysd.A, E[:n, :n], rtol=1e-10, atol=1e-13)
        assert_allclose(sysd.B, E[:n, n:], rtol=1e-10, atol=1e-13)
        assert_allclose(sysd.C, m.C, rtol=0, atol=0)
        assert list(m.state_space().state_labels) == list(m.state_names)
