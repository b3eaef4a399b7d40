"""The sensor model: sampling on the grid, noise statistics, quantisation, seeding."""

from __future__ import annotations

import numpy as np
from numpy.testing import assert_allclose

from hybridcert.models.parameters import load_params
from hybridcert.models.sensors import MEASUREMENT_COLUMNS, measure


def test_noise_free_measurements_are_the_sampled_truth(tip_out):
    p = load_params()
    m = measure(tip_out, p.sensors, noise=False)
    assert tuple(m.columns) == MEASUREMENT_COLUMNS
    assert_allclose(np.diff(m.t_s), p.sensors.sample_time_s, rtol=1e-9)
    rows = np.flatnonzero(np.isin(tip_out.t_s, m.t_s) & tip_out.on_grid)
    assert_allclose(tip_out.t_s[rows], m.t_s, rtol=0, atol=0)
    assert_allclose(m.columns["omega_w_rad_s"], tip_out.state("omega_w")[rows], rtol=0, atol=0)
    assert m.t_s.size == round(tip_out.scenario.duration_s / p.sensors.sample_time_s) + 1


def test_noise_statistics_and_quanta(tip_out):
    p = load_params()
    clean = measure(tip_out, p.sensors, noise=False)
    noisy = measure(tip_out, p.sensors, seed=7)
    for column, std, q in (
        ("T_m_N_m", p.sensors.T_m_noise_std_N_m, p.sensors.T_m_quantum_N_m),
        ("omega_w_rad_s", p.sensors.omega_w_noise_std_rad_s, p.sensors.omega_w_quantum_rad_s),
        ("p_FW_Pa", p.sensors.p_FW_noise_std_Pa, p.sensors.p_FW_quantum_Pa),
    ):
        err = noisy.columns[column] - clean.columns[column]
        # 5001 samples: the sample std is within 5 % of the declared one (quantisation adds q^2/12)
        assert_allclose(np.std(err), np.sqrt(std**2 + q**2 / 12), rtol=0.05)
        assert abs(np.mean(err)) < 4 * std / np.sqrt(err.size)
        assert_allclose(noisy.columns[column] / q, np.round(noisy.columns[column] / q), atol=1e-6)


def test_seeded_and_reproducible(tip_out):
    s = load_params().sensors
    a, b, c = measure(tip_out, s, seed=3), measure(tip_out, s, seed=3), measure(tip_out, s, seed=4)
    assert np.array_equal(a.columns["omega_m_rad_s"], b.columns["omega_m_rad_s"])
    assert not np.array_equal(a.columns["omega_m_rad_s"], c.columns["omega_m_rad_s"])
    assert np.array_equal(a.columns["T_m_ref_N_m"], c.columns["T_m_ref_N_m"])  # the command is exact
