"""Mode identification: the false-alarm threshold of a residual (Chernoff bound) and the runtime's record of
which mechanism identified each switch."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
from scipy import stats

from hybridcert.certificates import identification as idn
from tests.support import cached_simulation, default_gain_document


def test_chernoff_threshold_bounds_the_chi_square_tail():
    """For a white residual (covariance s^2 I_3) ||delta||^2 / s^2 is chi-square with 3 degrees of freedom: the
    threshold's exact false-alarm probability is below the rate asked for, and not far below it."""
    s = 1.7
    for p in (1e-3, 1e-5, 2.8e-7):
        t = idn.false_alarm_threshold(s**2 * np.eye(3), p)
        exact = stats.chi2.sf((t / s) ** 2, df=3)
        assert exact <= p
        assert exact >= p / 50  # a Chernoff bound is loose by a modest factor only
    # a weighted chi-square: the bound holds against a Monte Carlo estimate at a moderate level
    rng = np.random.default_rng(0)
    cov = np.diag([4.0, 1.0, 0.25])
    t = idn.false_alarm_threshold(cov, 1e-3)
    samples = rng.multivariate_normal(np.zeros(3), cov, size=400_000)
    assert np.mean(np.linalg.norm(samples, axis=1) > t) <= 1e-3


def test_default_thresholds_are_far_below_the_certified_sigma():
    th = idn.generator_thresholds(default_gain_document())
    for key in ("contact", "traverse"):
        assert th[key]["threshold"] < th[key]["sigma"] / 3
        assert th[key]["residual_rms"] < th[key]["threshold"]
    assert math.isclose(th["contact"]["false_alarms_per_hour"], 1.0)


def test_chernoff_bound_on_the_grid_matches_the_bound_theta_by_theta():
    """The bound evaluated over the whole theta grid at once is the one evaluated one theta at a time."""
    lam = np.array([4.0, 1.0, 0.25])
    thetas = np.linspace(1e-6, (0.5 - 1e-6) / 4.0, 400)
    for t in (0.5, 3.0, 12.0):
        direct = min(-th * t * t - 0.5 * float(np.sum(np.log1p(-2.0 * th * lam))) for th in thetas)
        assert math.isclose(idn.chernoff_log_tail(lam, t), direct, rel_tol=1e-12)


def test_thresholds_follow_the_gain_the_noise_and_the_rate():
    doc = default_gain_document()
    first = idn.generator_thresholds(doc)
    mode = doc.modes["traverse"]
    det = mode.detection_discrete
    changed = replace(doc, modes={**doc.modes,
                                  "traverse": replace(mode, detection_discrete=replace(det, L=0.9 * det.L))})
    other = idn.generator_thresholds(changed)
    assert other["contact"] == first["contact"]
    assert other["traverse"]["residual_rms"] != first["traverse"]["residual_rms"]
    assert other["traverse"]["threshold"] != first["traverse"]["threshold"]
    sensors = dict(doc.parameters.sensors)
    sensors["omega_m_noise_std_rad_s"] *= 2.0
    noisier = idn.generator_thresholds(replace(doc, parameters=replace(doc.parameters, sensors=sensors)))
    assert all(noisier[k]["threshold"] > first[k]["threshold"] for k in ("contact", "traverse"))
    rarer = idn.generator_thresholds(doc, false_alarms_per_hour=0.1)
    assert all(rarer[k]["threshold"] > first[k]["threshold"] for k in ("contact", "traverse"))


def test_runtime_records_the_mechanism_of_each_switch():
    from hybridcert.models.parameters import load_params
    from hybridcert.models.sensors import measure
    from hybridcert.observer.runtime import HybridStateObserver

    res = cached_simulation("default", "tip-out")
    m = measure(res, load_params().sensors, seed=0, noise=True)
    obs = HybridStateObserver(default_gain_document())
    out = obs.run(m.columns)
    events = obs.switch_events
    assert [(e["from"], e["to"]) for e in events] == [("positive_contact", "traverse"),
                                                       ("traverse", "negative_contact")]
    names = {n for kind in idn.MECHANISMS.values() for n in kind}
    assert all(e["mechanism"] in names for e in events)
    assert events[0]["mechanism"].startswith("guard")
    for e in events:  # the sample recorded is where the estimated mode changes
        k = e["sample"]
        assert out["mode_hat"][k] == e["to"] and out["mode_hat"][k - 1] == e["from"]
