"""The Monte Carlo's pooled T_hs error band and std calibration (montecarlo.pooled_error_band) against numpy on
synthetic runs."""

from __future__ import annotations

import numpy as np
import pytest

from hybridcert.certificates.verification.montecarlo import STD3_INSIDE_MIN, STD3_WIDTH_MAX, pooled_error_band


def _run(err: np.ndarray, std3: np.ndarray, certified: float, inside: float, verdict: str = "holds") -> dict:
    return {"error_band": {"verdict": verdict, "fraction_inside": inside, "certified_N_m": certified,
                           "measured_max_N_m": float(err.max()), "std3_fraction_inside": None},
            "_abs_error": err.astype(np.float32), "_std3": std3.astype(np.float32)}


def test_pooled_figures_are_the_pooled_samples():
    rng = np.random.default_rng(0)
    runs = [_run(np.abs(rng.normal(0, 1.0, 4000)), np.full(4000, 3.0), 50.0, 1.0) for _ in range(5)]
    runs.append(_run(np.abs(rng.normal(0, 1.0, 4000)), np.full(4000, 3.0), 50.0, 0.999, "violated"))
    out = pooled_error_band(runs)
    err = np.concatenate([r["_abs_error"].astype(float) for r in runs])
    assert out["runs"] == 6 and out["verdicts"] == {"holds": 5, "violated": 1}
    b = out["bounds"]["T_hs_error_N_m"]
    assert b["certified"] == 50.0 and b["measured_max"] == pytest.approx(err.max(), rel=1e-6)
    assert b["ratio"] == pytest.approx(50.0 / err.max(), rel=1e-6)
    c = out["coverage"]
    assert c["runs_all_inside"] == 5
    assert c["band_fraction_inside"] == pytest.approx((5 + 0.999) / 6)
    assert c["std3_fraction_inside"] == pytest.approx(np.mean(err <= 3.0))
    assert c["abs_error_p99_7_N_m"] == pytest.approx(np.percentile(err, 99.7), rel=1e-6)
    assert c["std3_median_N_m"] == pytest.approx(3.0)
    # Gaussian errors against a true 3 std: calibrated (99.73 % inside; 3 std against p99.7 ~ 2.97)
    assert c["std3_calibrated"] is True


@pytest.mark.parametrize(("std3", "why"), [(1.0, "too few inside"), (12.0, "too wide")])
def test_a_miscalibrated_std_is_named(std3, why):
    rng = np.random.default_rng(1)
    runs = [_run(np.abs(rng.normal(0, 1.0, 4000)), np.full(4000, std3), 50.0, 1.0) for _ in range(3)]
    c = pooled_error_band(runs)["coverage"]
    if why == "too few inside":
        assert c["std3_fraction_inside"] < STD3_INSIDE_MIN
    else:
        assert c["std3_median_N_m"] > STD3_WIDTH_MAX * c["abs_error_p99_7_N_m"]
    assert c["std3_calibrated"] is False


def test_runs_without_a_band_give_nothing():
    assert pooled_error_band([{"error_band": None}]) == {}
