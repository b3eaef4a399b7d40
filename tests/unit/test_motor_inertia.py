"""The motor inertia identified in the traverse: the least-squares fit, the blended models, the nominal-model
estimator beside it and the band it gives, and the check of the gain file's ``motor_inertia`` section."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hybridcert.certificates.check import check_gain_file
from hybridcert.certificates.motor_inertia import MODELS_ID, estimator_models
from hybridcert.models.parameters import load_params
from hybridcert.models.plant import build_plant
from hybridcert.models.scenarios import get_scenario
from hybridcert.models.sensors import measure
from hybridcert.models.simulate import simulate
from hybridcert.observer.gainfile import GainDocument
from hybridcert.observer.runtime import HybridStateObserver
from tests.support import default_gain_document, inertia_synthesis

J_FACTOR = 1.08  # the simulated car's motor inertia against the gain file's


@pytest.fixture(scope="module")
def doc() -> GainDocument:
    return inertia_synthesis().gains


@pytest.fixture(scope="module")
def heavy_rotor_run():
    """A noisy tip-out of the default car with an 8 % heavier rotor (one traverse)."""
    params = load_params()
    J = params.motor.inertia_kg_m2 * J_FACTOR
    params = params.with_overrides({"motor": {"inertia_kg_m2": J}})
    result = simulate(build_plant(params), get_scenario("tip-out"))
    return params, measure(result, params.sensors, seed=3, noise=True)


def test_section_is_what_synthesis_writes_and_check_holds(doc):
    assert inertia_synthesis().failures == ()
    mi = doc.motor_inertia
    J = load_params().motor.inertia_kg_m2
    assert (mi.lower_kg_m2, mi.nominal_kg_m2, mi.upper_kg_m2) == pytest.approx((0.9 * J, J, 1.1 * J), rel=1e-12)
    # the end models are the estimator models at the interval's ends, and at the nominal inertia the file's own
    for label, m in doc.modes.items():
        A, B = estimator_models(doc, J)[label]
        assert np.max(np.abs(A - m.estimation_discrete.A)) < 1e-14
        assert np.max(np.abs(B - m.estimation_discrete.B)) < 1e-14
    results = {r.id: r for r in check_gain_file(doc)}
    assert results[MODELS_ID].holds
    assert all(r.holds for r in results.values())
    assert default_gain_document().motor_inertia is not None  # the default spec asks for it
    off = default_gain_document().to_dict()
    off.pop("motor_inertia")
    off["spec"]["motor_inertia_identification"] = False
    assert MODELS_ID not in {r.id for r in check_gain_file(GainDocument.from_dict(off))}
    b = load_params().motor.viscous_friction_N_m_s_per_rad
    assert mi.viscous_friction_uncertainty_N_m_s_per_rad == pytest.approx(0.1 * b, rel=1e-12)


@pytest.mark.parametrize("edit", ["A_low", "forgetting", "spec_off", "lower"])
def test_check_red_on_an_edited_section(doc, edit):
    d = doc.to_dict()
    mi = d["motor_inertia"]
    if edit == "A_low":
        mi["A_low"]["positive_contact"][1][3] *= 1.001
    elif edit == "forgetting":
        mi["forgetting"] = 0.5
    elif edit == "lower":
        mi["lower_kg_m2"] *= 0.99
    else:
        d["spec"]["motor_inertia_identification"] = False
    results = {r.id: r for r in check_gain_file(GainDocument.from_dict(d))}
    assert not results[MODELS_ID].holds


def _traverse_fit(out, meas, mi, Ts):
    """An independent least-squares fit of 1 / J_m over the identified traverse, trimmed as the section says."""
    mode = np.asarray(out["mode_hat"])
    idx = np.flatnonzero(mode == "traverse")
    assert idx.size and np.all(np.diff(idx) == 1)  # one traverse
    T = np.asarray(meas.columns["T_m_N_m"])[idx]
    w = np.asarray(meas.columns["omega_m_rad_s"])[idx]
    f = T - mi.viscous_friction_N_m_s_per_rad * w
    I = np.concatenate([[0.0], np.cumsum(0.5 * Ts * (f[1:] + f[:-1]))])
    keep = slice(mi.trim_start_samples, idx.size - mi.trim_end_samples)
    X = np.column_stack([np.ones(idx.size), I])[keep]
    theta = np.linalg.lstsq(X, w[keep], rcond=None)[0][1]
    return theta, X


def test_fit_equals_least_squares_and_finds_the_inertia(doc, heavy_rotor_run):
    params, meas = heavy_rotor_run
    obs = HybridStateObserver(doc)
    out = obs.run(meas.columns)
    mi = doc.motor_inertia
    theta, X = _traverse_fit(out, meas, mi, doc.sample_time_s)
    (event,) = obs.inertia_events
    assert event["used"] and event["samples"] == X.shape[0]
    assert event["J_m_fit_kg_m2"] == pytest.approx(1.0 / theta, rel=1e-9)
    # the information-weighted combination with the prior (forgetting once), by hand
    t_nom, t_lo, t_hi = 1 / mi.nominal_kg_m2, 1 / mi.lower_kg_m2, 1 / mi.upper_kg_m2
    prior = mi.forgetting * 12.0 / (t_lo - t_hi) ** 2
    Xc = X[:, 1] - X[:, 1].mean()
    t = np.arange(idx_start := mi.trim_start_samples, idx_start + X.shape[0]) * doc.sample_time_s
    tc = t - t.mean()
    w_mean = float(np.mean(np.asarray(meas.columns["omega_m_rad_s"])[np.asarray(out["mode_hat"]) == "traverse"]
                           [mi.trim_start_samples:mi.trim_start_samples + X.shape[0]]))
    bias = theta * mi.viscous_friction_uncertainty_N_m_s_per_rad * abs(w_mean)
    info = 1.0 / (mi.omega_m_noise_std_rad_s**2 / float(Xc @ Xc) + bias**2 * float(tc @ tc) / float(Xc @ Xc))
    expected = (prior * t_nom + info * theta) / (prior + info)
    assert obs.motor_inertia_kg_m2 == pytest.approx(1.0 / expected, rel=1e-9)
    J_true = params.motor.inertia_kg_m2
    assert abs(obs.motor_inertia_kg_m2 / J_true - 1.0) < 0.02  # within 2 % after one traverse
    assert abs(mi.nominal_kg_m2 / J_true - 1.0) > 0.07  # where it started
    J_out = np.asarray(out["J_m_hat_kg_m2"])
    assert J_out[0] == pytest.approx(mi.nominal_kg_m2) and J_out[-1] == pytest.approx(obs.motor_inertia_kg_m2)


def test_blended_models_are_the_model_of_the_estimate(doc, heavy_rotor_run):
    _, meas = heavy_rotor_run
    obs = HybridStateObserver(doc)
    obs.run(meas.columns)
    J = obs.motor_inertia_kg_m2
    rebuilt = estimator_models(doc, J)
    for label in doc.modes:
        n_x = doc.modes[label].estimation_discrete.A.shape[0]
        A_now = obs._Me_now[label][:, :n_x] + doc.modes[label].estimation_discrete.G @ \
            doc.modes[label].estimation_discrete.C
        # linear in 1 / J_m between the nominal model and the interval's end: equal to the sampled model of the
        # estimate up to the sampling's curvature, far smaller than the change itself
        change = np.max(np.abs(rebuilt[label][0] - doc.modes[label].estimation_discrete.A))
        assert np.max(np.abs(A_now - rebuilt[label][0])) < 0.02 * change


def test_band_is_the_nominal_estimators_band_plus_the_difference(doc, heavy_rotor_run):
    _, meas = heavy_rotor_run
    adapted = HybridStateObserver(doc).run(meas.columns)
    plain_doc = GainDocument.from_dict({k: v for k, v in doc.to_dict().items() if k != "motor_inertia"})
    plain = HybridStateObserver(plain_doc).run(meas.columns)
    same = np.asarray(adapted["mode_hat"]) == np.asarray(plain["mode_hat"])
    assert same.all()  # the same mode sequence: the nominal-model estimator beside it is the plain observer
    d = np.abs(np.asarray(adapted["T_hs_hat_N_m"]) - np.asarray(plain["T_hs_hat_N_m"]))
    np.testing.assert_allclose(adapted["T_hs_band_N_m"], np.asarray(plain["T_hs_band_N_m"]) + d, rtol=1e-12,
                               atol=1e-9)
    assert d.max() > 1.0  # the identified model does change the estimate
    assert math.isnan(plain["J_m_hat_kg_m2"][0])


def test_identified_inertia_lowers_the_error_after_the_traverse(doc, heavy_rotor_run):
    params, meas = heavy_rotor_run
    result = simulate(build_plant(params), get_scenario("tip-out"))
    from hybridcert.models.sensors import sample_indices

    rows = sample_indices(result, doc.sample_time_s)
    T_hs = result.signal("T_hs")[rows]
    t = np.asarray(meas.columns["t_s"])
    plain_doc = GainDocument.from_dict({k: v for k, v in doc.to_dict().items() if k != "motor_inertia"})
    errors = {}
    for name, gains in (("adapted", doc), ("plain", plain_doc)):
        out = HybridStateObserver(gains).run(meas.columns)
        e = np.abs(T_hs - np.asarray(out["T_hs_hat_N_m"]))
        last = t[np.flatnonzero(np.asarray(out["mode_hat"]) == "traverse")[-1]]
        after = t > last + 0.015
        errors[name] = e[after].max()
        assert np.all(e <= np.asarray(out["T_hs_band_N_m"]) + 1e-9)  # inside the certified band, every sample
    assert errors["adapted"] < 0.6 * errors["plain"]


def test_inertia_metrics_closed_form():
    from hybridcert.certificates.verification.metrics import motor_inertia_metrics

    J = np.array([0.05] * 4 + [0.054] * 3 + [0.0545] * 2)
    m = motor_inertia_metrics(J, 0.05, 0.055)
    assert m["updates"] == 2
    assert m["after_first_update_error_fraction"] == pytest.approx(0.054 / 0.055 - 1, rel=1e-12)
    assert m["final_error_fraction"] == pytest.approx(0.0545 / 0.055 - 1, rel=1e-12)
    assert m["nominal_error_fraction"] == pytest.approx(0.05 / 0.055 - 1, rel=1e-12)
    none = motor_inertia_metrics(np.full(5, 0.05), 0.05, 0.05)
    assert none["updates"] == 0 and none["after_first_update_kg_m2"] is None and none["final_error_fraction"] == 0


def test_verify_reports_the_identified_inertia(doc):
    from hybridcert.certificates.verification.verify import verify

    params = load_params()
    params = params.with_overrides({"motor": {"inertia_kg_m2": params.motor.inertia_kg_m2 * J_FACTOR}})
    result = verify(doc, params, get_scenario("tip-out"), noise=True, seed=3)
    m = result.metrics["motor_inertia"]
    assert m["updates"] == 1
    assert m["nominal_error_fraction"] == pytest.approx(1 / J_FACTOR - 1, rel=1e-9)
    assert abs(m["after_first_update_error_fraction"]) < 0.02


def test_in_stay_decay_holds_at_every_blend_and_inertia(doc):
    from hybridcert.certificates.motor_inertia import DECAY_ID

    mi = doc.motor_inertia
    results = {r.id: r for r in check_gain_file(doc)}
    rng = np.random.default_rng(7)
    for label, mode in doc.modes.items():
        r = float(mi.contraction[label])
        assert results[f"{DECAY_ID}/{label}"].holds and r < 0.98
        P = np.asarray(mi.P[label])
        e = mode.estimation_discrete
        L = np.linalg.cholesky(P)
        # the runtime's steady updates at random inertias and load blends, one after another: the P-norm of the
        # error falls by at least r per sample (an independent sampling of the convex hull the check bounds)
        x = rng.normal(size=P.shape[0])
        x = mode.W @ (mode.W.T @ x)
        for _ in range(200):
            s, lam = rng.uniform(-1, 1), rng.uniform(0, 1)
            A = e.A + abs(s) * ((mi.A_low if s > 0 else mi.A_high)[label] - e.A)
            G = e.G if e.G_loaded is None else (1 - lam) * e.G + lam * e.G_loaded
            y = (A - G @ e.C) @ x
            assert np.linalg.norm(L.T @ y) <= r * np.linalg.norm(L.T @ x) * (1 + 1e-12)
            x = y / np.linalg.norm(L.T @ y)


@pytest.mark.parametrize("edit", ["contraction", "P"])
def test_in_stay_decay_red_when_its_claim_is_false(doc, edit):
    from hybridcert.certificates.motor_inertia import DECAY_ID

    d = doc.to_dict()
    if edit == "contraction":
        d["motor_inertia"]["contraction"]["traverse"] = 0.95  # below the traverse loop's own spectral radius 0.9718
    else:
        P = np.eye(len(d["motor_inertia"]["P"]["traverse"]))  # the identity: the closed loops do not contract in it
        d["motor_inertia"]["P"]["traverse"] = P.tolist()
    results = {r.id: r for r in check_gain_file(GainDocument.from_dict(d))}
    assert not results[f"{DECAY_ID}/traverse"].holds
    assert results[f"{DECAY_ID}/positive_contact"].holds
