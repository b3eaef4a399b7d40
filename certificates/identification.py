"""Mode identification: which mechanism identifies each kind of transition, and what the residual bank can decide.

The runtime identifies the modes with four mechanisms (:mod:`hybridcert.observer.runtime`): the guard "T_hs would
change sign" (a filtered T_hs^ past zero by a noise-following margin, or the integrated relative speed) to leave
contact; the integrated backlash position at a flank with the impact's evidence, or a timeout, to enter it; and the
residual indicators ``||delta_i|| <= sigma_i`` both ways. ``sigma`` is the certified worst-case threshold (twice
the noise floor of the generator under bounded noise), far above what a residual reaches under the actual sensor
noise; this module states the threshold a stated false-alarm rate needs under Gaussian sensor noise instead, so that
``verify`` can measure whether the residual bank could decide a transition at all.

Under Gaussian sensor noise with covariance ``R`` (per sample, scaled) the right generator's steady residual is
Gaussian, ``delta ~ N(0, C S C^T + R)`` with ``S`` the steady error covariance of ``z+ = (A - L C) z - L v``. The
per-sample false-alarm probability of ``||delta|| > t`` is bounded by Chernoff's bound on the weighted chi-square
``sum_i lambda_i chi2_1``: ``P <= min_theta exp(-theta t^2) prod_i (1 - 2 theta lambda_i)^(-1/2)``; the threshold
returned is the least ``t`` whose bound is at most the rate per sample asked for (an upper bound on the false-alarm
rate, so the threshold is safe).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

TRANSITION_KINDS = ("contact -> traverse", "traverse -> contact")
"""The kinds of transition: leaving contact (either flank) and entering it (either flank)."""

MECHANISMS = {
    "contact -> traverse": ("guard: filtered T_hs^ past zero", "guard: relative-speed integral", "residual indicators"),
    "traverse -> contact": ("impact evidence at the flank", "impact evidence near the flank", "flank timeout",
                            "residual indicators"),
}
"""The runtime's mechanisms per kind (the names :attr:`HybridStateObserver.switch_events` records)."""

COVERAGE = {
    "contact -> traverse": ("not the identification itself (no certificate bounds when the guard fires); "
                            "error_band/discrete and dwell_time/discrete cover it identified at any time, with "
                            "envelope.loss_window_torque_N_m and the traverse lasting D - Delta after it "
                            "(stay_left_after_identification_s), measured on every run"),
    "traverse -> contact": ("not the identification itself (no certificate bounds when the flank is reached or the "
                            "impact's evidence rises); error_band/discrete and dwell_time/discrete cover it "
                            "identified at any time, with envelope.entry_window_torque_N_m and the contact lasting "
                            "D - Delta after it (stay_left_after_identification_s), measured on every run"),
}
"""Per transition kind, what covers its identification."""


def transition_kind(source: str, target: str) -> str:
    """``contact -> traverse`` or ``traverse -> contact`` for a pair of mode labels."""
    return "contact -> traverse" if target == "traverse" else "traverse -> contact"


def residual_covariance(A: np.ndarray, C: np.ndarray, L: np.ndarray, R: np.ndarray) -> np.ndarray:
    """The steady covariance of a generator's residual ``C z - y~`` in its own mode under white sensor noise ``R``
    (the load rate left out): ``C S C^T + R``, ``S = (A - L C) S (A - L C)^T + L R L^T``."""
    from scipy.linalg import solve_discrete_lyapunov

    S = solve_discrete_lyapunov(A - L @ C, L @ R @ L.T)
    return C @ S @ C.T + R


def chernoff_log_tail(eigenvalues: np.ndarray, t: float, grid: int = 400) -> float:
    """``log`` of Chernoff's bound on ``P(sum_i lambda_i chi2_1 > t^2)`` (minimised over a grid of theta).

    Parameters
    ----------
    eigenvalues : (n,) array
        The weights ``lambda_i`` (the residual covariance's eigenvalues), all > 0.
    t : float
        The residual-norm threshold.
    grid : int
        Points of the theta grid over ``(0, 1 / (2 max lambda))``.

    Returns
    -------
    float
        ``min_theta -theta t^2 - 1/2 sum_i log(1 - 2 theta lambda_i)`` over the grid.
    """
    lam = np.asarray(eigenvalues, dtype=float)
    thetas = theta_grid(lam, grid)
    return grid_log_tail(thetas, half_log_determinant(lam, thetas), t)


def theta_grid(eigenvalues: np.ndarray, grid: int = 400) -> np.ndarray:
    """The grid of theta Chernoff's bound is minimised over: ``grid`` points in ``(0, 1 / (2 max lambda))``."""
    top = float(np.max(eigenvalues))
    return np.linspace(1e-6, (0.5 - 1e-6) / top, grid)


def half_log_determinant(eigenvalues: np.ndarray, thetas: np.ndarray) -> np.ndarray:
    """``1/2 sum_i log(1 - 2 theta lambda_i)`` per theta of the grid (the part of the bound that is free of t)."""
    return 0.5 * np.sum(np.log1p((-2.0 * thetas)[:, None] * np.asarray(eigenvalues, dtype=float)[None, :]), axis=1)


def grid_log_tail(thetas: np.ndarray, half_log_det: np.ndarray, t: float) -> float:
    """``min`` over the grid of ``-theta t^2 - half_log_det``: the log of Chernoff's bound at threshold ``t``."""
    return float(np.min(-thetas * t * t - half_log_det))


def false_alarm_threshold(covariance: np.ndarray, per_sample: float) -> float:
    """The least residual-norm threshold whose Chernoff bound on the per-sample false-alarm probability is at most
    ``per_sample`` (bisection in log space).

    Parameters
    ----------
    covariance : (n, n) array
        The residual's covariance.
    per_sample : float
        The false-alarm probability allowed per sample, in (0, 1).

    Returns
    -------
    float
        The threshold (the bisection's upper end after 100 halvings of ``[1e-3, 1e4]`` in log space).
    """
    lam = np.linalg.eigvalsh(np.asarray(covariance, dtype=float))
    thetas = theta_grid(lam)
    half_log_det = half_log_determinant(lam, thetas)  # computed once: the bisection only moves t
    target = math.log(per_sample)
    lo, hi = 1e-3, 1e4
    for _ in range(100):
        mid = math.sqrt(lo * hi)
        if grid_log_tail(thetas, half_log_det, mid) > target:
            lo = mid
        else:
            hi = mid
    return hi


def generator_thresholds(doc: Any, false_alarms_per_hour: float = 1.0) -> dict[str, dict[str, float]]:
    """Per generator (``contact``, ``traverse``): its certified sigma, the standard deviation of its residual norm
    under the sensor noise, and the threshold for ``false_alarms_per_hour`` at the gain file's sample time.

    Parameters
    ----------
    doc : GainDocument
        The gain file.
    false_alarms_per_hour : float
        The false-alarm rate the thresholds are for.

    Returns
    -------
    dict
        ``{"contact": {...}, "traverse": {...}}``, each with ``sigma``, ``residual_rms``, ``threshold`` and
        ``false_alarms_per_hour``.
    """
    from hybridcert.certificates.band import sensor_noise_covariance

    R = sensor_noise_covariance(doc)
    per_sample = false_alarms_per_hour * doc.sample_time_s / 3600.0
    out = {}
    for key, label in (("contact", "positive_contact"), ("traverse", "traverse")):
        g = doc.modes[label].detection_discrete
        cov = residual_covariance(g.A, g.C, g.L, R)
        out[key] = {"sigma": float(g.sigma), "residual_rms": float(math.sqrt(np.trace(cov))),
                    "threshold": float(false_alarm_threshold(cov, per_sample)),
                    "false_alarms_per_hour": float(false_alarms_per_hour)}
    return out
