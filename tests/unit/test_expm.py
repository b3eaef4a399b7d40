"""bounds.expm (numpy's scaling and squaring) against scipy.linalg.expm and closed forms, and bounds.spectral_norms
against spectral_norm one matrix at a time."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm as scipy_expm

from hybridcert.certificates import bounds


@pytest.mark.parametrize("log_scale", [-6.0, -3.0, -1.0, 0.0, 0.7, 1.5])
def test_expm_is_scipys(log_scale):
    """Two backward-stable algorithms: they agree to the conditioning of exp, which grows with the norm."""
    rng = np.random.default_rng(int(10 * log_scale) + 100)
    for _ in range(50):
        n = int(rng.integers(1, 8))
        A = rng.normal(size=(n, n)) * 10.0**log_scale / n
        ours, theirs = bounds.expm(A), scipy_expm(A)
        size = 1.0 + float(np.linalg.norm(A, 1))
        assert np.max(np.abs(ours - theirs)) <= 1e-14 * size**3 * max(1.0, float(np.max(np.abs(theirs))))


def test_expm_closed_forms():
    assert np.array_equal(bounds.expm(np.zeros((3, 3))), np.eye(3))
    d = np.array([1.0, -2.0, 0.5, -30.0])
    assert np.allclose(bounds.expm(np.diag(d)), np.diag(np.exp(d)), rtol=1e-12, atol=0)
    N = np.diag([1.0, 2.0, 3.0], k=1)  # nilpotent: I + N + N^2 / 2 + N^3 / 6
    want = np.eye(4) + N + N @ N / 2 + N @ N @ N / 6
    assert np.allclose(bounds.expm(N), want, rtol=1e-14, atol=1e-14)
    w = 40.0  # a rotation, far past theta_13: the squaring branch
    assert np.allclose(bounds.expm(np.array([[0.0, -w], [w, 0.0]])),
                       [[np.cos(w), -np.sin(w)], [np.sin(w), np.cos(w)]], rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="non-finite"):
        bounds.expm(np.array([[np.inf]]))


def test_the_models_zoh():
    """The augmented ZOH matrices of the default models (norm ~1e-2): scipy's to the last few bits."""
    rng = np.random.default_rng(3)
    for _ in range(20):
        M = np.zeros((7, 7))
        M[:5, :5] = rng.normal(size=(5, 5)) * 5.0
        M[:5, 5:] = rng.normal(size=(5, 2))
        X = M * 1e-3
        assert np.max(np.abs(bounds.expm(X) - scipy_expm(X))) <= 4e-16 * np.max(np.abs(scipy_expm(X)))


def test_spectral_norms_are_spectral_norm():
    rng = np.random.default_rng(0)
    stack = rng.normal(size=(40, 5, 3))
    assert [bounds.spectral_norm(M) for M in stack] == bounds.spectral_norms(stack).tolist()
    assert bounds.spectral_norms(np.zeros((0, 5, 3))).shape == (0,)
    assert bounds.spectral_norms(np.zeros((4, 5, 0))).tolist() == [0.0] * 4
