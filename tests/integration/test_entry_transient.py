"""scripts/entry_transient.py: the covariance of the contact estimator after an entry, and the certificate's rho."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg as sl

import hybridcert.synthesis.design as dz
from hybridcert.models.automaton import Mode
from hybridcert.models.parameters import load_params
from hybridcert.synthesis.spec import load_spec

_PATH = Path(__file__).resolve().parents[2] / "scripts" / "entry_transient.py"


@pytest.fixture(scope="module")
def et():
    spec = importlib.util.spec_from_file_location("entry_transient", _PATH)
    module = importlib.util.module_from_spec(spec)
    sys.modules["entry_transient"] = module
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def contact():
    params, spec = load_params(), load_spec()
    modes, scaling, _ = dz.scaled_modes(params, spec)
    m = modes[Mode.POSITIVE_CONTACT]
    A, _, _, C = m.restricted("discrete")
    R = dz.measurement_noise_covariance(params, scaling)
    return params, spec, scaling, m, A, C, R


def test_the_schedule_is_the_synthesis_one_and_its_rho_the_gain_files(et, contact):
    params, spec, scaling, m, A, C, R = contact
    Q = et.process_noise(spec, scaling, m.W)
    p0 = (np.array([getattr(spec.kalman.entry_std, n) for n in scaling.state_names]) / np.diag(scaling.S_x)) ** 2
    P0 = m.W.T @ np.diag(p0) @ m.W
    _, schedule = dz.kalman_gains(params, spec, m, scaling, "discrete")
    mine = et.riccati_schedule(A, C, Q, R, P0, len(schedule))
    np.testing.assert_allclose(np.array(mine), np.array(schedule), rtol=1e-10, atol=1e-12)
    # the patched design with the spec's own schedule reproduces the design's rho (the gain file's 0.108)
    rho = et.certified_rho(params, spec, mine)
    own = dz.design_estimation(params, spec, *dz.scaled_modes(params, spec)[:2], "discrete").rho
    assert rho == pytest.approx(own, rel=1e-6)
    assert 0.05 < own < 0.2
    # the spectral radius of the schedule's product bounds rho from below (mu >= 1, window growth >= 1)
    radius = et.schedule_spectral_radius(A, C, mine)
    assert 0.0 < radius <= own
    assert radius == pytest.approx(max(abs(np.linalg.eigvals(np.linalg.multi_dot(
        [A - G @ C for G in reversed(mine)])))), rel=1e-12)


def test_the_riccati_filter_is_never_noisier_than_the_schedule_then_steady_gain(et, contact):
    """The Kalman filter from P0 is the least-variance linear filter: its error std bounds every other's from
    below at every age, and the two agree while the schedule lasts."""
    _params, spec, scaling, m, A, C, R = contact
    Q = et.process_noise(spec, scaling, m.W)
    P_ss = sl.solve_discrete_are(A.T, C.T, Q, R)
    steady = A @ P_ss @ C.T @ np.linalg.inv(C @ P_ss @ C.T + R)
    P0 = np.diag(np.full(A.shape[0], 4.0))
    i = scaling.state_names.index("T_hs_N_m")
    n = 40
    optimal = et.error_std(A, C, Q, R, P0, et.riccati_schedule(A, C, Q, R, P0, n), steady, i, 5.0, n)
    scheduled = et.error_std(A, C, Q, R, P0, et.riccati_schedule(A, C, Q, R, P0, 10), steady, i, 5.0, n)
    np.testing.assert_allclose(optimal[:10], scheduled[:10], rtol=1e-12)
    assert np.all(optimal <= scheduled * (1 + 1e-9))
    assert scheduled[15] > 1.05 * optimal[15]  # the early switch to the steady gain costs something
    # both tend to the steady-state error std
    assert optimal[-1] == pytest.approx(np.sqrt(P_ss[i, i]) * 5.0, rel=0.1)
