"""The T_hs error band (certificates/band.py) against independent recursions.

- the vertex enumeration is exact for lags up to the head (brute force over every blend sequence), and the modal
  block bound beyond it is never below a response on random blend sequences (continuous blends included);
- with one vertex the band is the closed-form l1 sum of the impulse response;
- the band of the default gain file holds for the error recursion of the runtime estimator itself, simulated over
  many cycles (stays of random length, worst-case-like noise and load rate, a loss of contact's window of any
  length forced by the contact law's torque, the wrong-mode window into contact with the mismatch, the plant's
  jump, the resets), and the entry boxes hold at every simulated entry;
- a band computed without the window's mismatch, or without the impact reset's forcing, is broken by that
  simulation (the plant's T_hs jump is not such a term: the mismatch's T_hs box covers it); the loss window's
  bound is attained to a good part by a worst sequence of the contact law's torque.
"""

from __future__ import annotations

import itertools
from dataclasses import replace

import numpy as np
import pytest

from hybridcert.certificates import band as B
from hybridcert.certificates.check import check_error_band
from tests.support import default_gain_document

RNG = np.random.default_rng(20261217)


def _stable(n: int, radius: float, rng: np.random.Generator) -> np.ndarray:
    M = rng.normal(size=(n, n))
    return radius * M / max(abs(np.linalg.eigvals(M)))


def _two_vertices(rng: np.random.Generator, n: int = 3) -> list[np.ndarray]:
    F0 = _stable(n, 0.8, rng)
    return [F0, F0 + 0.05 * rng.normal(size=(n, n))]


def test_head_is_exact_over_every_blend_sequence():
    """For L <= head the bound equals the largest |Pi X| w over the 2^L vertex sequences (brute force)."""
    rng = np.random.default_rng(1)
    V = _two_vertices(rng)
    poly = B.SteadyPolytope.build(V, n_psi=64, block=8)
    X = rng.normal(size=(3, 2))
    w = np.array([0.7, 1.3])
    head = 6
    R, _ = poly.lag_bounds([X], w, 10, head=head)
    for L in range(head + 1):
        brute = np.zeros(3)
        for seq in itertools.product(range(2), repeat=L):
            P = np.eye(3)
            for v in seq:
                P = V[v] @ P
            brute = np.maximum(brute, np.abs(P @ X) @ w)
        np.testing.assert_allclose(R[L], brute, rtol=1e-12, atol=1e-15)


def test_tail_bounds_random_blend_sequences():
    """Beyond the head, and summed beyond the table, the bound is never below a response on random blends."""
    rng = np.random.default_rng(2)
    for _ in range(5):
        V = _two_vertices(rng)
        poly = B.SteadyPolytope.build(V, n_psi=256, block=8)
        X = rng.normal(size=(3, 1))
        w = np.array([1.0])
        n_lags = 40
        R, tail = poly.lag_bounds([X], w, n_lags, head=5)
        for _ in range(100):
            lam = rng.uniform(size=n_lags + 200)
            v = X[:, 0].copy()
            resp = []
            for k in range(n_lags + 200):
                resp.append(np.abs(v))
                v = ((1 - lam[k]) * V[0] + lam[k] * V[1]) @ v
            resp = np.array(resp)
            assert np.all(resp[:n_lags] <= R + 1e-12)
            assert np.all(resp[n_lags:].sum(axis=0) <= tail + 1e-12)


def test_single_vertex_is_the_l1_norm_of_the_impulse_response():
    rng = np.random.default_rng(3)
    F = _stable(4, 0.9, rng)
    G = rng.normal(size=(4, 2))
    w = np.array([0.5, 2.0])
    poly = B.SteadyPolytope.build([F], n_psi=64, block=16)
    R, tail = poly.lag_bounds([G], w, 300)
    P, exact = np.eye(4), []
    for _ in range(2000):
        exact.append(np.abs(P @ G) @ w)
        P = F @ P
    exact = np.array(exact)
    np.testing.assert_allclose(R, exact[:300], rtol=1e-10, atol=1e-14)
    assert np.all(exact[300:].sum(axis=0) <= tail + 1e-15)
    assert np.all(tail <= 10 * exact[300:].sum(axis=0) + 1e-12)  # and not far above it


def test_a_non_contracting_block_is_refused():
    with pytest.raises(B.BandError, match="does not contract"):
        B.SteadyPolytope.build([np.array([[1.01, 0.0], [0.0, 0.5]])], n_psi=40, block=8)


# ---------------------------------------------------------------------------------------------------------------
# the default gain file's band against the runtime estimator's own error recursion


@pytest.fixture(scope="module")
def inputs() -> B.BandInputs:
    return B.band_inputs(default_gain_document())


@pytest.fixture(scope="module")
def band(inputs) -> B.ErrorBand:
    return B.error_band(inputs)


def _closed(mode: B.ModeSystem, age: int, lam: float) -> tuple[np.ndarray, np.ndarray]:
    if age < len(mode.G_entry):
        G = mode.G_entry[age]
    elif mode.G_loaded is None:
        G = mode.G
    else:
        G = (1 - lam) * mode.G + lam * mode.G_loaded
    return mode.A - G @ mode.C, G


def _extreme(bound: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A point of the box: mostly its corners (the worst case of an l1 bound), sometimes inside."""
    signs = rng.choice([-1.0, 1.0], size=bound.shape)
    scale = np.where(rng.uniform(size=bound.shape) < 0.85, 1.0, rng.uniform(size=bound.shape))
    return signs * scale * bound


def _window_steps(A: np.ndarray, column: np.ndarray, Ts: float, pieces: int) -> np.ndarray:
    """``(pieces, n)``: the exact forcing per unit torque held on each sub-interval of a sample,
    ``int e^(A (T - t)) column dt = (e^(A (T - a)) - e^(A (T - b))) A^-1 column`` over ``[a, b]``, by the augmented
    exponential (independent of the band's midpoint directions and their box)."""
    from scipy.linalg import expm

    n = A.shape[0]
    h = Ts / pieces
    aug = np.zeros((n + 1, n + 1))
    aug[:n, :n], aug[:n, n] = A, column
    piece = expm(aug * h)  # [e^(A h), int_0^h e^(A t) dt column]
    out = []
    for j in range(pieces):
        out.append(expm(A * (Ts - (j + 1) * h)) @ piece[:n, n])
    return np.array(out)


def _simulate_cycles(inp: B.BandInputs, eb: B.ErrorBand, rng: np.random.Generator, cycles: int,
                     loss_steps: np.ndarray, entry_steps: np.ndarray) -> tuple[float, float]:
    """The error recursion of the runtime estimator over ``cycles`` stays; returns the worst ratios
    ``|e_T_hs| / band`` over the samples (in a window, against what the runtime outputs there) and ``|e| / entry
    box`` over the entries.

    Each window lasts 0 to 200 samples, the observer's stay going on: leaving contact, the plant's state with T_hs
    replaced by ``s`` (the contact law's torque at its motion) follows the contact model forced by ``-A_c e_hs
    s(t)``, and ``T_hs^ = s - e_v,hs`` (the plant's T_hs is 0), which must stay within the band plus the loss
    margin (the latch that keeps ``|T_hs^|`` in the band); entering contact, the plant's state with T_hs replaced by
    0 follows the traverse model forced by ``g T_hs(t)``, and the error ``e_w,hs + T_hs`` must stay within the
    traverse window's band. ``s`` and ``T_hs`` are held on each sub-interval of ``loss_steps`` and ``entry_steps``
    (the exact forcing per unit torque) at a random value within the envelope's torque bounds."""
    i_hs = inp.i_T_hs
    S_hs = inp.S_x[i_hs]
    label = "positive_contact"
    e = _extreme(inp.start_box, rng)
    worst_band, worst_box = 0.0, 0.0
    first = True
    for _ in range(cycles):
        mode = inp.modes[label]
        box = np.asarray(eb.entry_box[label])
        if not first:
            worst_box = max(worst_box, float(np.max(np.abs(e) / np.where(box > 0, box, np.inf))))
        first = False
        stay = int(rng.integers(inp.right_samples, inp.right_samples + 120))
        table = eb.band_N_m[label]
        lam = float(rng.uniform())
        for age in range(stay):
            b = table[min(age, len(table) - 1)]
            if label != "traverse":
                worst_band = max(worst_band, abs(e[i_hs]) * S_hs / b)
            if rng.uniform() < 0.1:
                lam = float(rng.choice([0.0, 1.0, rng.uniform()]))
            F, G = _closed(mode, age, lam)
            v = _extreme(inp.n_bar, rng)
            d = _extreme(np.array([inp.d_bar]), rng)[0]
            e = F @ e - G @ v + mode.f * d
        nxt = "traverse" if label != "traverse" else str(rng.choice(B.CONTACT_LABELS))
        # the window, of any length: e is e_v here (the plant's state with T_hs := what the observer's model has)
        steps, torque = (loss_steps, inp.loss_torque) if nxt == "traverse" else (entry_steps, inp.entry_torque)
        last = 0.0
        for w in range(int(rng.integers(0, 201))):
            pieces = _extreme(np.full(steps.shape[0], torque), rng)
            last = float(pieces[-1])
            F, G = _closed(mode, 10**6, lam)
            e = F @ e - G @ _extreme(inp.n_bar, rng) + mode.f * _extreme(np.array([inp.d_bar]), rng)[0] \
                + steps.T @ pieces
            if nxt == "traverse":
                b = table[min(stay + w, len(table) - 1)]
                worst_band = max(worst_band, abs(last - e[i_hs]) * S_hs / (b + eb.loss_margin_N_m))
            else:
                worst_band = max(worst_band, abs(e[i_hs] + last) * S_hs / max(eb.traverse_window_N_m, 1e-300))
        # the observer's switch and its reset
        if nxt == "traverse":
            e[i_hs] = 0.0  # T_hs^ := 0, and the plant's T_hs is 0 in the gap
        else:
            e[i_hs] += last  # the error itself: the plant's T_hs beyond e_w
            if rng.uniform() < 0.5:  # the impact's evidence: T_hs^ := c (omega_m^ / i - omega_w^)
                e = inp.R_impact @ e
                e[i_hs] += rng.choice([-1.0, 1.0]) * inp.impact_forcing
        label = nxt
    return worst_band, worst_box


@pytest.fixture(scope="module")
def loss_steps(inputs) -> np.ndarray:
    from hybridcert.certificates.check import scaled_models

    A_c = scaled_models(default_gain_document())["positive_contact"]["continuous"]["A"]
    return _window_steps(A_c, -A_c[:, inputs.i_T_hs], default_gain_document().sample_time_s, 16)


@pytest.fixture(scope="module")
def entry_steps(inputs) -> np.ndarray:
    from hybridcert.certificates.check import scaled_models

    models = scaled_models(default_gain_document())
    A_c, A_t = models["positive_contact"]["continuous"]["A"], models["traverse"]["continuous"]["A"]
    g = A_c[:, inputs.i_T_hs].copy()
    g[inputs.i_T_hs] = 0.0
    return _window_steps(A_t, g, default_gain_document().sample_time_s, 16)


def test_band_holds_on_the_runtime_error_recursion(inputs, band, loss_steps, entry_steps):
    """From the start-up box, and from a zero start (so that the cycles' own terms decide the boxes): every
    simulated sample within the band (in a window, within what the runtime outputs there) and every entry within
    its box, and the simulated worst case reaches a good part of the bound (it is not vacuous)."""
    worst_band, worst_box = _simulate_cycles(inputs, band, np.random.default_rng(5), 60, loss_steps, entry_steps)
    assert worst_band <= 1.0 and worst_box <= 1.0
    zero = replace(inputs, start_box=np.zeros_like(inputs.start_box))
    for seed in (6, 7):
        worst_band, worst_box = _simulate_cycles(zero, B.error_band(zero), np.random.default_rng(seed), 40,
                                                 loss_steps, entry_steps)
        assert 0.4 < worst_band <= 1.0 and 0.4 < worst_box <= 1.0


def test_the_loss_forcing_directions_sum_to_the_held_forcing(inputs, loss_steps):
    """The band's midpoint directions of the loss forcing against the exact sub-interval integrals: they sum to
    the same ``-(Phi_c - I) e_hs`` (a constant s), and each differs from its exact integral by less than the
    box the band adds for it."""
    dirs, box = inputs.loss_forcing["positive_contact"]
    Phi = inputs.modes["positive_contact"].plant_A
    n = Phi.shape[0]
    held = -(Phi - np.eye(n))[:, inputs.i_T_hs]
    assert np.allclose(loss_steps.sum(axis=0), held, rtol=0, atol=1e-12)
    assert np.allclose(dirs.sum(axis=1), held, rtol=1e-4, atol=1e-9)
    assert np.all(np.abs(dirs.T - loss_steps).sum(axis=0) <= box + 1e-15)


def test_the_loss_window_bound_holds_and_is_attained_by_a_worst_torque_sequence(inputs, band, loss_steps):
    """The loss window's T_hs response to the contact law's torque, for one steady gain and the worst signs of ``s``
    (held per sample) over 300 samples, by the exact sub-interval forcing: below the band's bound, and a good part
    of it (the bound covers every blend sequence, this is one); the runtime's loss margin is that bound plus the
    torque itself, and a band without the torque has none."""
    c = inputs.modes["positive_contact"]
    i = inputs.i_T_hs
    S_hs = inputs.S_x[i]
    step = loss_steps.sum(axis=0)
    F = c.A - c.G @ c.C
    N = 300
    responses = []
    z = step.copy()
    for _ in range(N):
        responses.append(z[i])
        z = F @ z
    achieved = inputs.loss_torque * float(np.sum(np.abs(responses))) * S_hs
    poly = B.SteadyPolytope.build(c.steady_vertices, n_psi=B.TABLE_SAMPLES_MAX + 2 * B.BLOCK_SAMPLES)
    bound = B.torque_window_bounds(c, poly, i, inputs.loss_torque,
                                   inputs.loss_forcing["positive_contact"], B.WINDOW_LAGS).mismatch[i] * S_hs
    assert 0.25 * bound < achieved <= bound
    assert band.loss_margin_N_m == pytest.approx(bound + inputs.loss_torque * S_hs, rel=1e-9)
    assert B.error_band(replace(inputs, loss_torque=0.0)).loss_margin_N_m == 0.0


@pytest.mark.parametrize("mutant", ["no entry forcing", "no impact forcing"])
def test_a_band_without_a_term_is_broken_by_the_recursion(inputs, loss_steps, entry_steps, mutant):
    """Mutants of the band's inputs that drop a forcing the runtime meets: the simulated recursion exceeds them."""
    zero = replace(inputs, start_box=np.zeros_like(inputs.start_box))
    changed = {"no entry forcing": replace(zero, entry_torque=0.0),
               "no impact forcing": replace(zero, impact_forcing=0.0)}[mutant]
    worst = max(max(_simulate_cycles(zero, B.error_band(changed), np.random.default_rng(seed), 40, loss_steps,
                                     entry_steps))
                for seed in (6, 7))
    assert worst > 1.05


def test_the_band_is_what_the_gain_file_stores_and_check_holds_it():
    doc = default_gain_document()
    stored = doc.error_band
    rebuilt = B.error_band_data(doc)
    assert stored.to_dict() == rebuilt.to_dict()
    assert check_error_band(doc).holds
    lowered = {k: tuple(v) for k, v in stored.band_N_m.items()}
    lowered["positive_contact"] = (lowered["positive_contact"][0] * 0.5, *lowered["positive_contact"][1:])
    bad = replace(doc, error_band=replace(stored, band_N_m=lowered))
    result = check_error_band(bad)
    assert not result.holds and "error_band.band_N_m.positive_contact" in result.note


def test_check_fails_a_removed_band_that_could_be_certified():
    """The section removed from the default file: rebuilt, a band is certified, and check names that it is gone."""
    result = check_error_band(replace(default_gain_document(), error_band=None))
    assert not result.holds and (result.lhs, result.rhs) == (1.0, 0.0)
    assert result.note.startswith("error_band: missing, although a band can be certified for this gain file")
    assert "removed from it or never written" in result.note


@pytest.mark.parametrize("stored", [False, True])
def test_check_names_why_a_band_is_not_certified(monkeypatch, stored):
    """A rebuild that raises: the reason in the note, red whether or not the file holds a band."""
    def refuse(doc):
        raise B.BandError("the entry boxes are not invariant under one cycle")

    doc = default_gain_document()
    monkeypatch.setattr(B, "error_band_data", refuse)
    result = check_error_band(doc if stored else replace(doc, error_band=None))
    assert not result.holds and (result.lhs, result.rhs) == (1.0, 0.0)
    outputs = "the stored band is not certified" if stored else "the runtime outputs no band"
    assert result.note == ("error_band: not certified for this gain file: the entry boxes are not invariant under "
                           f"one cycle ({outputs})")


def test_default_band_figures(band):
    """The default gain file's band: the entry and steady values, the window, and the additive terms."""
    contact = band.band_N_m["positive_contact"]
    assert band.band_N_m["negative_contact"] == contact
    assert 150.0 < contact[-1] < 250.0  # the steady band: noise and load-rate terms
    assert contact[-1] == pytest.approx(band.terms_N_m["noise"]["contact_steady"]
                                        + band.terms_N_m["load_rate"]["contact_steady"]
                                        + band.terms_N_m["mismatch"]["contact_steady"]
                                        + band.terms_N_m["impact"]["contact_steady"], rel=0.02)
    assert max(band.band_N_m["traverse"]) < 1e-3  # T_hs = 0 in the gap, T_hs^ := 0
    assert 100.0 < band.traverse_window_N_m < 600.0
    assert all(r < 1.0 for r in band.block_radius.values())


def test_the_parameter_term_makes_a_robust_band_above_the_nominal_one(inputs, band):
    """A plant parameter error injected at every sample (a box on the error's rate of each state) gives a robust
    band beside the nominal one: the nominal tables unchanged, the robust ones larger by the parameter term, which
    is the robust band's only new source; an injection of zero gives the nominal band again."""
    def with_param(h: np.ndarray) -> B.BandInputs:
        modes = {k: replace(m, param_items=(((np.eye(len(inputs.S_x)),), h),)) for k, m in inputs.modes.items()}
        return replace(inputs, modes=modes)

    h = np.array([0.1, 0.5, 0.5, 0.2, 2.0])
    eb = B.error_band(with_param(h))
    assert eb.band_N_m == band.band_N_m  # the nominal band ignores the parameter term
    robust = eb.robust
    contact, nominal = robust["band_N_m"]["positive_contact"], band.band_N_m["positive_contact"]
    assert all(r >= n for r, n in zip(contact, nominal, strict=True)) and contact[-1] > nominal[-1] * 1.01
    terms = robust["terms_N_m"]
    assert terms["parameter"]["contact_steady"] > 0
    total = sum(terms[t]["contact_steady"] for t in B.TERMS)
    assert contact[-1] == pytest.approx(total, rel=0.02)  # additive, as the nominal terms are
    zero = B.error_band(with_param(np.zeros_like(h))).robust
    assert zero["band_N_m"] == band.band_N_m


# ---------------------------------------------------------------------------------------------------------------
# the margin before the invariance check


def _synthetic_cycle() -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Two branches ``e+ = A_r e + w``, ``|w| <= c_r``, on boxes ``{"x": 2 entries, "y": 1}`` stacked: entry 0
    forced and slow, entry 1 fed by it with gain 3 (its row of ``|A_0|`` sums to 3.1), entry 2 fed by both."""
    A = [np.array([[0.1, 0.0, 0.0], [3.0, -0.1, 0.0], [0.2, 0.1, 0.3]]),
         np.array([[-0.05, 0.02, 0.0], [1.0, 0.2, 0.0], [0.0, -0.3, 0.2]])]
    c = [np.array([1.0, 0.01, 0.0]), np.array([0.5, 0.0, 0.02])]
    return A, c


def _stacked(b: dict[str, np.ndarray]) -> np.ndarray:
    return np.concatenate([b["x"], b["y"]])


def _boxes(x: np.ndarray) -> dict[str, np.ndarray]:
    return {"x": x[:2], "y": x[2:]}


def test_the_shaped_margin_certifies_where_the_uniform_one_fails():
    """A cycle whose gain into one entry exceeds 1 (3.1) while it contracts: the uniform margin grows past that
    entry's own under one cycle, the shaped one does not; the boxes returned are invariant for the error dynamics
    themselves (every corner of the box, every branch, every corner of the forcing: the worst case of a convex
    function), not only for the box map."""
    A, c = _synthetic_cycle()

    def cycle(b):
        x = _stacked(b)
        return _boxes(np.maximum.reduce([np.abs(Ar) @ x + cr for Ar, cr in zip(A, c, strict=True)]))

    def linear(b):
        x = _stacked(b)
        return _boxes(np.maximum.reduce([np.abs(Ar) @ x for Ar in A]))

    np.testing.assert_array_equal(B.cycle_matrix(linear, _boxes(np.zeros(3))), np.maximum(*map(np.abs, A)))
    settled, _ = B.settle(cycle, cycle(_boxes(np.zeros(3))))
    assert not B.is_invariant(cycle, B.uniform_margin(settled))
    boxes = B.invariant_boxes(cycle, linear, settled)
    shaped = B.shaped_margin(linear, settled)
    assert all(np.array_equal(boxes[k], shaped[k]) for k in boxes)
    assert np.all(_stacked(boxes) >= _stacked(B.uniform_margin(settled)))
    bound = _stacked(boxes)
    for signs in itertools.product([-1.0, 1.0], repeat=3):
        e = np.array(signs) * bound
        for Ar, cr in zip(A, c, strict=True):
            for w_signs in itertools.product([-1.0, 1.0], repeat=3):
                assert np.all(np.abs(Ar @ e + np.array(w_signs) * cr) <= bound)
    # and the margin is small: 1e-9 of the largest entry times v = (I - M)^-1 1
    np.testing.assert_allclose(bound, _stacked(settled), rtol=1e-7)


def test_no_margin_shape_without_a_contracting_linear_bound():
    with pytest.raises(B.BandError, match=r"not invariant under one cycle.*does not contract"):
        B.margin_shape(np.array([[0.5, 0.6], [0.6, 0.5]]))
    v = B.margin_shape(np.array([[0.1, 0.0], [3.0, 0.1]]))
    np.testing.assert_allclose(v, [1 / 0.9, (1 + 3 / 0.9) / 0.9])


def test_boxes_that_no_margin_makes_invariant_are_refused():
    """Boxes below the fixed point (not settled): neither margin passes the check, which stays the certificate."""
    A, c = _synthetic_cycle()

    def cycle(b):
        return _boxes(np.abs(A[0]) @ _stacked(b) + c[0])

    def linear(b):
        return _boxes(np.abs(A[0]) @ _stacked(b))

    with pytest.raises(B.BandError, match=r"^the entry boxes are not invariant under one cycle$"):
        B.invariant_boxes(cycle, linear, _boxes(np.array([1.0, 3.0, 1.0])))


def test_the_default_band_keeps_the_uniform_margin_bit_for_bit(monkeypatch):
    """The default file's band, rebuilt with the shaped margin forbidden, is the stored section exactly: every
    fixed point of it (the band's, each term's) passes with the uniform margin."""
    def forbid(linear, b):
        raise AssertionError("the shaped margin was used")

    monkeypatch.setattr(B, "shaped_margin", forbid)
    monkeypatch.setattr(B, "_CACHE", {})
    doc = default_gain_document()
    assert B.error_band_data(doc).to_dict() == doc.error_band.to_dict()


@pytest.mark.slow
def test_the_undamped_van_gets_a_band_that_check_holds(tmp_path, monkeypatch):
    """The held-out van (one undamped shaft, its box gain 3.58): synthesize --params writes a band, with the
    shaped margin (the uniform one is refused), and check holds it."""
    import subprocess
    import sys
    from pathlib import Path

    from hybridcert.observer.gainfile import read_gain_document

    car = Path(__file__).resolve().parents[2] / "examples" / "cars" / "van_undamped_single_shaft.yaml"
    gains = tmp_path / "van.yaml"
    res = subprocess.run([sys.executable, "-m", "hybridcert", "synthesize", "--params", str(car), "-o", str(gains)],
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    assert "warning: error band" not in res.stderr, res.stderr
    doc = read_gain_document(gains)
    assert doc.error_band is not None
    assert check_error_band(doc).holds
    contact = doc.error_band.band_N_m["positive_contact"]
    assert max(contact) == pytest.approx(1715.0, rel=0.01)
    assert contact[-1] == pytest.approx(155.2, rel=0.01)
    assert doc.error_band.traverse_window_N_m == pytest.approx(150.0, rel=0.01)  # the window torque bound
    monkeypatch.setattr(B, "shaped_margin", lambda linear, b: B.uniform_margin(b))
    monkeypatch.setattr(B, "_CACHE", {})
    with pytest.raises(B.BandError, match="not invariant under one cycle"):
        B.error_band_data(doc)


def test_the_nonnegative_exponential_bound_against_scipy():
    """The band's numpy-only upper bound on ``e^M`` for ``M >= 0`` (check runs without scipy): never below scipy's
    value and at most 1e-9 above it, over norms from 0.01 to 30."""
    from scipy.linalg import expm

    rng = np.random.default_rng(3)
    for scale in (0.01, 0.3, 1.0, 3.0, 30.0):
        for _ in range(10):
            N = np.abs(rng.normal(size=(5, 5)) * scale)
            ratio = B.expm_nonnegative_upper(N) / expm(N)
            assert 1.0 <= ratio.min() and ratio.max() <= 1.0 + 1e-9
