"""Every runtime step in the dwell-time certificate: the impact reset and the back-dated re-run (discrete), the
plant's T_hs jump in Prop. 1's Z0, and the window growth on the stay noise of Z.

The brute force here is independent of :mod:`hybridcert.certificates.bounds`' cycle functions: it multiplies the
runtime's own per-sample matrices (the packed estimators of :func:`hybridcert.observer.packed.pack`) along a cycle
and takes the spectral norm in P.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from hybridcert.certificates import bounds
from hybridcert.certificates.check import check_detection_delay, check_gain_file, check_record
from hybridcert.observer.packed import pack
from hybridcert.observer.runtime import HybridStateObserver, ObserverOptions
from tests.support import default_gain_dict, default_gain_document

BRUTE_RTOL = 1e-9
"""Relative agreement of the certified impact-cycle contraction with the brute-force product (rounding only)."""


def _dwell(doc, time: str = "discrete"):
    return next(r for r in doc.certificates if r.id == f"dwell_time/{time}")


def _p_norm(P: np.ndarray):
    w, V = np.linalg.eigh(P)
    Ph, Pih = (V * np.sqrt(w)) @ V.T, (V / np.sqrt(w)) @ V.T
    return lambda M: float(np.linalg.norm(Ph @ M @ Pih, 2))


def _runtime_impact_cycle(doc) -> tuple[float, float]:
    """(brute-force worst cycle contraction with the impact reset and re-run, the impact reset's mu), from the
    runtime's packed matrices: ``T_hs^ := c (omega_m^ / i - omega_w^)`` as the runtime computes it, then the contact
    estimator's entry schedule and steady gains (each vertex: free-rolling and loaded) over the stay, for every
    re-run length 0..b and every traverse window of 0..Delta/T_s samples before it."""
    packed = pack(doc, ObserverOptions())
    n = packed.n_x
    P = np.asarray(_dwell(doc).data["P"], dtype=float)
    norm = _p_norm(P)
    R = np.eye(n)
    R[packed.i_T_hs, :] = 0.0  # the runtime's _impact_torque, as a row
    R[packed.i_T_hs, packed.i_omega_m] = packed.impact_c * packed.omega_m_per_gear_scale
    R[packed.i_T_hs, packed.i_omega_w] = -packed.impact_c * packed.omega_w_scale
    spec = doc.spec
    Ts = doc.sample_time_s
    n_right = round(spec.min_dwell_s / Ts) - round(spec.detection_delay_s / Ts)
    n_delta = round(spec.detection_delay_s / Ts)
    window = [packed.Me["traverse"][:, :n]] + ([packed.Me_loaded["traverse"][:, :n]] if packed.Me_loaded else [])
    worst = 0.0
    for mode in ("positive_contact", "negative_contact"):
        entry = [M[:, :n] for M in packed.Me_entry[mode]]
        steady = [packed.Me[mode][:, :n]] + ([packed.Me_loaded[mode][:, :n]] if packed.Me_loaded else [])
        for beta in range(packed.impact_backdate_samples + 1):
            k = n_right + beta - len(entry)
            for tail in itertools.product(steady, repeat=k):
                stay = np.eye(n)
                for M in [*entry, *tail]:
                    stay = M @ stay
                for m in range(n_delta - beta + 1):
                    for T in window:
                        worst = max(worst, norm(stay @ R @ np.linalg.matrix_power(T, m)))
    mu = norm(R) ** 2
    return worst, mu


def test_impact_cycle_contraction_is_the_brute_force_product():
    doc = default_gain_document()
    rec = _dwell(doc)
    brute, mu = _runtime_impact_cycle(doc)
    g = rec.data["window_growth"]
    assert rec.data["impact_backdate_samples"] == 1 and rec.data["impact_shaft_torque"] is True
    assert g == pytest.approx(1.0, rel=1e-12)  # discrete: the window never grows, so the product is exact
    assert g * rec.data["impact_contract"] == pytest.approx(brute, rel=BRUTE_RTOL)
    assert rec.data["impact_mu"] == pytest.approx(mu, rel=BRUTE_RTOL)
    assert mu > 1.1  # the reset is expansive in P (1.18 on the default design)
    plain = math.sqrt(rec.data["mu"]) * rec.data["entry_contract"] * g
    assert rec.lhs == pytest.approx(max(plain, brute), rel=BRUTE_RTOL)
    assert doc.estimation["discrete"].rho == pytest.approx(rec.lhs, rel=1e-12)
    assert rec.lhs <= rec.data["rho_required"]  # the default design still meets the requirement


def test_check_recomputes_the_impact_cycle_from_the_runtime_constants():
    d = default_gain_dict()
    assert not [r.id for r in check_gain_file(d) if not r.holds]
    d["runtime"]["impact_backdate_samples"] = 3  # a runtime the record was not computed for
    failed = [f"{r.id}: {r.note}" for r in check_gain_file(d) if not r.holds]
    assert any("dwell_time/discrete" in f and "impact_backdate_samples" in f for f in failed), failed


def test_runtime_options_other_than_the_files_are_an_assumption_not_met():
    doc = default_gain_document()
    assert pack(doc, ObserverOptions()).runtime_options_differ == ()
    same = [r for r in check_gain_file(doc, runtime_options=ObserverOptions(impact_backdate_samples=1))
            if r.id == "runtime_consistency/options"]
    assert same and same[0].holds
    other = ObserverOptions(impact_backdate_samples=3, impact_shaft_torque=False)
    packed = pack(doc, other)
    assert packed.impact_backdate_samples == 3 and not packed.impact_shaft_torque
    result = next(r for r in check_gain_file(doc, runtime_options=HybridStateObserver(packed).packed)
                  if r.id == "runtime_consistency/options")
    assert not result.holds
    assert "impact_backdate_samples: 1 -> 3" in result.note and "impact_shaft_torque: True -> False" in result.note


def _delay_data(doc, rid):
    rec = next(r for r in doc.certificates if r.id == rid)
    return dict(rec.data, time=rec.time)


@pytest.mark.parametrize("time", ["continuous", "discrete"])
def test_z0_contains_the_plants_jump_at_contact_entry(time):
    doc = default_gain_document()
    data = _delay_data(doc, f"detection_delay/{time}/positive_contact")
    P = np.asarray(data["P"], dtype=float)
    jump = doc.spec.envelope["T_hs_jump_N_m"] / doc.scaling.states["T_hs_N_m"]
    i_hs = doc.state_index("T_hs_N_m")
    W = np.asarray(data["W"], dtype=float)
    J = bounds.ball_forcing_P_norm(P, W.T @ np.eye(W.shape[0])[:, [i_hs]], jump)
    assert data["jump_magnitude"] == jump and J > 0 and data["J_P"] == pytest.approx(J, rel=1e-12)
    mism = [{k: np.asarray(v, dtype=float) if k != "plant_mode" else v for k, v in m.items()}
            for m in data["mismatches"]]
    A, C, G = (np.asarray(data[k], dtype=float) for k in ("A", "C", "gain"))
    rate = data["rate_per_s"] if time == "continuous" else data["contraction"]
    W_P = bounds.noise_forcing_P_norm(P, G, data["noise_radius"], np.asarray(data["F"], dtype=float),
                                      data["load_rate_bound"])
    without = (bounds.mismatch_forcing_P_norm(P, mism) + W_P) * bounds.ultimate_factor(time, rate)
    assert data["Z0_P"] == pytest.approx(without + J, rel=1e-12)
    # check's lhs is the Prop. 1 bound with the jump: removing it (jump 0) lowers the lhs by the jump's share
    lhs, _, _ = check_detection_delay(data, 0.0)
    lhs0, _, _ = check_detection_delay(dict(data, jump_magnitude=0.0), 0.0)
    share = bounds.output_gain(C, P) * bounds.decay_factor(time, rate, data["delay_s"], data["sample_time_s"]) * J
    assert lhs - lhs0 == pytest.approx(share, rel=1e-6)
    del A
    # the traverse is entered continuously: no jump there
    trav = _delay_data(doc, f"detection_delay/{time}/traverse")
    assert trav["jump_magnitude"] == 0.0 and trav["J_P"] == 0.0


def test_continuous_z_multiplies_the_stay_noise_by_the_window_growth():
    doc = default_gain_document()
    rec = _dwell(doc, "continuous")
    D = rec.data
    g, mu, rho = D["window_growth"], D["mu"], rec.lhs
    assert g > 1.5  # 1.917 on the default design
    beta = D["rate_per_s"]
    Pis = bounds.spectral_norm(bounds.inv_sqrtm_psd(np.asarray(D["P"], dtype=float)))
    _, f = bounds.worst_window("continuous", [np.asarray(c["A_cl"], dtype=float) for c in D["closed_loops"]],
                               np.asarray(D["P"], dtype=float), D["delay_s"], D["sample_time_s"])
    stay = D["W_P"] / beta
    with_g = Pis * math.sqrt(mu) * (g * (D["J_P"] + stay) + (D["V_P"] + D["W_P"]) * f) / (1 - rho)
    without_g = Pis * math.sqrt(mu) * (g * D["J_P"] + stay + (D["V_P"] + D["W_P"]) * f) / (1 - rho)
    assert doc.estimation["continuous"].ultimate_bound == pytest.approx(with_g, rel=1e-9)
    assert with_g > without_g * (1 + 1e-3)
    # a record claiming the Z without g on the stay noise fails check
    claimed = dict(rec.to_dict() if hasattr(rec, "to_dict") else {"kind": rec.kind, "time": rec.time})
    claimed.update(kind=rec.kind, time=rec.time, data=dict(D, ultimate_bound=without_g), tolerance=rec.tolerance)
    assert not check_record(claimed).holds
