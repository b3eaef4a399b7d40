"""verify against the T_hs error band: every sample inside on the nominal plant (tip-out and sine, with noise),
the certified bound within 20x of the largest error, the terms beside their measured counterparts, the std's
calibration; and a band that is too narrow is judged violated at the sample it fails."""

from __future__ import annotations

import functools
from dataclasses import replace

import numpy as np
import pytest

from hybridcert.certificates.verification import verify as vf
from hybridcert.models.parameters import load_params
from hybridcert.models.scenarios import get_scenario
from hybridcert.models.sensors import measure
from hybridcert.models.simulate import simulate
from tests.support import cached_plant, default_gain_document


@functools.cache
def _verified(scenario: str) -> vf.VerificationResult:
    return vf.verify(default_gain_document(), load_params(), get_scenario(scenario), noise=True, seed=0,
                     plant=cached_plant("default"))


@pytest.mark.parametrize("scenario", ["tip-out", "sine"])
def test_every_sample_is_inside_the_band(scenario):
    res = _verified(scenario)
    band = res.verdict("error_band/discrete")
    d = band.details
    assert d["coverage"]["band_fraction_inside"] == 1.0
    certified, measured = d["bounds"]["T_hs_error_N_m"]["certified"], d["bounds"]["T_hs_error_N_m"]["measured_max"]
    assert certified == pytest.approx(max(max(v) for v in default_gain_document().error_band.band_N_m.values()))
    # within 20x of the worst error over 200 seeds (10.5 tip-out, 16.2 sine: docs/certificates.md); one seed's worst
    # error is smaller on the sine (26.7 N m against 40.7 over 200 seeds)
    assert 1.0 < certified / measured <= (20.0 if scenario == "tip-out" else 30.0)
    # the band column and its verdict agree with the series
    s = res.series
    err = np.abs(s["T_hs_N_m"] - s["T_hs_hat_N_m"])
    assert np.all(err <= s["T_hs_band_N_m"])
    assert measured == pytest.approx(float(np.max(err[s["t_s"] >= res.options.startup_s])))
    # every term is at or above its measured counterpart
    for row in d["terms"]:
        if row["measured_N_m"] is not None:
            assert row["certified_N_m"] >= row["measured_N_m"], row
    # the std: 99.5 % within 3 std on one seed already, and the 3-std band not wider than twice the 99.7th percentile
    cov = d["coverage"]
    assert cov["std3_fraction_inside"] >= 0.995
    assert cov["std3_median_N_m"] <= 2.0 * cov["abs_error_p99_7_N_m"]
    # every assumption is met: the noisy sine's first lash opening, identified after Delta (19.3 ms), is covered by
    # the loss window, whose torque stays far below the envelope's and whose traverse lasts long after it
    assert band.verdict == "holds", [a for a in band.assumptions if not a.holds]
    by_name = {a.name: a for a in band.assumptions}
    delays = [t["identification_delay_s"] for t in res.transitions if t["kind"] == "contact -> traverse"]
    late = max(delays) > default_gain_document().spec.detection_delay_s
    assert late == (scenario == "sine")
    torque = by_name["envelope.loss_window_torque_N_m"]
    assert 0.0 < torque.measured < 0.5 * torque.bound
    # the runtime holds each identified mode for D - Delta: the band assumes nothing of the identification
    assert not {"stay_left_after_identification_s", "estimated_mode_right_outside_windows", "min_dwell_s"} & set(
        by_name)
    dwell = res.verdict("dwell_time/discrete")
    left = next(a for a in dwell.assumptions if a.name == "stay_left_after_identification_s")
    assert left.measured >= 2.0 * left.bound
    assert dwell.verdict == "holds", [a for a in dwell.assumptions if not a.holds]
    # the mechanism of each identified transition is named
    assert all(t["mechanism"] for t in res.transitions)


def test_a_band_too_narrow_is_violated_where_it_fails():
    doc = default_gain_document()
    params = load_params()
    scenario = get_scenario("tip-out")
    result = simulate(cached_plant("default"), scenario)
    m = measure(result, params.sensors, seed=0, noise=False)
    observed, x_hat, _ = vf.run_observer(doc, m.columns)
    run = vf.sample_run(result, m, params, doc, observed, x_hat)
    verdicts, *_ = vf.evaluate(doc, run)
    ok = next(v for v in verdicts if v.id == "error_band/discrete")
    assert ok.verdict == "holds"
    assert next(v for v in verdicts if v.id == "error_band/robust").verdict == "holds"
    err = np.abs(run.x_true[:, doc.state_index("T_hs_N_m")] - run.T_hs_hat)
    # the runtime outputs the band over the box; the nominal band is the same runtime's without the box's tables
    assert np.all(run.T_hs_band >= run.T_hs_band_nominal) and np.max(run.T_hs_band - run.T_hs_band_nominal) > 100
    for record, key in (("error_band/discrete", "T_hs_band_nominal"), ("error_band/robust", "T_hs_band")):
        narrow = replace(run, **{key: getattr(run, key) * 0.01})
        verdicts, *_ = vf.evaluate(doc, narrow)
        bad = next(v for v in verdicts if v.id == record)
        assert bad.verdict == "violated", record
        k = int(np.argmax(err - getattr(narrow, key)))
        assert bad.details["first_outside_s"] == pytest.approx(float(run.t_s[k]))
        assert bad.details["coverage"]["band_fraction_inside"] < 1.0
        other = next(v for v in verdicts if v.id != record and v.id.startswith("error_band/"))
        assert other.verdict == "holds"  # each record reads its own band


# two cars of the box Monte Carlo (verify GAINS --scenario sine --monte-carlo 200 --seed 0: runs 153 and 6)
WRONG_SWITCH_CAR = (407211472, {
    "motor": {"time_constant_s": 0.04809222962066387, "inertia_kg_m2": 0.053481530795489056,
              "viscous_friction_N_m_s_per_rad": 0.004528916897357172},
    "driveline": {"backlash_half_gap_rad": 0.01871257655183254,
                  "half_shaft_stiffness_N_m_per_rad": 7732.457020235693,
                  "half_shaft_damping_N_m_s_per_rad": 28.523397885958932},
    "wheel": {"inertia_kg_m2": 0.9060520164534515, "viscous_friction_N_m_s_per_rad": 0.10433715646896054},
    "vehicle": {"mass_kg": 1406.6546381233773}, "tyre": {"B": 9.222720981166798, "D": 0.9253481920055605},
    "brake": {"pad_friction_coefficient": 0.32157958929981184}})
QUICK_REENTRY_CAR = (326390753, {
    "motor": {"time_constant_s": 0.046153728634515445, "inertia_kg_m2": 0.04880876133422907,
              "viscous_friction_N_m_s_per_rad": 0.004753368808100639},
    "driveline": {"backlash_half_gap_rad": 0.01839238026884701,
                  "half_shaft_stiffness_N_m_per_rad": 8776.744954355174,
                  "half_shaft_damping_N_m_s_per_rad": 31.385372720416118},
    "wheel": {"inertia_kg_m2": 0.980221640385587, "viscous_friction_N_m_s_per_rad": 0.09732041550578277},
    "vehicle": {"mass_kg": 1373.6237439982146}, "tyre": {"B": 9.625949741926693, "D": 0.9507323860786345},
    "brake": {"pad_friction_coefficient": 0.3407293071675016}})


def test_a_wrong_switch_stays_inside_the_band():
    """A car in the box whose observer leaves contact while the plant still carries torque (a wrong estimated mode
    outside any late window, which the dwell-time record does not cover): the band holds at every sample, because
    the traverse's band is the window's torque from the first sample. With the band of 0 that the traverse had
    before D - Delta, those samples would be outside."""
    seed, overrides = WRONG_SWITCH_CAR
    doc = default_gain_document()
    res = vf.verify(doc, load_params().with_overrides(overrides), get_scenario("sine"), noise=True, seed=seed)
    dwell = res.verdict("dwell_time/discrete")
    assert "estimated_mode_right_outside_windows" in {a.name for a in dwell.failed_assumptions}
    robust = res.verdict("error_band/robust")
    assert robust.verdict == vf.HOLDS, robust.failed_assumptions
    assert robust.details["coverage"]["band_fraction_inside"] == 1.0
    s = res.series
    err = np.abs(s["T_hs_N_m"] - s["T_hs_hat_N_m"])
    mode = np.asarray(s["mode_hat"])
    age = np.zeros(mode.size, dtype=int)
    for k in range(1, mode.size):
        age[k] = 0 if mode[k] != mode[k - 1] else age[k - 1] + 1
    early = (mode == "traverse") & (age < doc.error_band.switch_possible_after_samples - 1)
    table = np.asarray(doc.error_band.robust["band_N_m"]["traverse"])
    old = table[np.minimum(age[early], table.size - 1)]  # the traverse's band before D - Delta, without the window
    assert np.max(err[early] - old) > 0.1  # the plant's T_hs while the observer is already in the traverse
    assert np.all(s["T_hs_band_N_m"][early] >= doc.error_band.robust["traverse_window_N_m"])


def test_the_runtime_holds_each_identified_mode_for_d_minus_delta():
    """On a car in the box whose observer would re-enter contact 1 ms after identifying a loss (the plant is in the
    gap), the hold of D - Delta keeps it in the traverse: the mode sequence is exact with it and not without it, and
    no two identified switches are closer than the hold, in numpy and in the generated C step."""
    from hybridcert.observer.c_engine import choose_engine
    from hybridcert.observer.runtime import HybridStateObserver

    seed, overrides = QUICK_REENTRY_CAR
    doc = default_gain_document()
    params = load_params().with_overrides(overrides)
    result = simulate(_plant(params), get_scenario("sine"))
    columns = measure(result, params.sensors, seed=seed, noise=True).columns
    hold = doc.error_band.switch_possible_after_samples

    def switches(mode_hat: np.ndarray) -> np.ndarray:
        return np.flatnonzero(np.asarray(mode_hat[1:]) != np.asarray(mode_hat[:-1])) + 1

    held = HybridStateObserver(doc).run(columns)["mode_hat"]
    free = HybridStateObserver(doc)
    free._hold = 0
    unheld = free.run(columns)["mode_hat"]
    k_held, k_free = switches(held), switches(unheld)
    assert np.min(np.diff(k_held)) >= hold
    assert np.min(np.diff(k_free)) < hold  # the quick re-entry the hold keeps out
    assert len(k_held) == len(result.switches) and len(k_free) > len(k_held)
    engine, _ = choose_engine(doc, "auto")
    if engine is not None:
        c = vf.run_observer(doc, columns, engine)[0]["mode_hat"]
        assert list(c) == list(held)


def _plant(params):
    from hybridcert.models.plant import build_plant

    return build_plant(params)
