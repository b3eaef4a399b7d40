"""The bound formulas of the certificates (docs/design.md §5), as pure numpy functions of stored matrices.

Synthesis evaluates them to build certificate records; ``hybridcert check`` evaluates them again from the
matrices stored in the records, with no solver. Norms are Euclidean in the declared scaled coordinates;
``||v||_P = sqrt(v^T P v)``.

Error dynamics of a generator (or of the continuous-state observer) in mode ``i`` while the plant is in mode ``j``:

.. math::

    \\dot e = (A_i - L_i C) e + M_{ij} x + N_{ij} u - L_i n + F_i d

with ``M_ij, N_ij`` the model mismatch (zero when ``i = j``), ``n`` the sensor noise and ``d`` the load rate.
"""

from __future__ import annotations

import math

import numpy as np

# ---------------------------------------------------------------------------------------------- matrix helpers


def sym(M: np.ndarray) -> np.ndarray:
    return 0.5 * (M + M.T)


def sqrtm_psd(P: np.ndarray) -> np.ndarray:
    """Symmetric square root of a positive-definite matrix (eigendecomposition)."""
    w, V = np.linalg.eigh(sym(P))
    if np.min(w) <= 0:
        raise ValueError("P is not positive definite")
    return (V * np.sqrt(w)) @ V.T


def inv_sqrtm_psd(P: np.ndarray) -> np.ndarray:
    w, V = np.linalg.eigh(sym(P))
    if np.min(w) <= 0:
        raise ValueError("P is not positive definite")
    return (V / np.sqrt(w)) @ V.T


def spectral_norm(M: np.ndarray) -> float:
    return float(np.linalg.norm(M, 2)) if M.size else 0.0


def condition_number(P: np.ndarray) -> float:
    w = np.linalg.eigvalsh(sym(P))
    return float(w[-1] / w[0])


# ---------------------------------------------------------------------------------------------- decay


def continuous_decay_lmi_max_eig(A, C, L, P, rate_per_s) -> float:
    """lambda_max of (A - LC)^T P + P (A - LC) + 2 beta P (the decay certificate holds when <= 0)."""
    Acl = A - L @ C
    return float(np.max(np.linalg.eigvalsh(sym(Acl.T @ P + P @ Acl + 2.0 * rate_per_s * P))))


def discrete_contraction_lmi_max_eig(A, C, L, P, contraction) -> float:
    """lambda_max of (A - LC)^T P (A - LC) - r^2 P (the contraction certificate holds when <= 0)."""
    Acl = A - L @ C
    return float(np.max(np.linalg.eigvalsh(sym(Acl.T @ P @ Acl - contraction**2 * P))))


def certified_rate_continuous(A, C, L, P) -> float:
    """The best beta that P certifies for A - LC: -lambda_max(P^-1/2 ((A-LC)^T P + P(A-LC)) P^-1/2) / 2."""
    Acl = A - L @ C
    R = inv_sqrtm_psd(P)
    return float(-0.5 * np.max(np.linalg.eigvalsh(sym(R @ (Acl.T @ P + P @ Acl) @ R))))


def certified_contraction_discrete(A, C, L, P) -> float:
    """The best r that P certifies for A - LC: ||P^1/2 (A - LC) P^-1/2||."""
    S, R = sqrtm_psd(P), inv_sqrtm_psd(P)
    return spectral_norm(S @ (A - L @ C) @ R)


def overshoot_constant(C: np.ndarray, P: np.ndarray) -> float:
    """The bound constant M = ||C P^-1/2|| ||P^1/2|| (docs/design.md §5): ||C e(t)|| <= M e^(-beta t) ||e(0)||."""
    return spectral_norm(C @ inv_sqrtm_psd(P)) * spectral_norm(sqrtm_psd(P))


def output_gain(C: np.ndarray, P: np.ndarray) -> float:
    """||C P^-1/2||: ||C e|| <= ||C P^-1/2|| ||e||_P."""
    return spectral_norm(C @ inv_sqrtm_psd(P))


# ---------------------------------------------------------------------------------------------- forcing bounds


def box_forcing_P_norm(P: np.ndarray, M: np.ndarray, box: np.ndarray) -> float:
    """sup of ||M z||_P over |z_k| <= box_k, bounded by the triangle inequality over columns."""
    if M.size == 0:
        return 0.0
    S = sqrtm_psd(P)
    cols = np.linalg.norm(S @ M, axis=0)
    return float(np.sum(cols * np.asarray(box, dtype=float)))


def ball_forcing_P_norm(P: np.ndarray, M: np.ndarray, radius: float) -> float:
    """sup of ||M z||_P over ||z|| <= radius."""
    if M.size == 0:
        return 0.0
    return spectral_norm(sqrtm_psd(P) @ M) * float(radius)


def noise_forcing_P_norm(P, L, noise_radius, F, load_rate_bound) -> float:
    """W_P = ||P^1/2 L|| n_bar + ||P^1/2 F|| d_bar: the persistent forcing of an error by noise and load rate."""
    return ball_forcing_P_norm(P, L, noise_radius) + ball_forcing_P_norm(P, F, load_rate_bound)


def mismatch_forcing_P_norm(P, mismatches: list[dict]) -> float:
    """max over the other modes j of sup ||M_ij x + N_ij u||_P over the envelope boxes of mode j.

    Each item holds ``M`` (n x n_env, already mapped to the envelope coordinates), ``x_box``, ``N``, ``u_box``.
    """
    worst = 0.0
    for m in mismatches:
        v = box_forcing_P_norm(P, np.asarray(m["M"]), np.asarray(m["x_box"])) + box_forcing_P_norm(
            P, np.asarray(m["N"]), np.asarray(m["u_box"])
        )
        worst = max(worst, v)
    return worst


# ---------------------------------------------------------------------------------------------- Prop. 1


def ultimate_factor(time: str, rate_or_contraction: float) -> float:
    """1 / beta (continuous) or 1 / (1 - r) (discrete): ultimate P-norm bound per unit of forcing."""
    if time == "continuous":
        return 1.0 / rate_or_contraction
    return 1.0 / (1.0 - rate_or_contraction)


def decay_factor(time: str, rate_or_contraction: float, delay_s: float, sample_time_s: float | None) -> float:
    """e^(-beta Delta) (continuous) or r^ceil(Delta / T_s) (discrete)."""
    if time == "continuous":
        return math.exp(-rate_or_contraction * delay_s)
    steps = math.ceil(delay_s / sample_time_s - 1e-9)
    return rate_or_contraction**steps


def peak_gain(time: str, A_cl, C, X, P, rate, *, tail_fraction: float = 1e-9, max_terms: int = 100_000) -> float:
    """Bound on sup_t ||C e(t)|| per unit of a forcing X w with ||w(t)|| <= 1, e' = A_cl e + X w (e(0) = 0).

    Discrete time: the l1 norm of the impulse response, sum_m ||C A_cl^m X||, truncated where the Lyapunov tail
    ||C P^-1/2|| ||P^1/2 A_cl^K X|| / (1 - r) falls below ``tail_fraction`` of the sum, and the tail added: an
    exact peak-to-peak bound up to that tail. Continuous time: the Lyapunov form ||C P^-1/2|| ||P^1/2 X|| / beta.
    """
    if X.size == 0 or not np.any(X):
        return 0.0
    g = output_gain(C, P)
    S = sqrtm_psd(P)
    if time == "continuous":
        return g * spectral_norm(S @ X) / rate
    total, M = 0.0, np.array(X, dtype=float)
    for _ in range(max_terms):
        total += spectral_norm(C @ M)
        M = A_cl @ M
        tail = g * spectral_norm(S @ M) / (1.0 - rate)
        if tail <= tail_fraction * total:
            return total + tail
    return total + tail


def residual_noise_floor(time, A_cl, C, L, F, P, rate, noise_radius, load_rate_bound) -> float:
    """Bound on ||delta|| = ||C e + n|| in the right mode under noise and load rate alone:

    n_bar (1 + peak(L)) + d_bar peak(F), with :func:`peak_gain`.
    """
    return (noise_radius * (1.0 + peak_gain(time, A_cl, C, L, P, rate))
            + load_rate_bound * peak_gain(time, A_cl, C, F, P, rate))


def detection_delay_lhs(C, P, Z0_P, floor, time, rate, delay_s, sample_time_s) -> float:
    """Bound on ||delta_i(t)|| for t >= t0 + Delta after the plant enters mode i (superposition):

    ||C P^-1/2|| decay(Delta) Z0_P + noise floor, Z0_P bounding ||e(t0)||_P.
    """
    return output_gain(C, P) * decay_factor(time, rate, delay_s, sample_time_s) * Z0_P + floor


def shortest_certified_delay(C, P, Z0_P, floor, time, rate, sigma, sample_time_s) -> float:
    """Smallest Delta for which :func:`detection_delay_lhs` <= sigma (inf if none)."""
    room = (sigma - floor) / output_gain(C, P)
    if room <= 0:
        return math.inf
    if Z0_P <= room:
        return 0.0
    if time == "continuous":
        return math.log(Z0_P / room) / rate
    if rate <= 0:
        return sample_time_s
    return math.ceil(math.log(room / Z0_P) / math.log(rate) - 1e-12) * sample_time_s


# ---------------------------------------------------------------------------------------------- the paper's form


def paper_bound_constant(A_cl: np.ndarray, *, defective_cond: float = 1e10) -> float | None:
    """n k(A_cl) of Eq. (18), with k the condition number of the eigenvector basis; None if defective."""
    _, V = np.linalg.eig(A_cl)
    k = np.linalg.cond(V)
    if not np.isfinite(k) or k > defective_cond:
        return None
    return float(A_cl.shape[0] * k)


def paper_shortest_delay(A_cl, C, Z0, sigma) -> float | None:
    """Eq. (14) solved for Delta: log(n ||C|| k(A_cl) Z0 / sigma) / (-alpha(A_cl))."""
    nk = paper_bound_constant(A_cl)
    alpha = float(np.max(np.linalg.eigvals(A_cl).real))
    if nk is None or alpha >= 0:
        return None
    return max(0.0, math.log(nk * spectral_norm(C) * Z0 / sigma) / (-alpha))


# ---------------------------------------------------------------------------------------------- dwell time


def switching_gain_mu(Ps: list[np.ndarray], resets: list[tuple[int, int, np.ndarray]]) -> float:
    """mu = max over switches (j -> i, reset R) of lambda_max(P_j^-1/2 R^T P_i R P_j^-1/2); >= 1 for R = I, i = j.

    ``resets`` lists (i, j, R): the observer switches from mode j (Lyapunov matrix P_j) to i with e+ = R e.
    """
    mu = 1.0
    for i, j, R in resets:
        Rj = inv_sqrtm_psd(Ps[j])
        mu = max(mu, float(np.max(np.linalg.eigvalsh(sym(Rj @ R.T @ Ps[i] @ R @ Rj)))))
    return mu


def log_norm_P(A_cl: np.ndarray, P: np.ndarray) -> float:
    """gamma = lambda_max(P^-1/2 (A^T P + P A) P^-1/2) / 2: d/dt ||e||_P <= gamma ||e||_P for e' = A e."""
    R = inv_sqrtm_psd(P)
    return float(0.5 * np.max(np.linalg.eigvalsh(sym(R @ (A_cl.T @ P + P @ A_cl) @ R))))


def induced_norm_P(A_cl: np.ndarray, P: np.ndarray) -> float:
    """||P^1/2 A P^-1/2||: ||A e||_P <= this ||e||_P."""
    return spectral_norm(sqrtm_psd(P) @ A_cl @ inv_sqrtm_psd(P))


def window_propagation(time: str, A_cl: np.ndarray, P: np.ndarray, delay_s: float, sample_time_s: float,
                       *, cells: int = 200) -> tuple[float, float]:
    """(growth, forcing): bounds on ||Phi(Delta)||_P and on the integral (sum) of ||Phi(s)||_P over [0, Delta],
    Phi the error propagator of an observer in the wrong mode, ||.||_P the induced P-norm.

    Discrete: exact, sup_{k <= N} ||P^1/2 A^k P^-1/2|| and sum_{k < N} of it. Continuous: ||e^(A s)||_P on a grid
    of ``cells`` cells, each cell's sup bounded by its left end times e^(gamma+ h), gamma the P-log-norm (which
    bounds the growth within a cell), so both numbers are upper bounds.
    """
    S, R = sqrtm_psd(P), inv_sqrtm_psd(P)
    if time == "discrete":
        n_delay = math.ceil(delay_s / sample_time_s - 1e-9)
        M = np.eye(A_cl.shape[0])
        norms = []
        for _ in range(n_delay + 1):
            norms.append(spectral_norm(S @ M @ R))
            M = A_cl @ M
        return max(norms), float(sum(norms[:n_delay]))
    from scipy.linalg import expm

    h = delay_s / cells
    step = S @ expm(A_cl * h) @ R  # the propagator over one cell, in the P-frame
    within = math.exp(max(log_norm_P(A_cl, P), 0.0) * h)
    M = np.eye(A_cl.shape[0])
    total, peak = 0.0, 0.0
    for _ in range(cells):
        left = spectral_norm(M)
        peak = max(peak, left * within)
        total += left * within * h
        M = step @ M
    return max(peak, spectral_norm(M)), total


def worst_window(time: str, closed_loops: list[np.ndarray], P: np.ndarray, delay_s: float, sample_time_s: float,
                 scheduled_contraction: float | None = None) -> tuple[float, float]:
    """(growth, forcing) of :func:`window_propagation`, the worst over ``closed_loops``.

    ``scheduled_contraction``: the closed loops are the vertices of a scheduled gain (discrete time; any blend
    may run in the window, sample by sample), all contractions by r in the P-norm. A product of k blends is then
    bounded by r^k, so the forcing is at most ``sum_{k < N} r^k`` (the growth is at most 1 = the k = 0 term, which
    every vertex's exact growth already contains); the larger of that and the vertices' exact sums is returned.
    """
    windows = [window_propagation(time, A, P, delay_s, sample_time_s) for A in closed_loops]
    growth, forcing = max(w[0] for w in windows), max(w[1] for w in windows)
    if scheduled_contraction is not None:
        if time != "discrete" or not 0.0 <= scheduled_contraction < 1.0:
            raise ValueError("a scheduled gain needs discrete time and a contraction r < 1")
        n_delay = math.ceil(delay_s / sample_time_s - 1e-9)
        forcing = max(forcing, sum(scheduled_contraction**k for k in range(n_delay)))
    return growth, forcing


def right_mode_samples(dwell_s: float, delay_s: float, sample_time_s: float) -> int:
    """Samples of a stay that the discrete dwell-time certificate counts after the identification:
    ``floor(D / T_s) - ceil(Delta / T_s)`` (at least 0)."""
    return max(math.floor(dwell_s / sample_time_s + 1e-9) - math.ceil(delay_s / sample_time_s - 1e-9), 0)


def worst_entry_schedule_terms(P: np.ndarray, schedules: list[tuple[list[np.ndarray], list[np.ndarray]]],
                               steady_closed: list[np.ndarray], noise_radius: float, F: np.ndarray,
                               load_rate_bound: float, steady_noise: float, steady_contraction: float,
                               n_right: int, steady_varies: bool = False) -> tuple[float, float]:
    """The worst over modes of :func:`entry_schedule_terms`; ``schedules[i]`` is mode i's (closed loops, gains on
    the whole space) of its entry schedule, each gain's noise forcing by :func:`noise_forcing_P_norm`."""
    terms = []
    for (closed, gains), steady in zip(schedules, steady_closed, strict=True):
        noise = [noise_forcing_P_norm(P, G, noise_radius, F, load_rate_bound) for G in gains]
        terms.append(entry_schedule_terms(P, closed, steady, noise, steady_noise, steady_contraction, n_right,
                                          steady_varies))
    return max(t[0] for t in terms), max(t[1] for t in terms)


def entry_schedule_terms(P: np.ndarray, entry_closed: list[np.ndarray], steady_closed: np.ndarray,
                         entry_noise: list[float], steady_noise: float, steady_contraction: float,
                         n_right: int, steady_varies: bool = False) -> tuple[float, float]:
    r"""(contract, accumulation) of a stay that starts with a gain schedule (discrete time).

    After an identified switch the observer runs the closed loops ``F_0 .. F_{N-1}`` (``entry_closed``), then
    ``F`` (``steady_closed``, a contraction by ``steady_contraction`` in the P-norm). Over the ``n_right`` samples
    of a stay that the dwell-time certificate counts (``N <= n_right``), the error is multiplied by
    ``Phi = F^(n_right - N) F_{N-1} ... F_0``: ``contract = ||P^1/2 Phi P^-1/2||``. The noise forcing of sample k
    (``entry_noise[k]``, ``steady_noise`` after the schedule, P-norms) reaches the end of the schedule through
    ``F_{N-1} ... F_{k+1}``; then the steady part adds at most ``steady_noise / (1 - r)``:

    .. math::

        a = \sum_{k<N} W_k \|F_{N-1} \cdots F_{k+1}\|_P + W / (1 - r)

    ``steady_varies``: the steady gain is scheduled (any blend of gains sharing the contraction r), so the steady
    part is bounded by ``r^(n_right - N)`` instead of multiplied out: ``contract = r^(n_right - N) ||Phi_N||_P``.
    """
    N = len(entry_closed)
    if N > n_right:
        raise ValueError(f"the entry schedule ({N} samples) is longer than the stay counted ({n_right})")
    if not 0.0 <= steady_contraction < 1.0:
        raise ValueError(f"the steady gain must be a contraction (r = {steady_contraction})")
    Ph, Pih = sqrtm_psd(P), inv_sqrtm_psd(P)
    n = P.shape[0]
    Phi = np.eye(n)
    for F in entry_closed:
        Phi = F @ Phi
    if steady_varies:
        contract = steady_contraction ** (n_right - N) * spectral_norm(Ph @ Phi @ Pih)
    else:
        for _ in range(n_right - N):
            Phi = steady_closed @ Phi
        contract = spectral_norm(Ph @ Phi @ Pih)
    acc = steady_noise / (1.0 - steady_contraction)
    Psi = np.eye(n)
    for k in reversed(range(N)):
        acc += entry_noise[k] * spectral_norm(Ph @ Psi @ Pih)
        Psi = Psi @ entry_closed[k]
    return contract, acc


def dwell_time_bound(*, time: str, rate: float, window_growth: float, window_forcing: float, mu: float,
                     dwell_s: float, delay_s: float, sample_time_s: float, V_P: float, W_P: float, J_P: float,
                     P_inv_sqrt_norm: float, entry: tuple[float, float] | None = None) -> tuple[float, float]:
    r"""(rho, Z) of the dwell-time ultimate bound (docs/design.md §5, the rigorous form of Eqs. 30-35).

    Over one cycle between identified switches the P-norm of the error contracts by ``decay(D - Delta)`` while the
    mode is right, is propagated by the wrong observer for at most Delta (``window_growth`` bounds that
    propagator, ``window_forcing`` its integral: :func:`window_propagation`), jumps by ``J_P`` at the plant's
    switch (the impact), is forced by the mismatch ``V_P`` in the window and by noise ``W_P`` always, and is
    multiplied by sqrt(mu) at the observer's switch:

    .. math::

        \|\zeta_{k+1}\|_P \le \rho \|\zeta_k\|_P + \sqrt\mu (g J_P + (V_P + W_P) f + W_P u),
        \quad \rho = \sqrt\mu\, d(D - \Delta)\, g

    so ``Z = ||P^-1/2|| sqrt(mu) (g J_P + (V_P + W_P) f + W_P u) / (1 - rho)`` when rho < 1.

    ``entry``: the ``(contract, accumulation)`` of a gain schedule at the start of each stay
    (:func:`entry_schedule_terms`), replacing ``d(D - Delta)`` and ``W_P u``.
    """
    if time == "continuous":
        contract = math.exp(-rate * (dwell_s - delay_s))
        ultimate = 1.0 / rate
    else:
        contract = rate ** right_mode_samples(dwell_s, delay_s, sample_time_s)
        ultimate = 1.0 / (1.0 - rate)
    stay_noise = W_P * ultimate
    if entry is not None:
        contract, stay_noise = entry
    rho = math.sqrt(mu) * contract * window_growth
    if rho >= 1.0:
        return rho, math.inf
    per_cycle = math.sqrt(mu) * (window_growth * J_P + (V_P + W_P) * window_forcing + stay_noise)
    return rho, P_inv_sqrt_norm * per_cycle / (1.0 - rho)
