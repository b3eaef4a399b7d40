"""The accuracy and timing targets of the runtime observer, measured by the verifier on the nonlinear plant.

Default parameters and spec, the gain file synthesised from them. Targets met are asserted as targets; the one not
met on every seed (the noisy sine's T_hs error, 2 % of its 125 N m peak) is asserted at what is measured, per seed,
so that a regression shows, and said so.
"""

from __future__ import annotations

import functools

import pytest

from hybridcert.certificates.verification import verify as vf
from hybridcert.models.parameters import load_params
from hybridcert.models.scenarios import get_scenario
from tests.support import cached_plant, default_gain_dict

DELTA_S = 0.010
SAMPLE_S = 0.001


def _doc() -> dict:
    return default_gain_dict()


@functools.cache
def _metrics(scenario: str, noise: bool, seed: int = 0) -> tuple[dict, tuple]:
    r = vf.verify(_doc(), load_params(), get_scenario(scenario), noise=noise, seed=seed,
                  plant=cached_plant("default"))
    return r.metrics, r.certificates


def _certified_verdicts(certificates) -> dict[str, str]:
    return {c.id: c.verdict for c in certificates if c.certified}


def _hold_or_not_judged(verdicts: dict[str, str]) -> bool:
    """Every certified record holds, or the run cannot tell (a decay whose error never rises above its noise
    floor long enough to fit a rate); the Prop. 1 and threshold records are always judged and hold."""
    return (all(v in (vf.HOLDS, vf.NOT_JUDGED) for v in verdicts.values())
            and all(v == vf.HOLDS for k, v in verdicts.items() if k.startswith(("detection_delay/", "threshold/"))))


@pytest.mark.parametrize("scenario", ["tip-out", "sine"])
def test_nominal_targets(scenario):
    """Exact mode sequence, every identification within Delta, T_hs^ within 1 % of the peak outside 15 ms after
    each transition, converged within 10 ms, every certificate holds or is not judged (measured: tip-out 0.87 %,
    5.5 ms; sine 0.17 %, 6.7 ms; delays 5.5, 1.7 and 6.3, 2.0, 6.7, 4.0 ms)."""
    m, certs = _metrics(scenario, False)
    assert m["mode_sequence_estimated"] == m["mode_sequence_true"]
    assert all(-SAMPLE_S <= d <= DELTA_S for d in m["detection_delays_s"]), m["detection_delays_s"]
    assert m["T_hs_max_error_fraction_of_peak"] <= 0.01
    assert m["convergence_time_s"] is not None and m["convergence_time_s"] <= 0.010
    verdicts = _certified_verdicts(certs)
    assert verdicts and _hold_or_not_judged(verdicts), verdicts


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_tip_out_with_sensor_noise_meets_its_targets(seed):
    """Default sensor noise: exact sequence, T_hs^ within 2 % of the peak, converged within 15 ms (measured 1.4-1.7 %,
    5.5-6.5 ms: the loaded gain, under the tip-out's braking), every certificate holds or is not judged."""
    m, certs = _metrics("tip-out", True, seed)
    assert m["mode_sequence_estimated"] == m["mode_sequence_true"]
    assert m["T_hs_max_error_fraction_of_peak"] <= 0.02
    assert m["convergence_time_s"] is not None and m["convergence_time_s"] <= 0.015
    assert m["T_hs_rms_error_N_m"] < 1.0  # 0.77-0.79 N m (the former least-gain design: 3.6 N m)
    verdicts = _certified_verdicts(certs)
    assert verdicts and _hold_or_not_judged(verdicts), verdicts


@pytest.mark.regression
@pytest.mark.parametrize("seed, measured", [(0, 0.0126), (1, 0.0277), (2, 0.0184)])
def test_sine_with_sensor_noise_as_measured(seed, measured):
    """Default sensor noise on the slow sine: the sequence is exact and the steady T_hs^ noise is ~0.5 N m rms, but
    the 2 % target (2.5 N m of the 125 N m peak) is met on 10 of 15 seeds (0-14), not on all: the largest errors are
    16-19 ms after a contact entry, just past the 15 ms window, where the Kalman filter's own T_hs standard deviation
    is still 1.3 N m (Riccati recursion from the entry uncertainty). Seeds 0 and 2 meet it, seed 1 does not (an entry
    declared by the timeout, then the speed noise of the entry schedule; 3.03 % before the motor inertia was
    identified in the traverse, 2.77 % with it)."""
    m, _ = _metrics("sine", True, seed)
    assert m["mode_sequence_estimated"] == m["mode_sequence_true"]
    assert m["T_hs_max_error_fraction_of_peak"] == pytest.approx(measured, abs=0.001)
    assert m["T_hs_rms_error_N_m"] < 0.6
