"""Monte Carlo: seeded perturbations, executors (process pool, Dask LocalCluster), summary statistics."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from hybridcert.certificates.verification.montecarlo import PERTURBED, draw_runs, monte_carlo, summarise
from hybridcert.models.parameters import load_params
from tests.support import default_gain_dict

SHORT = {"duration_s": 1.5}  # tip-in: negative contact -> traverse (~1.06 s) -> positive contact


def _doc() -> dict:
    return default_gain_dict()


def test_draws_are_seeded_bounded_and_independent():
    base = load_params()
    a, b = draw_runs(base, 20, 0.1, seed=7), draw_runs(base, 20, 0.1, seed=7)
    assert [r.overrides for r in a] == [r.overrides for r in b]
    assert [r.noise_seed for r in a] == [r.noise_seed for r in b]
    assert draw_runs(base, 20, 0.1, seed=8)[0].overrides != a[0].overrides
    nominal = base.to_dict()
    ratios = np.array([[r.overrides[g][k] / nominal[g][k] for g, k in PERTURBED] for r in a])
    assert np.all(np.abs(ratios - 1) <= 0.1 + 1e-12)
    assert ratios.std() > 0.03  # spread over the interval, not stuck at the nominal
    assert len({r.noise_seed for r in a}) == 20
    # run k does not depend on how many runs are drawn
    assert draw_runs(base, 5, 0.1, seed=7)[3].overrides == a[3].overrides


def test_thread_and_process_executors_give_the_same_runs():
    base = load_params()
    with ThreadPoolExecutor(2) as pool:
        threads = monte_carlo(_doc(), base, "tip-in", 2, seed=3, scenario_settings=SHORT, executor=pool)
    procs = monte_carlo(_doc(), base, "tip-in", 2, seed=3, scenario_settings=SHORT)  # default: process pool
    for t, p in zip(threads.runs, procs.runs, strict=True):
        assert t["metrics"] == p["metrics"] and t["verdicts"] == p["verdicts"]
    assert threads.percentiles["T_hs_rms_error_N_m"]["n"] == 2
    assert set(threads.verdict_counts) >= {"dwell_time/discrete", "detection_delay/discrete/traverse"}


def test_dask_local_cluster_executor():
    import distributed  # a dev dependency: this test must run, not skip

    from hybridcert.certificates.verification.montecarlo import default_executor

    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None) as lc:
        executor = default_executor(scheduler=lc.scheduler_address)
        result = monte_carlo(_doc(), load_params(), "tip-in", 2, seed=3, scenario_settings=SHORT, executor=executor)
        executor.shutdown()
    assert len(result.runs) == 2 and not result.failed_runs
    assert result.runs[0]["noise_seed"] == draw_runs(load_params(), 2, 0.1, 3)[0].noise_seed


def test_summary_percentiles_are_numpy_percentiles():
    runs = [{"index": k, "noise_seed": k, "overrides": {}, "passed": True, "verdicts": {"a": "holds"},
             "metrics": {"T_hs_max_error_fraction_of_peak": v, "T_hs_rms_error_N_m": v, "theta_b_max_error_rad": v,
                         "convergence_time_s": None if k == 0 else v},
             "detection_delays_s": [v, None], "mode_sequence_true": ["a"], "mode_sequence_estimated": ["a"],
             "mode_sequence_exact": True, "wrong_side_samples": 0}
            for k, v in enumerate([0.1, 0.3, 0.2, 0.5])]
    s = summarise(runs, 0, 0.1, "x")
    assert s.percentiles["T_hs_rms_error_N_m"]["p95"] == pytest.approx(np.percentile([0.1, 0.3, 0.2, 0.5], 95))
    assert s.percentiles["convergence_time_s"]["n"] == 3  # the run that never converged is not a number
    assert s.percentiles["never_identified_transitions"]["count"] == 4
    assert s.worst["index"] == 3
    assert s.verdict_counts == {"a": {"holds": 4}}
