"""Decay-rate LMIs: closed forms, the numpy re-check, and (hypothesis) certificates never violated in simulation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, reject, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose
from scipy.linalg import expm

from hybridcert.certificates import bounds
from hybridcert.certificates.check import check_record
from hybridcert.synthesis.errors import SynthesisError
from hybridcert.synthesis.lmi import LmiOptions, ModeBlock, common_decay_design, max_decay_rate, min_contraction


def test_scalar_continuous_closed_form():
    """x' = a x, y = c x, |L| <= l: the best decay rate is l |c| - a."""
    a, c, ell = 1.0, 2.0, 3.0
    opts = LmiOptions(gain_norm_max=ell)
    d = max_decay_rate(np.array([[a]]), np.array([[c]]), opts)
    assert_allclose(d.best_feasible, ell * c - a, rtol=3 * opts.bisection_rel_tol)
    assert_allclose(d.rate_per_s, d.best_feasible * (1 - opts.backoff), rtol=1e-12)
    assert abs(d.gain[0, 0]) <= ell * (1 + 1e-6)
    assert bounds.continuous_decay_lmi_max_eig(d.gain.T * 0 + np.array([[a]]), np.array([[c]]), d.gain, d.P,
                                               d.rate_per_s) < 0


def test_scalar_discrete_closed_form():
    """x+ = a x, y = x, |L| <= l <= a: the best contraction is a - l."""
    a, ell = 0.9, 0.5
    opts = LmiOptions(gain_norm_max=ell)
    d = min_contraction(np.array([[a]]), np.array([[1.0]]), opts)
    assert_allclose(d.best_feasible, a - ell, rtol=5e-3)
    assert d.contraction >= d.best_feasible
    assert_allclose(abs(a - d.gain[0, 0]), bounds.certified_contraction_discrete(
        np.array([[a]]), np.array([[1.0]]), d.gain, d.P), rtol=1e-12)


def test_measured_double_integrator_decay_grows_with_cond_bound():
    """x'' = w, y = x: any rate needs cond(P) growing like rate^2 (the Jordan block), so beta(kappa) ~ sqrt(kappa):
    quadrupling the cond bound doubles the certified rate (to the bisection tolerance), and the certified rate never
    exceeds the spectral abscissa of the closed loop."""
    A = np.array([[0.0, 1.0], [0.0, 0.0]])
    C = np.array([[1.0, 0.0]])
    rates = []
    for kappa in (100.0, 400.0, 1600.0):
        d = max_decay_rate(A, C, LmiOptions(cond_max=kappa))
        rates.append(d.rate_per_s)
        alpha = np.max(np.linalg.eigvals(A - d.gain @ C).real)
        assert d.rate_per_s <= -alpha * (1 + 1e-9)
        assert bounds.condition_number(d.P) <= kappa * (1 + 1e-6)
    assert_allclose(rates[1] / rates[0], 2.0, rtol=0.05)
    assert_allclose(rates[2] / rates[1], 2.0, rtol=0.05)


def test_undetectable_pair_is_refused():
    A = np.array([[1.0, 0.0], [0.0, -1.0]])  # the unstable state is not seen
    C = np.array([[0.0, 1.0]])
    with pytest.raises(SynthesisError, match="detectable"):
        max_decay_rate(A, C, LmiOptions(cond_max=100))


def test_common_P_over_blocks_with_a_subspace():
    """Two blocks sharing P, one on a 1-D subspace: each block's compressed inequality is re-checked."""
    A1 = np.array([[-1.0, 2.0], [0.0, 0.5]])
    C1 = np.array([[0.0, 1.0]])
    W = np.array([[1.0], [0.0]])
    design = common_decay_design([ModeBlock(A1, C1), ModeBlock(np.array([[0.3]]), np.array([[1.0]]), W)],
                                 "continuous", LmiOptions(cond_max=50, gain_norm_max=20))
    P = design.P
    assert bounds.continuous_decay_lmi_max_eig(A1, C1, design.gains[0], P, design.rate_per_s) < 0
    Po = W.T @ P @ W
    assert bounds.continuous_decay_lmi_max_eig(np.array([[0.3]]), np.array([[1.0]]), design.gains[1], Po,
                                               design.rate_per_s) < 0


@st.composite
def detectable_pairs(draw):
    n = draw(st.integers(2, 4))
    p = draw(st.integers(1, 2))
    elems = st.floats(-3, 3, allow_nan=False, allow_infinity=False).map(lambda v: round(v, 3))
    A = np.array(draw(st.lists(elems, min_size=n * n, max_size=n * n))).reshape(n, n)
    C = np.array(draw(st.lists(elems, min_size=p * n, max_size=p * n))).reshape(p, n)
    O = np.vstack([C @ np.linalg.matrix_power(A, k) for k in range(n)])
    s = np.linalg.svd(O, compute_uv=False)
    from hypothesis import assume

    assume(np.linalg.norm(C) > 0.5 and s[-1] > 0.05 and s[-1] > 1e-2 * s[0])  # observable, comfortably
    return A, C


def _decay_record(A, C, d, time):
    data = {"A": A.tolist(), "C": C.tolist(), "gain": d.gain.tolist(), "P": d.P.tolist()}
    data.update({"rate_per_s": d.rate_per_s} if time == "continuous" else {"contraction": d.contraction})
    return {"id": "decay/test", "kind": "decay", "time": time, "mode": None, "tolerance": 1e-9, "data": data}


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(detectable_pairs(), st.integers(0, 2**31 - 1))
def test_accepted_continuous_certificate_is_never_violated(pair, seed):
    A, C = pair
    try:  # a gain bound keeps the rate finite when C has full column rank
        d = max_decay_rate(A, C, LmiOptions(cond_max=1000.0, gain_norm_max=100.0))
    except SynthesisError:
        reject()  # no certificate within the bounds: nothing to hold against simulation
    assert check_record(_decay_record(A, C, d, "continuous")).holds
    M = math.sqrt(bounds.condition_number(d.P))  # ||e(t)|| <= sqrt(cond P) e^(-beta t) ||e0||
    rng = np.random.default_rng(seed)
    Acl = A - d.gain @ C
    for _ in range(5):
        e0 = rng.normal(size=A.shape[0])
        for t in np.linspace(0.0, 4.0 / d.rate_per_s, 25):
            et = expm(Acl * t) @ e0
            assert np.linalg.norm(et) <= M * math.exp(-d.rate_per_s * t) * np.linalg.norm(e0) * (1 + 1e-9) + 1e-12


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(detectable_pairs(), st.integers(0, 2**31 - 1))
def test_accepted_discrete_certificate_is_never_violated(pair, seed):
    A, C = pair
    Ad = expm(A * 0.1)
    try:  # a one-step contraction in some P-norm may need cond(P) beyond the bound
        d = min_contraction(Ad, C, LmiOptions(cond_max=1000.0))
    except SynthesisError:
        reject()
    assert check_record(_decay_record(Ad, C, d, "discrete")).holds
    M = math.sqrt(bounds.condition_number(d.P))
    rng = np.random.default_rng(seed)
    Acl = Ad - d.gain @ C
    for _ in range(5):
        e = e0 = rng.normal(size=A.shape[0])
        for k in range(40):
            assert np.linalg.norm(e) <= M * d.contraction**k * np.linalg.norm(e0) * (1 + 1e-9) + 1e-12
            e = Acl @ e


def test_tampered_gain_fails_the_recheck():
    A = np.array([[0.0, 1.0], [-2.0, 0.5]])
    C = np.array([[1.0, 0.0]])
    d = max_decay_rate(A, C, LmiOptions(cond_max=100.0))
    rec = _decay_record(A, C, d, "continuous")
    rec["data"]["gain"] = (0.0 * d.gain).tolist()
    assert not check_record(rec).holds
    rec["data"]["gain"] = (0.9 * d.gain).tolist()  # a small edit also breaks the claimed rate
    assert not check_record(rec).holds
