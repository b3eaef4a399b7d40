"""Property tests of the certificate bounds: simulate the error recursion, compare with the certified number.

Each property draws a small random discrete-time system (2-4 states, 1-2 outputs), a gain that makes it stable by
construction, bounded noise ``||n|| <= n_bar`` and a bounded load rate ``|d| <= d_bar``, simulates

    e+ = (A - L C) e + L n + F d,        delta = C e + n

here, with plain numpy loops written for the test, and asserts that what it simulates never exceeds what
``certificates/bounds.py`` (or the ``hybridcert`` wrappers) certify:

- the residual noise floor (``residual_noise_floor``) for an error started at 0 (any error reachable by
  admissible forcing, the floor's invariant set), under random and worst-direction noise;
- Proposition 1 (``detection_delay_lhs``, ``detection_delay_bound``): from ``Delta`` samples after an entry with
  ``||e||_P <= Z0_P`` the residual stays below the bound (below sigma);
- the dwell-time certificate (``dwell_time_certificate``, ``dwell_time_bound`` with ``worst_window``,
  ``worst_entry_schedule_terms``, ``switching_gain_mu`` and the forcing norms, composed as ``hybridcert check``
  composes them): a switched system with stays of at least D samples, identification within Delta samples, the
  previous mode's observer running in that window, a mismatch forcing in the window, a jump at each plant switch,
  resets at each observer switch and an entry gain schedule after it. At every identification the P-norm obeys
  ``zeta_{k+1} <= rho zeta_k + per-cycle forcing``, and every sample of a run started at e = 0 is within Z.

The worst case is included: noise and load rate with the sign of the worst direction (exact l1 alignment for one
output, where the floor is reached to 1e-6), initial errors along the most amplified direction, and a greedy
adversary that pushes the P-norm up at every sample. ``make test`` runs a few examples of each; the ``slow``
twins run 200 or more.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from scipy.linalg import solve_discrete_are, solve_discrete_lyapunov

import hybridcert as hc
from hybridcert.certificates import bounds

FAST = settings(max_examples=12, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
SLOW = settings(max_examples=200, deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])

RTOL = 1e-9  # a bound is exceeded only when the simulated value is above bound * (1 + RTOL) + ATOL
ATOL = 1e-12
TS = 0.004  # sample time [s]: a value that is not a whole fraction of 1 in binary

# ---------------------------------------------------------------------------------------------- random systems


def _rng(seed: int) -> np.random.Generator:
    return np.random.default_rng(seed)


def _sqrt_pair(P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """P^1/2 and P^-1/2, computed here (not with the library's helpers)."""
    w, V = np.linalg.eigh(0.5 * (P + P.T))
    return (V * np.sqrt(w)) @ V.T, (V / np.sqrt(w)) @ V.T


def _pnorm(P: np.ndarray, e: np.ndarray) -> float:
    return float(math.sqrt(max(float(e @ P @ e), 0.0)))


def lqe_system(seed: int, n: int, p: int):
    """(A, C, L, P, F, r): A random (spectral radius 0.5-1.3), L the steady predictor gain of a discrete LQE
    (DARE of the dual), P from the discrete Lyapunov equation of A - LC, r the contraction it certifies.
    None when the draw is not usable (DARE fails, or r too close to 1 for a short simulation)."""
    rng = _rng(seed)
    A = rng.standard_normal((n, n))
    A *= rng.uniform(0.5, 1.3) / max(np.max(np.abs(np.linalg.eigvals(A))), 1e-9)
    C = rng.standard_normal((p, n))
    F = rng.standard_normal((n, 1))
    Q = np.diag(rng.uniform(0.5, 3.0, n))
    R = np.diag(rng.uniform(0.05, 1.0, p))
    try:
        X = solve_discrete_are(A.T, C.T, Q, R)
        L = A @ X @ C.T @ np.linalg.inv(C @ X @ C.T + R)
        Acl = A - L @ C
        P = solve_discrete_lyapunov(Acl.T, np.eye(n))
    except (np.linalg.LinAlgError, ValueError):
        return None
    P = 0.5 * (P + P.T)
    if not np.all(np.isfinite(P)) or np.min(np.linalg.eigvalsh(P)) <= 0 or np.linalg.cond(P) > 1e6:
        return None
    r = hc.certified_contraction_discrete(A, C, L, P)
    if not r < 0.99:
        return None
    return A, C, L, P, F, r


def _usable(seed: int, n: int, p: int):
    sysm = lqe_system(seed, n, p)
    if sysm is None:  # rare: draw the next seed deterministically rather than rejecting the example
        for k in range(1, 50):
            sysm = lqe_system(seed + 7919 * k, n, p)
            if sysm is not None:
                break
    assert sysm is not None
    return sysm


def _horizon(r: float, fraction: float = 1e-7) -> int:
    """Samples after which r^k < fraction."""
    return math.ceil(math.log(fraction) / math.log(r)) + 1


def _unit(v: np.ndarray) -> np.ndarray:
    nv = float(np.linalg.norm(v))
    return v / nv if nv > 0 else v


def _ball(rng: np.random.Generator, p: int, radius: float) -> np.ndarray:
    """A random point of the Euclidean ball (a quarter of them on its surface)."""
    v = _unit(rng.standard_normal(p)) * radius
    return v if rng.random() < 0.25 else v * rng.random() ** (1.0 / p)


def aligned_forcing(Acl, C, L, F, n_bar, d_bar, T, u):
    """The noise and load-rate sequences (n_0..n_T, d_0..d_{T-1}) that push delta_T = C e_T + n_T along the output
    direction u as far as they can: n_{T-1-m} along (C Acl^m L)^T u, d_{T-1-m} = d_bar sign(u^T C Acl^m F),
    n_T = n_bar u. For one output this reaches n_bar (1 + sum|C Acl^m L|) + d_bar sum|C Acl^m F|."""
    p = C.shape[0]
    noise = np.zeros((T + 1, p))
    load = np.zeros(T)
    M = np.eye(Acl.shape[0])
    for m in range(T):
        noise[T - 1 - m] = n_bar * _unit((C @ M @ L).T @ u)
        load[T - 1 - m] = d_bar * np.sign(float(u @ (C @ M @ F)[:, 0]))
        M = Acl @ M
    noise[T] = n_bar * u
    return noise, load


def simulate_generator(Acl, C, L, F, e0, noise, load):
    """delta_k = C e_k + n_k for k = 0..T, e_{k+1} = Acl e_k + L n_k + F d_k (len(noise) = len(load) + 1)."""
    e = np.array(e0, dtype=float)
    out = np.empty(len(noise))
    for k in range(len(noise)):
        out[k] = np.linalg.norm(C @ e + noise[k])
        if k < len(load):
            e = Acl @ e + L @ noise[k] + F[:, 0] * load[k]
    return out


system_draw = st.tuples(st.integers(0, 2**31 - 1), st.integers(2, 4), st.integers(1, 2))
bounds_draw = st.tuples(st.floats(0.01, 2.0), st.floats(0.0, 1.0))  # n_bar, d_bar

# ---------------------------------------------------------------------------------------------- (a) noise floor


def check_noise_floor(system, forcing, adversarial: bool):
    seed, n, p = system
    n_bar, d_bar = forcing
    A, C, L, P, F, r = _usable(seed, n, p)
    Acl = A - L @ C
    floor = bounds.residual_noise_floor("discrete", Acl, C, L, F, P, r, n_bar, d_bar)
    T = min(_horizon(r, 1e-8), 4000)
    rng = _rng(seed + 1)
    if adversarial:
        u = _unit(rng.standard_normal(p)) if p > 1 else np.ones(1)
        noise, load = aligned_forcing(Acl, C, L, F, n_bar, d_bar, T, u)
    else:
        noise = np.array([_ball(rng, p, n_bar) for _ in range(T + 1)])
        load = d_bar * rng.choice([-1.0, 1.0], T) * rng.uniform(0.5, 1.0, T)
    res = simulate_generator(Acl, C, L, F, np.zeros(n), noise, load)
    worst = float(np.max(res))
    assert worst <= floor * (1 + RTOL) + ATOL, (worst, floor)
    if adversarial and p == 1:  # the floor is the exact l1 norm: the aligned sequence reaches it
        assert worst >= floor * (1 - 1e-6), (worst, floor)


@FAST
@given(system_draw, bounds_draw, st.booleans())
def test_residual_within_noise_floor(system, forcing, adversarial):
    check_noise_floor(system, forcing, adversarial)


@pytest.mark.slow
@SLOW
@given(system_draw, bounds_draw, st.booleans())
def test_residual_within_noise_floor_many(system, forcing, adversarial):
    check_noise_floor(system, forcing, adversarial)


def test_noise_floor_is_reached_by_the_aligned_noise():
    """One fixed system, one output: the aligned noise reaches the floor (1e-6), which shows the simulation and the
    bound are about the same quantity; a floor without the direct term n_bar (the '1 +') is exceeded."""
    A, C, L, P, F, r = _usable(12345, 3, 1)
    Acl = A - L @ C
    n_bar, d_bar = 0.5, 0.25
    floor = bounds.residual_noise_floor("discrete", Acl, C, L, F, P, r, n_bar, d_bar)
    T = _horizon(r, 1e-9)
    noise, load = aligned_forcing(Acl, C, L, F, n_bar, d_bar, T, np.ones(1))
    worst = float(np.max(simulate_generator(Acl, C, L, F, np.zeros(3), noise, load)))
    assert worst == pytest.approx(floor, rel=1e-6)
    assert worst > floor - n_bar + 0.5 * n_bar


# ---------------------------------------------------------------------------------------------- (b) Prop. 1


def check_prop1(system, forcing, z0, extra_delay, adversarial: bool):
    seed, n, p = system
    n_bar, d_bar = forcing
    A, C, L, P, F, r = _usable(seed, n, p)
    Acl = A - L @ C
    _, Pih = _sqrt_pair(P)
    floor = bounds.residual_noise_floor("discrete", Acl, C, L, F, P, r, n_bar, d_bar)
    n_delta = extra_delay
    delay_s = n_delta * TS
    lhs = bounds.detection_delay_lhs(C, P, z0, floor, "discrete", r, delay_s, TS)
    H = min(_horizon(r, 1e-6), 1500) + n_delta
    rng = _rng(seed + 2)
    if adversarial:
        # the entry error of P-norm z0 whose output after Delta is largest, and noise aligned with that output
        U, _, Vt = np.linalg.svd(C @ np.linalg.matrix_power(Acl, n_delta) @ Pih)
        e0 = z0 * (Pih @ Vt[0])
        u = U[:, 0]
        noise_a, load_a = aligned_forcing(Acl, C, L, F, n_bar, d_bar, n_delta, u)
        pad = H - n_delta
        noise = np.vstack([noise_a, np.array([_ball(rng, p, n_bar) for _ in range(pad)])])
        load = np.concatenate([load_a, d_bar * rng.choice([-1.0, 1.0], pad)])
    else:
        e0 = z0 * (Pih @ _unit(rng.standard_normal(n))) * (1.0 if rng.random() < 0.5 else rng.random())
        noise = np.array([_ball(rng, p, n_bar) for _ in range(H + 1)])
        load = d_bar * rng.uniform(-1.0, 1.0, H)
    assert _pnorm(P, e0) <= z0 * (1 + 1e-12)
    res = simulate_generator(Acl, C, L, F, e0, noise, load)
    worst = float(np.max(res[n_delta:]))
    assert worst <= lhs * (1 + RTOL) + ATOL, (worst, lhs)
    if adversarial:  # the transient and the forcing add up along u at Delta: at least the transient is reached
        transient = float(np.linalg.norm(C @ np.linalg.matrix_power(Acl, n_delta) @ Pih, 2)) * z0
        assert res[n_delta] >= transient * (1 - 1e-9), (res[n_delta], transient)


def check_detection_delay_bound(system, forcing, e0_norm, factor):
    """The api: Delta = detection_delay_bound(sigma, initial_error); from an entry ||e0|| <= initial_error the
    residual is below sigma from Delta on (e0 along the direction most amplified, noise aligned at Delta)."""
    seed, n, p = system
    n_bar, d_bar = forcing
    A, C, L, P, F, r = _usable(seed, n, p)
    Acl = A - L @ C
    floor = bounds.residual_noise_floor("discrete", Acl, C, L, F, P, r, n_bar, d_bar)
    sigma = factor * floor
    delay = hc.detection_delay_bound(A, C, L, P, sigma=sigma, initial_error=e0_norm, noise_radius=n_bar, F=F,
                                     load_rate_bound=d_bar, sample_time_s=TS)
    assert math.isfinite(delay)
    n_delta = round(delay / TS)
    assert abs(delay - n_delta * TS) <= 1e-12
    U, _, Vt = np.linalg.svd(C @ np.linalg.matrix_power(Acl, n_delta))
    e0 = e0_norm * Vt[0]
    noise_a, load_a = aligned_forcing(Acl, C, L, F, n_bar, d_bar, n_delta, U[:, 0])
    rng = _rng(seed + 3)
    pad = min(_horizon(r, 1e-6), 1000)
    noise = np.vstack([noise_a, np.array([_ball(rng, p, n_bar) for _ in range(pad)])])
    load = np.concatenate([load_a, d_bar * rng.choice([-1.0, 1.0], pad)])
    res = simulate_generator(Acl, C, L, F, e0, noise, load)
    assert float(np.max(res[n_delta:])) <= sigma * (1 + RTOL) + ATOL, (float(np.max(res[n_delta:])), sigma)


z0_draw = st.floats(0.0, 50.0)
delay_draw = st.integers(0, 40)


@FAST
@given(system_draw, bounds_draw, z0_draw, delay_draw, st.booleans())
def test_prop1_residual_after_delta(system, forcing, z0, n_delta, adversarial):
    check_prop1(system, forcing, z0, n_delta, adversarial)


@pytest.mark.slow
@SLOW
@given(system_draw, bounds_draw, z0_draw, delay_draw, st.booleans())
def test_prop1_residual_after_delta_many(system, forcing, z0, n_delta, adversarial):
    check_prop1(system, forcing, z0, n_delta, adversarial)


@FAST
@given(system_draw, bounds_draw, st.floats(0.0, 100.0), st.floats(1.05, 5.0))
def test_detection_delay_bound_keeps_residual_below_sigma(system, forcing, e0_norm, factor):
    check_detection_delay_bound(system, forcing, e0_norm, factor)


@pytest.mark.slow
@SLOW
@given(system_draw, bounds_draw, st.floats(0.0, 100.0), st.floats(1.05, 5.0))
def test_detection_delay_bound_keeps_residual_below_sigma_many(system, forcing, e0_norm, factor):
    check_detection_delay_bound(system, forcing, e0_norm, factor)


# ---------------------------------------------------------------------------------------------- (c) dwell time


def _contracting(rng, n, r, Ph, Pih):
    """A closed loop with ||P^1/2 Acl P^-1/2|| = r exactly."""
    K = rng.standard_normal((n, n))
    return Pih @ (r * K / np.linalg.norm(K, 2)) @ Ph


def _random_P(rng, n, cond_max):
    Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    w = np.exp(rng.uniform(0.0, math.log(cond_max), n))
    return (Q * w) @ Q.T


def switched_system(seed: int, n: int, p: int, m: int, reset_kind: int, scheduled: bool, entry_len: int,
                    entry_scale: float):
    """m modes sharing one P: steady closed loops contracting in P by construction (r 0.2-0.9), A_i = Acl_i + G_i C_i;
    optional loaded gains (scheduled: any blend may run); entry schedules of ``entry_len`` gains G_i + noise;
    resets per ordered pair (identity, a coordinate set to 0, or a perturbed identity); mismatch matrices and boxes
    per (observer mode, plant mode); a jump direction."""
    rng = _rng(seed)
    P = _random_P(rng, n, 10.0)
    Ph, Pih = _sqrt_pair(P)
    modes = []
    for _ in range(m):
        C = rng.standard_normal((p, n))
        G = rng.standard_normal((n, p))
        Acl = _contracting(rng, n, rng.uniform(0.2, 0.9), Ph, Pih)
        A = Acl + G @ C
        mode = {"A": A, "C": C, "G": G, "Acl": Acl}
        if scheduled:  # the loaded gain: another gain of the same A, C that contracts in P too
            for _ in range(100):
                GL = G + 0.3 * rng.standard_normal((n, p)) * rng.random()
                if float(np.linalg.norm(Ph @ (A - GL @ C) @ Pih, 2)) < 0.95:
                    break
            else:
                GL = G
            mode["GL"] = GL
        mode["entry"] = [G + entry_scale * rng.standard_normal((n, p)) for _ in range(entry_len)]
        modes.append(mode)
    resets = {}
    for a in range(m):
        for b in range(m):
            if a == b:
                continue
            if reset_kind == 0:
                R = np.eye(n)
            elif reset_kind == 1:
                R = np.eye(n)
                R[rng.integers(n), :] = 0.0
            else:
                R = np.eye(n) + 0.2 * rng.standard_normal((n, n))
            resets[(b, a)] = R  # observer switches from a to b
    q = 2
    mism = {(a, b): (rng.standard_normal((n, q)), rng.uniform(0.0, 1.0, q))
            for a in range(m) for b in range(m) if a != b}
    F = rng.standard_normal((n, 1))
    jump = rng.standard_normal((n, 1))
    return P, modes, resets, mism, F, jump


def certified_dwell(P, modes, resets, mism, F, jump, n_bar, d_bar, jump_mag, D, N_delta, scheduled, windows=None):
    """(rho, Z, per-cycle forcing, r) composed from the library functions as check_dwell_time composes them.

    ``windows``: ``((directions, box, torque) out of mode 0, the same into it)``, two modes whose every switch is
    identified at any time: the forcing per sample ``directions s + b``, ``|s| <= torque``, ``|b| <= box torque``;
    into mode 0 the error also differs by ``jump`` times the torque at the identification."""
    dwell_s, delay_s = D * TS, N_delta * TS
    vertices, vertex_gains, steady = [], [], []
    for md in modes:
        family = [md["G"]] + ([md["GL"]] if scheduled else [])
        for G in family:
            vertices.append(md["A"] - G @ md["C"])
            vertex_gains.append(G)
        steady.append(md["A"] - md["G"] @ md["C"])
    rate = max(bounds.certified_contraction_discrete(md["A"], md["C"], G, P)
               for md in modes for G in [md["G"]] + ([md["GL"]] if scheduled else []))
    growth, forcing = bounds.worst_window("discrete", vertices, P, delay_s, TS, rate if scheduled else None)
    mu = bounds.switching_gain_mu([P] * len(modes), [(b, a, R) for (b, a), R in resets.items()])
    V_P = max((bounds.box_forcing_P_norm(P, M, box) for M, box in mism.values()), default=0.0)
    W_P = max(bounds.noise_forcing_P_norm(P, G, n_bar, F, d_bar) for G in vertex_gains)
    J_P = bounds.ball_forcing_P_norm(P, jump, jump_mag)
    entry = None
    schedules = [([md["A"] - G @ md["C"] for G in md["entry"]], list(md["entry"])) for md in modes]
    if any(s for s, _ in schedules):
        n_right = bounds.right_mode_samples(dwell_s, delay_s, TS)
        entry = bounds.worst_entry_schedule_terms(P, schedules, steady, n_bar, F, d_bar, W_P, rate, n_right,
                                                  steady_varies=scheduled)
    p_inv = bounds.spectral_norm(bounds.inv_sqrtm_psd(P))
    window_terms = None
    if windows is not None:
        (d_out, b_out, t_out), (d_in, b_in, t_in) = windows
        window_terms = (bounds.window_forcing_P_norm(P, d_out, b_out, t_out),
                        bounds.window_forcing_P_norm(P, d_in, b_in, t_in), bounds.ball_forcing_P_norm(P, jump, t_in),
                        bounds.one_step_growth(P, vertices))
    rho, Z = bounds.dwell_time_bound(time="discrete", rate=rate, window_growth=growth, window_forcing=forcing, mu=mu,
                                     dwell_s=dwell_s, delay_s=delay_s, sample_time_s=TS, V_P=V_P, W_P=W_P, J_P=J_P,
                                     P_inv_sqrt_norm=p_inv, entry=entry, windows=window_terms)
    per_cycle = Z * (1 - rho) / p_inv if math.isfinite(Z) else math.inf
    return rho, Z, per_cycle, rate


class Adversary:
    """The forcing of one run: 'random' (uniform in the bounds) or 'greedy' (each sample, every forcing with the
    sign that increases ||e||_P the most to first order)."""

    def __init__(self, rng, P, greedy: bool):
        self.rng, self.P, self.greedy = rng, P, greedy

    def ball(self, e, X, radius):
        """A vector w with ||w|| <= radius, forcing X w."""
        if self.greedy:
            g = X.T @ (self.P @ e)
            if np.linalg.norm(g) > 0:
                return radius * _unit(g)
            return radius * _unit(self.rng.standard_normal(X.shape[1]))
        return _ball(self.rng, X.shape[1], radius)

    def box(self, e, X, box):
        if self.greedy:
            s = np.sign(X.T @ (self.P @ e))
            s[s == 0] = 1.0
            return box * s
        return box * self.rng.uniform(-1.0, 1.0, box.shape)


def simulate_switched(P, modes, resets, mism, F, jump, n_bar, d_bar, jump_mag, D, N_delta, scheduled, e0, cycles,
                      rng, greedy, max_delay, min_stays, windows=None):
    """The switched error recursion; returns (P-norms at each identification, just after the reset; every sample's
    Euclidean norm). The run starts just after an identification of mode 0.

    ``windows``: two modes whose every switch is identified at any time: a window of 0 to 4 D samples
    (``max_delay``: 4 D) forced by ``directions s + b`` (adversarial or random within its torque), then the next
    stay lasts at least D - Delta after the identification; into mode 0 the error also differs by ``jump`` times
    the last torque at the identification (the plant's T_hs), before the reset."""
    m = len(modes)
    adv = Adversary(rng, P, greedy)
    e = np.array(e0, dtype=float)
    ident = [_pnorm(P, e)]
    samples = [float(np.linalg.norm(e))]
    mode = 0

    def step(e, md, G, mismatch=None):
        Acl = md["A"] - G @ md["C"]
        e_next = Acl @ e
        e_next = e_next + G @ adv.ball(e_next, G, n_bar) + F[:, 0] * adv.box(e_next, F, np.array([d_bar]))[0]
        if mismatch is not None:
            M, box = mismatch
            e_next = e_next + M @ adv.box(e_next, M, box)
        return e_next

    def gain(md):
        if not scheduled:
            return md["G"]
        lam = rng.random() if not greedy else float(rng.integers(0, 2))
        return (1 - lam) * md["G"] + lam * md["GL"]

    prev_window = N_delta if max_delay else int(rng.integers(0, N_delta + 1))  # before the run's start
    for _ in range(cycles):
        md = modes[mode]
        stay = D if min_stays else D + int(rng.integers(0, D + 1))  # the plant's stay, >= D samples
        for k in range(stay - prev_window):  # the rest of it after the identification
            G = md["entry"][k] if k < len(md["entry"]) else gain(md)
            e = step(e, md, G)
            samples.append(float(np.linalg.norm(e)))
        # the plant switches to another mode: the impact jump, then the wrong (previous) observer for the window
        nxt = int(rng.integers(0, m - 1))
        nxt = nxt if nxt < mode else nxt + 1
        if windows is not None:
            directions, box, torque = windows[0] if mode == 0 else windows[1]
            window = 4 * D if max_delay else int(rng.integers(0, 4 * D + 1))
            last = 0.0
            for _ in range(window):
                e = step(e, md, gain(md))
                s = adv.box(e, directions, np.full(directions.shape[1], torque))
                e = e + directions @ s + adv.box(e, np.eye(len(e)), box * torque)
                last = float(s[-1])
                samples.append(float(np.linalg.norm(e)))
            if nxt == 0:  # the plant's T_hs beyond the window's error, at the identification
                e = e + jump[:, 0] * (adv.box(e, jump, np.array([torque]))[0] if window else last)
            window = N_delta  # the next stay lasts at least D - Delta after the identification
        else:
            e = e + jump @ adv.ball(e, jump, jump_mag)
            samples.append(float(np.linalg.norm(e)))
            window = N_delta if max_delay else int(rng.integers(0, N_delta + 1))
            for _ in range(window):
                e = step(e, md, gain(md), mism[(mode, nxt)])
                samples.append(float(np.linalg.norm(e)))
        e = resets[(nxt, mode)] @ e  # the observer identifies nxt and switches
        samples.append(float(np.linalg.norm(e)))
        ident.append(_pnorm(P, e))
        mode, prev_window = nxt, window
    return np.array(ident), np.array(samples)


def run_switched(seed, n, p, m, reset_kind, scheduled, entry_len, entry_scale, D_extra, N_delta, forcing, jump_mag,
                 greedy, max_delay, min_stays, start, window_torques=None):
    D = N_delta + max(entry_len, 1) + D_extra  # n_right = D - N_delta >= the entry schedule
    P, modes, resets, mism, F, jump = switched_system(seed, n, p, m, reset_kind, scheduled, entry_len, entry_scale)
    n_bar, d_bar = forcing
    windows = None
    if window_torques is not None:  # two modes, every switch identified at any time
        lr = _rng(seed + 11)
        windows = tuple((lr.standard_normal((n, 3)) * 0.3, lr.uniform(0.0, 0.05, n), float(t)) for t in window_torques)
    rho, Z, per_cycle, _ = certified_dwell(P, modes, resets, mism, F, jump, n_bar, d_bar, jump_mag, D, N_delta,
                                           scheduled, windows)
    if not rho < 1.0:
        assert Z == math.inf
        return None
    rng = _rng(seed + 5)
    _, Pih = _sqrt_pair(P)
    z_P = Z / float(np.linalg.norm(Pih, 2))
    if start == "zero":
        e0 = np.zeros(n)
    else:  # far outside: 30 Z_P along a random direction
        e0 = 30.0 * z_P * (Pih @ _unit(rng.standard_normal(n)))
    cycles = 12
    ident, samples = simulate_switched(P, modes, resets, mism, F, jump, n_bar, d_bar, jump_mag, D, N_delta,
                                       scheduled, e0, cycles, rng, greedy, max_delay, min_stays, windows)
    return rho, Z, per_cycle, z_P, ident, samples


switched_draw = st.fixed_dictionaries({
    "seed": st.integers(0, 2**31 - 1),
    "n": st.integers(2, 4),
    "p": st.integers(1, 2),
    "m": st.integers(2, 3),
    "reset_kind": st.integers(0, 2),
    "scheduled": st.booleans(),
    "entry_len": st.integers(0, 3),
    "entry_scale": st.floats(0.0, 1.0),
    "D_extra": st.integers(3, 15),
    "N_delta": st.integers(0, 3),
    "forcing": bounds_draw,
    "jump_mag": st.floats(0.0, 5.0),
    "greedy": st.booleans(),
    "max_delay": st.booleans(),
    "min_stays": st.booleans(),
})


def check_cycle_contraction(kw):
    """Per cycle: zeta_{k+1} <= rho zeta_k + forcing at the identifications (from far outside Z, so that the
    contraction, not the forcing, is what is tested for the first cycles)."""
    out = run_switched(**kw, start="far")
    if out is None:
        return
    rho, _, per_cycle, _, ident, _ = out
    for k in range(len(ident) - 1):
        bound = rho * ident[k] + per_cycle
        assert ident[k + 1] <= bound * (1 + RTOL) + ATOL, (k, ident[k + 1], bound, rho)


def check_ultimate_bound(kw):
    """From e = 0 every sample (not only the cycle ends) is within Z, the verify-judged promise."""
    out = run_switched(**kw, start="zero")
    if out is None:
        return
    _, Z, _, z_P, ident, samples = out
    assert float(np.max(ident)) <= z_P * (1 + RTOL) + ATOL
    assert float(np.max(samples)) <= Z * (1 + RTOL) + ATOL, (float(np.max(samples)), Z)


@FAST
@given(switched_draw)
def test_dwell_cycle_contraction(kw):
    check_cycle_contraction(kw)


loss_draw = switched_draw.map(lambda kw: {**kw, "m": 2}).flatmap(
    lambda kw: st.tuples(st.floats(0.0, 3.0), st.floats(0.0, 3.0)).map(lambda t: {**kw, "window_torques": t}))


def check_loss_window(kw):
    """Every switch identified at any time (windows of 0 to 4 D samples forced by a torque): per cycle
    zeta_{k+1} <= rho zeta_k + forcing from far outside, and from e = 0 every identification within Z."""
    out = run_switched(**kw, start="far")
    if out is not None:
        rho, _, per_cycle, _, ident, _ = out
        for k in range(len(ident) - 1):
            bound = rho * ident[k] + per_cycle
            assert ident[k + 1] <= bound * (1 + RTOL) + ATOL, (k, ident[k + 1], bound, rho)
    out = run_switched(**kw, start="zero")
    if out is not None:
        _, _, _, z_P, ident, _ = out
        assert float(np.max(ident)) <= z_P * (1 + RTOL) + ATOL


@FAST
@given(loss_draw)
def test_dwell_bound_with_a_loss_window_of_any_length(kw):
    check_loss_window(kw)


@pytest.mark.slow
@SLOW
@given(loss_draw)
def test_dwell_bound_with_a_loss_window_of_any_length_many(kw):
    check_loss_window(kw)


def test_a_dwell_bound_without_the_loss_forcing_is_broken():
    """The window out of mode 0's forcing left out of the bound (torque 0 in the certificate, 3 in the run): the
    greedy run's identifications exceed Z for some system (the term is needed)."""
    broken = 0
    D = 7  # samples; Delta = 1 sample, no noise, load rate, jump or entry schedule: the loss window alone forces
    for seed in range(40):
        P, modes, resets, mism, F, jump = switched_system(seed, 3, 1, 2, 0, False, 0, 0.0)
        lr = _rng(seed + 11)
        loss = (lr.standard_normal((3, 3)) * 0.3, lr.uniform(0.0, 0.05, 3), 3.0)
        entry = (lr.standard_normal((3, 3)) * 0.3, lr.uniform(0.0, 0.05, 3), 0.0)
        rho, Z, _, _ = certified_dwell(P, modes, resets, mism, F, jump, 0.0, 0.0, 0.0, D, 1, False,
                                       ((loss[0], loss[1], 0.0), entry))
        if not rho < 1.0:
            continue
        ident, _ = simulate_switched(P, modes, resets, mism, F, jump, 0.0, 0.0, 0.0, D, 1, False, np.zeros(3), 6,
                                     _rng(seed), True, True, True, (loss, entry))
        broken += bool(np.max(ident) > Z / float(np.linalg.norm(_sqrt_pair(P)[1], 2)) * 1.01)
    assert broken > 0


@pytest.mark.slow
@SLOW
@given(switched_draw)
def test_dwell_cycle_contraction_many(kw):
    check_cycle_contraction(kw)


COUNTEREXAMPLE = {"seed": 232, "n": 2, "p": 1, "m": 2, "reset_kind": 0, "scheduled": False, "entry_len": 1,
                  "entry_scale": 1.0, "D_extra": 3, "N_delta": 1, "forcing": (1.0, 0.0), "jump_mag": 0.0,
                  "greedy": True, "max_delay": True, "min_stays": True}
"""Two 2-state modes, one output, common P (cond 1.2), D = 5 samples, Delta = 1, noise n_bar = 1 only (no load
rate, jump, mismatch or reset), one entry gain whose closed loop expands by 7.57 in the P-norm (the schedule's
product over the 4 counted samples still contracts: rho = 0.338). Certified Z = 13.43; from e = 0 the greedy
noise reaches ||e|| = 23.90 at the sample after an entry gain (sample 15 of 85)."""

ENTRY_SCHEDULE_GAP = ("dwell_time_bound bounds the P-norm at the identifications only: inside an entry schedule "
                      "whose partial products expand in P (||P^1/2 F_0 P^-1/2|| = 7.57 here) the error exceeds Z "
                      "(23.90 > 13.43), while verify judges every sample against Z")


@pytest.mark.xfail(strict=True, reason=ENTRY_SCHEDULE_GAP)
@FAST
@given(switched_draw)
@example(COUNTEREXAMPLE)
def test_dwell_ultimate_bound(kw):
    check_ultimate_bound(kw)


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason=ENTRY_SCHEDULE_GAP)
@SLOW
@given(switched_draw)
@example(COUNTEREXAMPLE)
def test_dwell_ultimate_bound_many(kw):
    check_ultimate_bound(kw)


def test_dwell_ultimate_bound_counterexample_numbers():
    """The counterexample's numbers, pinned: what the certificate says and what the recursion reaches."""
    rho, Z, _, z_P, ident, samples = run_switched(**COUNTEREXAMPLE, start="zero")
    assert rho == pytest.approx(0.33751120, rel=1e-6)
    assert Z == pytest.approx(13.4325830, rel=1e-6)
    assert float(np.max(ident)) <= z_P  # at the identifications the bound holds
    assert float(np.max(samples)) == pytest.approx(23.8990325, rel=1e-6)  # inside the schedule it does not


no_entry_draw = switched_draw.map(lambda kw: {**kw, "entry_len": 0})


@FAST
@given(no_entry_draw)
def test_dwell_ultimate_bound_without_entry_schedule(kw):
    check_ultimate_bound(kw)


@pytest.mark.slow
@SLOW
@given(no_entry_draw)
def test_dwell_ultimate_bound_without_entry_schedule_many(kw):
    check_ultimate_bound(kw)


def check_public_dwell_rho(seed, n, p, m, reset_kind, D_extra, N_delta, max_delay):
    """hc.dwell_time_certificate (no forcing): at the identifications the homogeneous switched error obeys
    zeta_{k+1} <= rho zeta_k, from the direction the first cycle amplifies most."""
    P, modes, resets, _, _, _ = switched_system(seed, n, p, m, reset_kind, False, 0, 0.0)
    D = N_delta + 1 + D_extra
    cert = hc.dwell_time_certificate([(md["A"], md["C"], md["G"]) for md in modes], P, dwell_s=D * TS,
                                     delay_s=N_delta * TS, resets=list(resets.values()), sample_time_s=TS)
    if not cert.rho < 1.0:
        return
    rng = _rng(seed + 9)
    Ph, Pih = _sqrt_pair(P)
    mode = 0
    prev_window = N_delta if max_delay else int(rng.integers(0, N_delta + 1))
    plan = []  # (mode, next mode, samples after the identification, window before the next identification)
    for _ in range(8):
        nxt = int(rng.integers(0, m - 1))
        nxt = nxt if nxt < mode else nxt + 1
        window = N_delta if max_delay else int(rng.integers(0, N_delta + 1))
        stay = D if max_delay else D + int(rng.integers(0, 5))
        plan.append((mode, nxt, stay - prev_window, window))
        mode, prev_window = nxt, window

    def cycle(e, mode, nxt, stay_after, window):
        e = np.linalg.matrix_power(modes[mode]["Acl"], stay_after) @ e
        e = np.linalg.matrix_power(modes[mode]["Acl"], window) @ e
        return resets[(nxt, mode)] @ e

    Phi = np.column_stack([cycle(Pih[:, k], *plan[0]) for k in range(n)])
    _, _, Vt = np.linalg.svd(Ph @ Phi)
    e = Pih @ Vt[0]
    z = [_pnorm(P, e)]
    for step in plan:
        e = cycle(e, *step)
        z.append(_pnorm(P, e))
    for k in range(len(z) - 1):
        assert z[k + 1] <= cert.rho * z[k] * (1 + RTOL) + 1e-300, (k, z[k + 1], cert.rho * z[k])


public_draw = st.tuples(st.integers(0, 2**31 - 1), st.integers(2, 4), st.integers(1, 2), st.integers(2, 3),
                        st.integers(0, 2), st.integers(1, 10), st.integers(1, 3), st.booleans())


@FAST
@given(public_draw)
def test_public_dwell_time_certificate_rho(args):
    check_public_dwell_rho(*args)


@pytest.mark.slow
@SLOW
@given(public_draw)
def test_public_dwell_time_certificate_rho_many(args):
    check_public_dwell_rho(*args)
