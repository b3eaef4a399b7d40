"""The tyre load model's drag term (the known mean load rate d0), the steady gain's tyre-load schedule (a free-rolling
and a loaded Kalman gain sharing one P) and the impact's reset map at contact entry."""

from __future__ import annotations

import copy
import functools

import numpy as np
import pytest
from numpy.testing import assert_allclose

from hybridcert.certificates import bounds
from hybridcert.certificates.check import check_gain_file
from hybridcert.certificates.closed_form import tyre_load_rate_offset
from hybridcert.models.mode_models import load_rate_offset
from hybridcert.models.parameters import load_params
from hybridcert.models.scenarios import get_scenario
from hybridcert.models.sensors import measure, sample_indices
from hybridcert.models.simulate import simulate
from hybridcert.observer.gains import gains_from_document
from hybridcert.observer.runtime import HybridStateObserver, ObserverOptions
from hybridcert.synthesis.gainfile import synthesize
from hybridcert.synthesis.spec import SpecError, load_spec
from tests.support import cached_plant, default_gain_dict

SUV = "docs/examples/suv.yaml"


def _doc() -> dict:
    return default_gain_dict()


@functools.cache
def _tip_out():
    r = simulate(cached_plant("default"), get_scenario("tip-out"))
    return r, measure(r, load_params().sensors, seed=0, noise=False)


# ------------------------------------------------------------------------------------------------- drag term

@pytest.mark.parametrize("path", [None, SUV])
@pytest.mark.parametrize("speed", [5.0, 11.111, 30.0])
def test_load_rate_offset_closed_form_equals_casadi(path, speed):
    p = load_params(path)
    value = load_rate_offset(p, speed)
    assert value > 0  # drag and rolling resistance decelerate the car: the tyre torque must rise to meet them
    assert value == pytest.approx(tyre_load_rate_offset(p.to_dict(), speed), rel=1e-12)
    assert load_rate_offset(p, None) == 0.0 == tyre_load_rate_offset(p.to_dict(), None)


def test_load_rate_offset_by_hand():
    """d0 = (d_t / r) (drag + rolling) / m with d_t the magic formula's slope: 314.8 N m/s on the default car."""
    p = load_params().to_dict()
    v, w, t = p["vehicle"], p["wheel"], p["tyre"]
    v0 = 11.111
    F_z = v["mass_kg"] * 9.81 * v["front_axle_load_fraction"] / p["driveline"]["half_shaft_count"]
    d_t = w["radius_m"] ** 2 * F_z * t["B"] * t["C"] * t["D"] / np.hypot(v0, t["slip_speed_floor_m_s"])
    drag = 0.5 * v["air_density_kg_per_m3"] * v["drag_coefficient"] * v["frontal_area_m2"] * v0**2
    rolling = v["mass_kg"] * 9.81 * v["rolling_resistance_coefficient"] * np.tanh(v0 / 0.1)
    assert tyre_load_rate_offset(p, v0) == pytest.approx(d_t / w["radius_m"] * (drag + rolling) / v["mass_kg"],
                                                         rel=1e-12)
    assert _doc()["runtime"]["load_rate_offset_N_m_per_s"] == pytest.approx(314.78, abs=0.01)


def test_changed_offset_turns_check_red():
    doc = copy.deepcopy(_doc())
    assert {r.id: r.holds for r in check_gain_file(doc)}["model_consistency/load_rate_offset"]
    doc["runtime"]["load_rate_offset_N_m_per_s"] *= 1.01
    assert not {r.id: r.holds for r in check_gain_file(doc)}["model_consistency/load_rate_offset"]


def _contact_bias(doc: dict) -> float:
    """Mean T_hs^ - T_hs over the tip-out's positive-contact stay (0.5-2.95 s), noise-free."""
    r, m = _tip_out()
    out = HybridStateObserver(gains_from_document(doc)).run(m.columns)
    idx = sample_indices(r, load_params().sensors.sample_time_s)
    err = out["T_hs_hat_N_m"] - r.signal("T_hs")[idx]
    stay = (m.t_s >= 0.5) & (m.t_s < 2.95)
    return float(np.mean(err[stay]))


def test_offset_removes_the_steady_bias():
    """Without d0 the load row pulls T_load^ towards 0 at constant speed and T_hs^ carries -0.29 N m; with it the
    bias is gone (measured -0.005 N m)."""
    assert abs(_contact_bias(_doc())) < 0.05
    doc = copy.deepcopy(_doc())
    doc["runtime"]["load_rate_offset_N_m_per_s"] = 0.0
    assert -0.4 < _contact_bias(doc) < -0.2


# ------------------------------------------------------------------------------------------ tyre-load schedule

def test_loaded_gains_are_certified_with_the_common_P():
    results = {r.id: r for r in check_gain_file(_doc())}
    loaded = [rid for rid in results if rid.startswith("decay/estimation_loaded/discrete/")]
    assert len(loaded) == 3 and all(results[rid].holds for rid in loaded)
    assert results["dwell_time/discrete"].holds
    # the loaded gain differs from the free-rolling one (more T_load process noise: a larger T_load gain)
    est = _doc()["modes"]["positive_contact"]["estimation_discrete"]
    G, G_l = np.asarray(est["G"]), np.asarray(est["G_loaded"])
    assert np.abs(G_l[4]).max() > 2.0 * np.abs(G[4]).max()


def test_tampered_loaded_gain_turns_check_red():
    doc = copy.deepcopy(_doc())
    rec = next(r for r in doc["certificates"] if r["id"] == "decay/estimation_loaded/discrete/positive_contact")
    rec["data"]["gain"] = (3.0 * np.asarray(rec["data"]["gain"])).tolist()
    dwell = next(r for r in doc["certificates"] if r["id"] == "dwell_time/discrete")
    block = dwell["data"]["blocks"][2]
    block["loaded_gain"] = (3.0 * np.asarray(block["loaded_gain"])).tolist()
    failed = {r.id for r in check_gain_file(doc) if not r.holds}
    assert {"decay/estimation_loaded/discrete/positive_contact", "dwell_time/discrete"} <= failed


@pytest.mark.parametrize("T_load, weight", [(100.0, 0.0), (-225.0, 0.5), (262.5, 0.75), (400.0, 1.0)])
def test_steady_gain_is_the_blend_of_the_schedule(T_load, weight):
    """Below 150 N m of |T_load^| the free-rolling gain, above 300 N m the loaded one, linear in between."""
    obs = HybridStateObserver(gains_from_document(_doc()))
    obs.reset("positive_contact", np.array([20.0, 300.0, 38.0]))
    obs._age = obs._age_cap  # past the entry schedule
    rng = np.random.default_rng(np.random.SeedSequence(4))
    v = obs._ve.copy()
    v[:7] = rng.normal(size=7)
    v[obs.packed.i_T_load] = T_load / obs.packed.load_schedule.S_T_load
    obs._ve[:] = v
    obs._finish()
    M = (1 - weight) * obs._Me["positive_contact"] + weight * obs._Me_loaded["positive_contact"]
    assert_allclose(obs._ve[:5], M @ v, rtol=1e-13, atol=1e-13)


def test_schedule_must_rise(tmp_path):
    spec = tmp_path / "spec.yaml"
    spec.write_text("kalman:\n  loaded:\n    schedule_N_m: [300.0, 150.0]\n")
    with pytest.raises(SpecError, match=r"kalman\.loaded\.schedule_N_m"):
        load_spec(spec)
    spec.write_text("kalman:\n  loaded: null\n")
    doc = synthesize(load_params(), load_spec(spec)).document
    assert "G_loaded" not in doc["modes"]["positive_contact"]["estimation_discrete"]
    assert "load_schedule_N_m" not in doc["runtime"]
    assert not any(r["id"].startswith("decay/estimation_loaded/") for r in doc["certificates"])


def _contraction_pair(rng, n=4, r=0.95):
    """Two random closed loops, each scaled to P-norm r, and P."""
    X = rng.normal(size=(n, n))
    P = X @ X.T + n * np.eye(n)
    S, R = bounds.sqrtm_psd(P), bounds.inv_sqrtm_psd(P)
    out = []
    for _ in range(2):
        F = rng.normal(size=(n, n))
        out.append(F * (r / bounds.spectral_norm(S @ F @ R)))
    return P, out


def test_window_bound_covers_every_blend_sequence():
    rng = np.random.default_rng(np.random.SeedSequence(7))
    r = 0.95
    P, (F1, F2) = _contraction_pair(rng, r=r)
    S, R = bounds.sqrtm_psd(P), bounds.inv_sqrtm_psd(P)
    growth, forcing = bounds.worst_window("discrete", [F1, F2], P, 0.010, 0.001, r)
    assert forcing == pytest.approx(sum(r**k for k in range(10)), rel=1e-12)
    for _ in range(200):
        lam = rng.uniform(size=10)
        M, total, peak = np.eye(4), 0.0, 0.0
        for k in range(10):
            norm = bounds.spectral_norm(S @ M @ R)
            total, peak = total + norm, max(peak, norm)
            M = ((1 - lam[k]) * F1 + lam[k] * F2) @ M
        assert total <= forcing * (1 + 1e-12) and peak <= growth * (1 + 1e-12)


def test_scheduled_entry_terms_bound_the_exact_ones():
    """With a scheduled steady gain the steady part of a stay is bounded by r^(n - N), never below the exact
    product of either vertex."""
    rng = np.random.default_rng(np.random.SeedSequence(8))
    r = 0.9
    P, (F1, F2) = _contraction_pair(rng, r=r)
    entry = [rng.normal(size=(4, 4)) * 0.3 for _ in range(3)]
    noise = [0.1, 0.2, 0.3]
    bound = bounds.entry_schedule_terms(P, entry, F1, noise, 0.05, r, 10, steady_varies=True)
    for F in (F1, F2):
        exact = bounds.entry_schedule_terms(P, entry, F, noise, 0.05, r, 10)
        assert exact[0] <= bound[0] * (1 + 1e-12)
        assert exact[1] == pytest.approx(bound[1], rel=1e-12)  # the noise sum is already the contraction's bound


# --------------------------------------------------------------------------------------- impact's reset map

def test_contact_entry_starts_at_the_impact_shaft_torque(monkeypatch):
    """An entry confirmed by the impact evidence starts T_hs^ at c (omega_m^ / i - omega_w^): on the noise-free
    tip-out within 5 % of c times the true closing speed (-45.9 N m; the true torque a sample later is -52.6 N m),
    and the first contact sample's error falls from ~50 N m (start at 0) to a few N m."""
    r, m = _tip_out()
    seen = []
    original = HybridStateObserver._impact_torque

    def spy(self, v):
        value = original(self, v)
        seen.append(value * self._S_hs)
        return value

    monkeypatch.setattr(HybridStateObserver, "_impact_torque", spy)
    out = HybridStateObserver(gains_from_document(_doc())).run(m.columns)
    impact = next(s for s in r.switches if s.target.label == "negative_contact")
    idx = sample_indices(r, load_params().sensors.sample_time_s)
    k = int(np.searchsorted(m.t_s, impact.time_s))  # the first sample after the impact
    truth = r.signal("T_hs")[idx]
    p = load_params().driveline
    closing = p.half_shaft_damping_N_m_s_per_rad * (r.state("omega_m")[idx] / p.gear_ratio - r.state("omega_w")[idx])
    # c times the true closing speed on the last sample of the gap, and the true torque one sample later
    assert len(seen) >= 1 and seen[-1] == pytest.approx(closing[k - 1], rel=0.05)
    assert closing[k - 1] == pytest.approx(truth[k], rel=0.2)
    first = np.flatnonzero(out["mode_hat"] == "negative_contact")[0]
    with_reset = abs(out["T_hs_hat_N_m"][first] - truth[first])
    off = HybridStateObserver(gains_from_document(_doc()), ObserverOptions(impact_shaft_torque=False)).run(m.columns)
    without = abs(off["T_hs_hat_N_m"][first] - truth[first])
    assert with_reset < 10.0 and without > 30.0, (with_reset, without)


# ------------------------------------------------------------------------------ the load-rate assumption

def test_residual_load_rate_is_the_unknown_input_of_the_model():
    """verify's load-rate assumption measures d, the part of dT_load/dt the model's load row does not explain:
    on a trajectory built from the row plus a known d it returns max |d|, and leaves out a switch's sample."""
    from types import SimpleNamespace

    from hybridcert.certificates.verification.verify import residual_load_rate

    Ts, n = 0.001, 400
    t = np.arange(n) * Ts
    rng = np.random.default_rng(np.random.SeedSequence(5))
    a, b, d0 = np.array([0.0, 0.0, 600.0, 3.0, 0.0]), np.array([0.0, -2.0]), 315.0
    x = np.zeros((n, 5))
    x[:, 2] = 30.0 + 50.0 * t  # omega_w, linear: the row's model term is exact by the midpoint rule
    x[:, 3] = 100.0 - 2000.0 * t
    u = np.column_stack([np.zeros(n), np.full(n, 40.0)])
    d = rng.uniform(-500.0, 500.0, size=n - 1)
    rate = 0.5 * (x[:-1] + x[1:]) @ a + u[:-1] @ b + d0 + d
    x[1:, 4] = np.cumsum(rate) * Ts
    mode = np.array(["positive_contact"] * n, dtype=object)
    run = SimpleNamespace(x_true=x, u=u, t_s=t, mode_true=mode, switch_times_s=())
    rows = {"positive_contact": (a, b)}
    assert residual_load_rate(run, rows, d0, 4, Ts) == pytest.approx(np.max(np.abs(d)), rel=1e-9)
    x[200:, 4] += 10.0  # a 10 000 N m/s step inside sample 199, where the plant switches
    run = SimpleNamespace(x_true=x, u=u, t_s=t, mode_true=mode, switch_times_s=(t[199] + 0.5 * Ts,))
    assert residual_load_rate(run, rows, d0, 4, Ts) == pytest.approx(np.max(np.abs(d)), rel=1e-9)


def test_a_schedule_that_does_not_certify_is_dropped_before_the_lmi_design():
    """On the SUV example the loaded gains (3e4) share no P with a small enough rho (0.53 > 0.37): synthesize keeps
    the Kalman design with one steady gain and says so, instead of falling back to the noisy LMI design."""
    doc = synthesize(load_params(SUV), load_spec()).document
    est = doc["estimation"]["discrete"]
    assert est["method"] == "kalman" and est["rho"] <= est["rho_required"]
    assert "tyre-load schedule" in est["note"] and "0.5288" in est["note"]
    assert "G_loaded" not in doc["modes"]["positive_contact"]["estimation_discrete"]
    assert "load_schedule_N_m" not in doc["runtime"]
    assert all(r.holds for r in check_gain_file(doc))
