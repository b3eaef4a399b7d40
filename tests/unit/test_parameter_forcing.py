"""The forcing of a plant inside the parameter box on the nominal estimator's error (certificates/parameter_forcing).

- the five channels are exact: for random plants in the box and random states and inputs, the directions times
  the scalars (computed from the plant's own accelerations) sum to ``(A_th - A0) x + B_th u_plant - B0 u_observer``
  of the closed-form models, in contact and in the traverse;
- each scalar, with the inputs the runtime holds over a sample moving within their rates, is within its amplitude
  whenever the quantities it is made of are within the envelope, and the amplitudes are reached to a good part;
- the coefficients' deviations equal the brute force over every corner of the box and bound random interior points;
- a channel's per-sample injection bounds the exact integral of ``e^(A0 (T - t)) direction s(t)`` for arbitrary
  ``|s(t)| <= amplitude`` (fine quadrature);
- the robust band of the default gain file is above the nominal one by its parameter term, and check rebuilds it.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from hybridcert.certificates import band as B
from hybridcert.certificates import parameter_box as PB
from hybridcert.certificates import parameter_forcing as PF
from hybridcert.certificates.closed_form import brake_gain, observer_mode_matrices
from tests.support import default_gain_document

STATES = ("T_m_N_m", "omega_m_rad_s", "omega_w_rad_s", "T_hs_N_m", "T_load_N_m")


@pytest.fixture(scope="module")
def doc():
    return default_gain_document()


@pytest.fixture(scope="module")
def setup(doc):
    params = doc.parameters.to_dict()
    box = PB.stored_box(doc)
    env = dict(doc.spec.envelope)
    forcing = PF.channel_forcing(params, box, env, doc.spec.tyre_speed_m_s, STATES, PB.MODE_LABELS,
                                 doc.sample_time_s)
    return params, box, env, forcing


def _random_plant(params, box, rng):
    return PF._with(params, {b.name: rng.uniform(b.lower, b.upper) for b in box})


def _scalars(p0, p, x, T_ref, T_hb_plant, speed, contact):
    """The channels' scalars from the module docstring's table, with the plant's own accelerations."""
    c0, c = PF.coefficients(p0, speed), PF.coefficients(p, speed)
    i = p0["driveline"]["gear_ratio"]
    T_m, w_m, w_w, T_hs, T_load = x
    T_hb_obs = c0["brake_gain"] / c["brake_gain"] * T_hb_plant
    a_m = (T_m - c["b_m"] * w_m - c["shaft_ratio"] * T_hs) / c["J_m"]
    a_w = (T_hs - c["b_w"] * w_w - T_load - T_hb_plant) / c["J_w"]
    return {
        "motor_lag": (c["inv_tau"] - c0["inv_tau"]) * (T_ref - T_m),
        "motor": (1 - c["J_m"] / c0["J_m"]) * a_m + ((c0["b_m"] - c["b_m"]) * w_m
                                                      + (c0["shaft_ratio"] - c["shaft_ratio"]) * T_hs) / c0["J_m"],
        "wheel": (1 - c["J_w"] / c0["J_w"]) * a_w + ((c0["b_w"] - c["b_w"]) * w_w + (T_hb_obs - T_hb_plant))
        / c0["J_w"],
        "shaft": ((c["k"] - c0["k"]) * (w_m / i - w_w) + (c["c"] - c0["c"]) * (a_m / i - a_w)) if contact else 0.0,
        "tyre": (c["slip_damping"] - c0["slip_damping"]) * a_w - (c["relaxation"] - c0["relaxation"]) * T_load,
    }, T_hb_obs, a_m, a_w


@pytest.mark.parametrize("load_model", ["tyre", "constant"])
@pytest.mark.parametrize("mode", PB.MODE_LABELS)
def test_the_channels_sum_to_the_models_mismatch(setup, mode, load_model):
    params, box, env, _ = setup
    rng = np.random.default_rng(7)
    speed = default_gain_document().spec.tyre_speed_m_s if load_model == "tyre" else None
    forcing = PF.channel_forcing(params, box, env, speed, STATES, PB.MODE_LABELS, 1e-3)
    M0 = observer_mode_matrices(params, speed)[mode]
    contact = mode != "traverse"
    worst = 0.0
    for _ in range(200):
        p = _random_plant(params, box, rng)
        M = observer_mode_matrices(p, speed)[mode]
        x = rng.normal(size=5) * np.array([100.0, 500.0, 60.0, 400.0, 800.0])
        if not contact:
            x[3] = 0.0  # T_hs = 0 in the gap
        T_ref, T_hb = rng.normal() * 100.0, abs(rng.normal()) * 1000.0
        s, _, _, _ = _scalars(params, p, x, T_ref, T_hb, speed, contact)
        # the observer's brake torque is the file's brake gain times the measured pressure
        T_hb_obs = brake_gain(params) * T_hb / brake_gain(p)
        exact = (M["A"] - M0["A"]) @ x + M["B"] @ np.array([T_ref, T_hb]) - M0["B"] @ np.array([T_ref, T_hb_obs])
        total = sum(forcing.directions[mode][k] * s[k] for k in PF.CHANNELS if forcing.directions[mode][k] is not None)
        scale = np.abs(M["A"]) @ np.abs(x) + np.abs(M["B"]) @ np.array([abs(T_ref), T_hb]) + 1.0
        worst = max(worst, float(np.max(np.abs(total - exact) / scale)))
    assert worst < 1e-12


def test_the_scalars_stay_within_their_amplitudes_inside_the_envelope(setup):
    params, box, env, forcing = setup
    rng = np.random.default_rng(11)
    speed = default_gain_document().spec.tyre_speed_m_s
    T = default_gain_document().sample_time_s
    i = params["driveline"]["gear_ratio"]
    reached = dict.fromkeys(PF.CHANNELS, 0.0)
    kept = 0
    corners = [PF._with(params, {b.name: (b.upper if bit else b.lower) for b, bit in zip(box, bits, strict=True)})
               for bits in itertools.product((0, 1), repeat=len(box))]
    for k in range(20000):
        p = corners[rng.integers(len(corners))] if k % 2 else _random_plant(params, box, rng)
        w_m = rng.uniform(-1, 1) * env["omega_m_rad_s"]
        x = np.array([rng.uniform(-1, 1) * env["T_m_N_m"], w_m,
                      w_m / i - rng.uniform(-1, 1) * env["twist_rate_rad_s"],
                      rng.uniform(-1, 1) * env["T_hs_N_m"], rng.uniform(-1, 1) * env["T_load_N_m"]])
        T_ref = x[0] + rng.uniform(-1, 1) * env["T_m_lag_N_m"]
        T_hb = rng.uniform(0, 1) * env["T_hb_N_m"]
        s, _, a_m, a_w = _scalars(params, p, x, T_ref, T_hb, speed, True)
        if abs(a_m) > env["motor_acceleration_rad_s2"] or abs(a_w) > env["wheel_acceleration_rad_s2"]:
            continue  # outside the envelope: not covered
        kept += 1
        # the inputs the runtime holds over the sample: the command and the pressure moved since its start
        c0 = PF.coefficients(params, speed)
        s["motor_lag"] += c0["inv_tau"] * rng.uniform(-1, 1) * env["T_m_ref_rate_N_m_per_s"] * T
        s["wheel"] += c0["brake_gain"] * rng.uniform(-1, 1) * env["p_FW_rate_Pa_per_s"] * T / c0["J_w"]
        for name in PF.CHANNELS:
            bound = forcing.amplitudes[name] - (forcing.deviations["load_rate_offset"] if name == "tyre" else 0.0)
            assert abs(s[name]) <= bound * (1 + 1e-12) + 1e-9, name
            reached[name] = max(reached[name], abs(s[name]) / bound)
    assert kept > 500
    # random draws reach a good part of each worst case (the amplitudes are not loose by construction)
    assert all(v > 0.3 for v in reached.values()), reached


def test_the_deviations_are_the_largest_over_every_corner(setup):
    params, box, _, forcing = setup
    speed = default_gain_document().spec.tyre_speed_m_s
    c0 = PF.coefficients(params, speed)
    brute = dict.fromkeys(PF.COEFFICIENTS, 0.0)
    for bits in itertools.product((0, 1), repeat=len(box)):
        c = PF.coefficients(PF._with(params, {b.name: (b.upper if bit else b.lower)
                                              for b, bit in zip(box, bits, strict=True)}), speed)
        for name in PF.COEFFICIENTS:
            brute[name] = max(brute[name], PF._deviation(name, c[name], c0[name]))
    for name in PF.COEFFICIENTS:
        assert forcing.deviations[name] == pytest.approx(brute[name], rel=1e-12, abs=1e-15), name
    rng = np.random.default_rng(3)
    for _ in range(300):
        c = PF.coefficients(_random_plant(params, box, rng), speed)
        for name in PF.COEFFICIENTS:
            assert PF._deviation(name, c[name], c0[name]) <= forcing.deviations[name] * (1 + 1e-12) + 1e-15
    assert forcing.deviations["J_m"] == pytest.approx(0.1)
    assert forcing.deviations["brake_gain"] == pytest.approx(1 / 0.9 - 1)  # pad friction -10 %
    assert brake_gain(params) > 0


def test_a_channels_injection_bounds_the_sampled_forcing(doc, setup):
    """``|int_0^T e^(A0 (T - t)) d s(t) dt|`` for piecewise-random ``|s| <= a`` within the directions and box
    (fine midpoint quadrature of the exact exponential), and attained to a good part by ``s = a sign``."""
    from hybridcert.certificates.check import scaled_models

    _, _, _, forcing = setup
    S_x = doc.S_x.diagonal() if doc.S_x.ndim == 2 else doc.S_x
    models = scaled_models(doc)
    A = models["positive_contact"]["continuous"]["A"]
    T = doc.sample_time_s
    items = PF.channel_items(forcing, "positive_contact", A, S_x, T)
    bound = sum(np.max([np.abs(X) @ w for X in Xs], axis=0) for Xs, w in items)
    rng = np.random.default_rng(5)
    fine = 400
    h = T / fine
    E = [B.bounds.expm(A * (T - (j + 0.5) * h)) for j in range(fine)]
    best = np.zeros(len(S_x))
    for trial in range(60):
        total = np.zeros(len(S_x))
        for name in PF.CHANNELS:
            d = forcing.directions["positive_contact"][name]
            a = forcing.amplitudes[name]
            if d is None:
                continue
            g = d / S_x
            if trial % 3 == 0:
                s = np.full(fine, a * rng.choice([-1.0, 1.0]))
            else:
                s = np.repeat(rng.uniform(-a, a, 8), fine // 8)
            total += sum(E[j] @ g * s[j] * h for j in range(fine))
        assert np.all(np.abs(total) <= bound * (1 + 1e-9)), (np.abs(total) / bound).max()
        best = np.maximum(best, np.abs(total) / bound)
    assert best[S_x.size - 2] > 0.3  # T_hs


def test_the_robust_band_adds_the_parameter_term_and_check_rebuilds_it(doc):
    eb = doc.error_band
    r = eb.robust
    assert r is not None and r["parameter_forcing"]["amplitudes"].keys() == set(PF.CHANNELS)
    nominal, robust = eb.band_N_m["positive_contact"], r["band_N_m"]["positive_contact"]
    assert len(robust) == len(nominal)
    assert all(b >= a for a, b in zip(nominal, robust, strict=True))
    terms = r["terms_N_m"]
    assert terms["parameter"]["contact_steady"] > 100.0
    assert robust[-1] == pytest.approx(sum(terms[t]["contact_steady"] for t in B.TERMS), rel=0.02)
    assert r["loss_margin_N_m"] == eb.loss_margin_N_m
    assert r["traverse_window_N_m"] >= eb.traverse_window_N_m
    from hybridcert.certificates.check import check_error_band

    assert check_error_band(doc).holds


@pytest.mark.parametrize("grid", [None, PF.DERIVATIVE_GRID])
def test_the_window_forcings_box_bounds_the_variation_inside_each_piece(doc, setup, grid):
    """``|e^(A (T - t)) g - e^(A (T - mid)) g| <= box / T`` on a fine grid of every sub-interval, for each channel's
    direction in the stiff contact model; the derivative grid's box is the tighter, the exponential one the looser."""
    from hybridcert.certificates.check import scaled_models

    _, _, _, forcing = setup
    S_x = np.diag(doc.S_x)
    A = scaled_models(doc)["positive_contact"]["continuous"]["A"]
    T, pieces = doc.sample_time_s, PF.PIECES
    h = T / pieces
    for name in PF.CHANNELS:
        g = forcing.directions["positive_contact"][name] / S_x
        dirs, box = B.window_forcing(A, g, T, pieces, grid)
        loose = B.window_forcing(A, g, T, pieces)[1]
        assert np.all(box <= loose * (1 + 1e-9))
        worst = np.zeros_like(box)
        for j in range(pieces):
            mid = B.bounds.expm(A * (T - (j + 0.5) * h)) @ g
            np.testing.assert_allclose(dirs[:, j], mid * h, rtol=1e-9, atol=1e-15)
            for t in np.linspace(j * h, (j + 1) * h, 41):
                worst = np.maximum(worst, np.abs(B.bounds.expm(A * (T - t)) @ g - mid))
        assert np.all(worst <= box / T + 1e-15), name
        if grid is not None:
            big = box > 1e-9 * box.max()
            assert np.all(worst[big] >= 0.5 * box[big] / T), name  # tight to a factor of 2
