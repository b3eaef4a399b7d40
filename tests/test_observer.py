"""The runtime observer: numpy only, the certified discrete update, the automaton on simulated tip-outs."""

from __future__ import annotations

import functools
import subprocess
import sys

import numpy as np
from numpy.testing import assert_allclose

from models.parameters import load_params
from models.scenarios import get_scenario
from models.sensors import measure, sample_indices
from models.simulate import simulate
from observer.gains import gains_from_document
from observer.runtime import HybridStateObserver
from synthesis.gainfile import synthesize
from synthesis.spec import load_spec
from tests.conftest import cached_plant


@functools.cache
def _gains():
    return gains_from_document(synthesize(load_params(), load_spec()).document)


@functools.cache
def _tip_out_run(noise: bool):
    p = load_params()
    r = simulate(cached_plant("default"), get_scenario("tip-out"))
    m = measure(r, p.sensors, seed=1, noise=noise)
    return r, m, HybridStateObserver(_gains()).run(m.columns)


def test_runtime_imports_neither_casadi_nor_cvxpy():
    code = "import sys, observer.runtime, observer.gains; print('casadi' in sys.modules, 'cvxpy' in sys.modules)"
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert res.stdout.strip() == "False False"


def test_generator_update_is_the_certified_recursion():
    """Driven by its own linear model, a generator's error follows e+ = (A - L C) e exactly."""
    g = _gains().generators["positive_contact"]
    rng = np.random.default_rng(0)
    x = rng.normal(size=g.A.shape[0])
    z = np.zeros_like(x)
    for _ in range(30):
        u = rng.normal(size=2)
        y = g.C @ x
        e = x - z
        z = g.A @ z + g.B @ u + g.L @ (y - g.C @ z)
        x = g.A @ x + g.B @ u
        assert_allclose(x - z, (g.A - g.L @ g.C) @ e, rtol=1e-9, atol=1e-9)


def test_noise_free_tip_out_mode_sequence_and_torque():
    r, m, out = _tip_out_run(False)
    mode = out["mode_hat"]
    changes = [mode[0]] + [mode[k] for k in range(1, mode.size) if mode[k] != mode[k - 1]]
    assert changes == ["positive_contact", "traverse", "negative_contact"]
    true_times = [s.time_s for s in r.switches]
    est_times = [m.t_s[k] for k in range(1, mode.size) if mode[k] != mode[k - 1]]
    assert all(0.0 <= e - t <= 0.025 for e, t in zip(est_times, true_times, strict=True))
    idx = sample_indices(r, load_params().sensors.sample_time_s)
    T_true = r.signal("T_hs")[idx]
    peak = np.max(np.abs(T_true))
    settled = (m.t_s > 0.5) & (m.t_s < 3.0)  # in positive contact after the start-up transient
    assert np.max(np.abs(out["T_hs_hat_N_m"][settled] - T_true[settled])) < 0.01 * peak
    gap = np.array([s == "traverse" for s in mode])
    assert np.all(out["T_hs_hat_N_m"][gap] == 0.0)
    alpha = load_params().driveline.backlash_half_gap_rad
    assert np.all(np.abs(out["theta_b_hat_rad"]) <= alpha)
    assert np.all(out["theta_b_hat_rad"][m.t_s > 3.3] == -alpha)


def test_missing_samples_are_held_and_flagged():
    _, m, _ = _tip_out_run(True)
    cols = {k: v.copy() for k, v in m.columns.items()}
    cols["omega_w_rad_s"][1000:1005] = np.nan
    out = HybridStateObserver(_gains()).run(cols)
    assert out["held"][1000:1005].all() and out["held"].sum() == 5
    assert np.all(np.isfinite(out["T_hs_hat_N_m"]))


def test_batch_run_equals_streaming_steps():
    _, m, out = _tip_out_run(True)
    obs = HybridStateObserver(_gains())
    cols = m.columns
    n = 3500  # through the tip-out's transitions
    T_hs, modes = [], []
    for k in range(n):
        est = obs.step(cols["T_m_ref_N_m"][k], cols["T_m_N_m"][k], cols["omega_m_rad_s"][k],
                       cols["omega_w_rad_s"][k], cols["p_FW_Pa"][k])
        T_hs.append(est.T_hs_N_m)
        modes.append(est.mode)
    assert modes == list(out["mode_hat"][:n])
    # the batch runs the generator bank as one recursion: equal to rounding, not bit for bit
    assert_allclose(T_hs, out["T_hs_hat_N_m"][:n], rtol=1e-9, atol=1e-9)


def test_hold_last_valid_forward_fills_each_column():
    from observer.runtime import hold_last_valid

    data = np.array([[np.nan, 1.0], [2.0, np.nan], [np.nan, np.nan], [4.0, 5.0]])
    assert_allclose(hold_last_valid(data), [[0.0, 1.0], [2.0, 1.0], [2.0, 1.0], [4.0, 5.0]], rtol=0, atol=0)
