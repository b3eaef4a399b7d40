"""The runtime observer: numpy only, the certified discrete update, the automaton on simulated tip-outs."""

from __future__ import annotations

import functools
import subprocess
import sys

import numpy as np
from numpy.testing import assert_allclose

from hybridcert.models.parameters import load_params
from hybridcert.models.scenarios import get_scenario
from hybridcert.models.sensors import measure, sample_indices
from hybridcert.models.simulate import simulate
from hybridcert.observer.runtime import HybridStateObserver, ObserverOptions
from tests.support import cached_plant, default_gain_document


def _gains():
    return default_gain_document()


@functools.cache
def _simulated(scenario: str):
    return simulate(cached_plant("default"), get_scenario(scenario))


@functools.cache
def _observed(scenario: str, noise: bool, seed: int = 1, options: ObserverOptions | None = None):
    r = _simulated(scenario)
    m = measure(r, load_params().sensors, seed=seed, noise=noise)
    return r, m, HybridStateObserver(_gains(), options).run(m.columns)


def _tip_out_run(noise: bool):
    return _observed("tip-out", noise)


def _identification(r, m, out):
    """Estimated mode sequence, and estimated minus true switch times (s) when the sequences agree."""
    mode = out["mode_hat"]
    changes = [k for k in range(1, mode.size) if mode[k] != mode[k - 1]]
    sequence = [str(mode[0])] + [str(mode[k]) for k in changes]
    true_times = [s.time_s for s in r.switches]
    if len(changes) != len(true_times):
        return sequence, None
    return sequence, np.array([m.t_s[k] for k in changes]) - np.array(true_times)


def _theta_b_error_in_gap(r, m, out):
    idx = sample_indices(r, load_params().sensors.sample_time_s)
    gap = np.array([s == "traverse" for s in out["mode_hat"]])
    return float(np.max(np.abs(out["theta_b_hat_rad"][gap] - r.state("theta_b")[idx][gap])))


def test_runtime_imports_neither_casadi_nor_cvxpy():
    code = ("import sys, hybridcert.observer.runtime, hybridcert.observer.gainfile, hybridcert.observer.packed; "
            "print('casadi' in sys.modules, 'cvxpy' in sys.modules)")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert res.stdout.strip() == "False False"


def test_generator_update_is_the_certified_recursion():
    """Driven by its own linear model, a generator's error follows e+ = (A - L C) e exactly."""
    g = _gains().modes["positive_contact"].detection_discrete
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
    # leaving contact: 5.5 ms (the filtered guard), entering: 1.7 ms (theta_b^ back-dated to the zero crossing, the
    # impact confirmed by the residuals); both within Delta = 10 ms
    assert_allclose(np.array(est_times) - np.array(true_times), [0.0055, 0.0017], atol=1.5e-3)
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
    for scenario, noise, n in (("tip-out", True, 3500), ("sine", True, 4400), ("sine", False, 4400)):
        _, m, out = _observed(scenario, noise)
        obs = HybridStateObserver(_gains())
        cols = m.columns
        T_hs, theta_b, modes = [], [], []
        for k in range(n):  # through the transitions
            est = obs.step(cols["T_m_ref_N_m"][k], cols["T_m_N_m"][k], cols["omega_m_rad_s"][k],
                           cols["omega_w_rad_s"][k], cols["p_FW_Pa"][k])
            T_hs.append(est.T_hs_N_m)
            theta_b.append(est.theta_b_rad)
            modes.append(est.mode)
        assert modes == list(out["mode_hat"][:n])
        # the batch runs the generator bank as one recursion: equal to rounding, not bit for bit
        assert_allclose(T_hs, out["T_hs_hat_N_m"][:n], rtol=1e-9, atol=1e-9)
        assert_allclose(theta_b, out["theta_b_hat_rad"][:n], rtol=1e-9, atol=1e-12)


def test_hold_last_valid_forward_fills_each_column():
    from hybridcert.observer.runtime import hold_last_valid

    data = np.array([[np.nan, 1.0], [2.0, np.nan], [np.nan, np.nan], [4.0, 5.0]])
    assert_allclose(hold_last_valid(data), [[0.0, 1.0], [2.0, 1.0], [2.0, 1.0], [4.0, 5.0]], rtol=0, atol=0)


TIP_OUT, SINE = ["positive_contact", "traverse", "negative_contact"], [
    "positive_contact", "traverse", "negative_contact", "traverse", "negative_contact"]


def test_noise_free_sine_finds_the_rebound_and_the_second_traverse():
    """The slow zero crossing of Fig. 6: the 48 ms negative contact and the second traverse are identified."""
    r, m, out = _observed("sine", False)
    sequence, delays = _identification(r, m, out)
    assert sequence == SINE
    # every identification within Delta = 10 ms (measured 6.3, 2.0, 6.7, 4.0 ms; the slow crossing took 4.3 ms
    # while T_hs^ carried the -0.29 N m bias the tyre model's drag term now removes: it reached the guard early)
    assert_allclose(delays, [0.0063, 0.0020, 0.0067, 0.0040], atol=1.5e-3)
    assert np.all((delays >= 0.0) & (delays <= 0.010))
    assert _theta_b_error_in_gap(r, m, out) < 0.5e-3  # 0.26 mrad


def test_noisy_sine_and_tip_out_sequences_and_delays():
    """With sensor noise (seeds 0-4) every mode sequence is right; entering contact within 10 ms."""
    for seed in range(5):
        r, m, out = _observed("tip-out", True, seed)
        sequence, delays = _identification(r, m, out)
        assert sequence == TIP_OUT, seed
        assert np.all((delays >= 0.0) & (delays <= 0.010)), (seed, delays)  # measured 1.7-5.5 ms
        assert _theta_b_error_in_gap(r, m, out) < 2.0e-3  # measured 0.67-1.0 mrad
        r, m, out = _observed("sine", True, seed)
        sequence, delays = _identification(r, m, out)
        assert sequence == SINE, seed
        assert -0.003 <= delays[0] <= 0.055, (seed, delays)  # the slow crossing: measured 3.3 .. 49.3 ms
        assert np.all((delays[1:] >= -0.001) & (delays[1:] <= 0.010)), (seed, delays)  # measured 0 .. 6.7 ms


def test_back_dating_theta_b_keeps_the_gap_position_right():
    """Entering the traverse late, theta_b^ starts where the lash has got to (the integral since T_hs^ crossed
    zero, less the shaft's relaxation), not at the flank: without it the noisy tip-out's gap error is ~3x larger."""
    options = ObserverOptions(retro_date_theta_b=False, guard_theta_margin_rad=0.0)
    r, m, out = _observed("tip-out", True, 0)
    with_it = _theta_b_error_in_gap(r, m, out)
    r, m, out = _observed("tip-out", True, 0, options)
    sequence, _ = _identification(r, m, out)
    assert sequence == TIP_OUT
    without = _theta_b_error_in_gap(r, m, out)
    assert with_it < 1.2e-3 and without > 2.0 * with_it, (with_it, without)  # measured 0.89 and 2.43 mrad


def test_guard_margin_follows_the_measured_noise():
    """Noise-free the margin is the minimum; with noise it settles near 3 sigma of the filtered T_hs^ (1.24 N m with
    the Kalman estimator's T_hs^, whose noise is ~0.7 N m rms before the guard's moving mean)."""
    p = load_params()
    r = _simulated("tip-out")
    for noise, lo, hi in ((False, 0.05, 0.05 + 1e-9), (True, 0.8, 2.0)):
        m = measure(r, p.sensors, seed=1, noise=noise)
        obs = HybridStateObserver(_gains())
        cols = m.columns
        for k in range(2500):  # in positive contact, before the tip-out
            obs.step(cols["T_m_ref_N_m"][k], cols["T_m_N_m"][k], cols["omega_m_rad_s"][k],
                     cols["omega_w_rad_s"][k], cols["p_FW_Pa"][k])
        guard = obs.packed.guard
        margin = min(guard.max_margin_N_m, max(guard.min_margin_N_m, guard.noise_factor * obs._gabs))
        assert lo <= margin <= hi, (noise, margin)


def test_linear_recursion_in_blocks_equals_the_sample_loop():
    """The generator bank's block recursion (run()) against the plain loop, for lengths around the block size."""
    from hybridcert.observer.runtime import linear_recursion

    rng = np.random.default_rng(np.random.SeedSequence(11))
    Phi = rng.normal(size=(9, 9))
    Phi *= 0.7 / max(abs(np.linalg.eigvals(Phi)))
    for n in (1, 5, 31, 32, 33, 200):
        drive, z0 = rng.normal(size=(n, 9)), rng.normal(size=9)
        Z_loop, z = np.empty((n, 9)), z0.copy()
        for k in range(n):
            Z_loop[k] = z
            z = Phi @ z + drive[k]
        Z, z_end = linear_recursion(Phi, drive, z0)
        assert_allclose(Z, Z_loop, rtol=0, atol=1e-13)
        assert_allclose(z_end, z, rtol=0, atol=1e-13)
    Z, z_end = linear_recursion(Phi, np.empty((0, 9)), z0)
    assert Z.shape == (0, 9) and np.array_equal(z_end, z0)
