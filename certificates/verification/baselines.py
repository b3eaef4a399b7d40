"""Baseline estimators on the verifier's scenarios and metrics: how the certified observer compares.

Three baselines, all built from the discrete per-mode models stored in the gain file (``modes[label]
['estimation_discrete']`` ``A, B, C``: ZOH-sampled, scaled observer coordinates ``x~ = S_x^-1 x`` with
``x = [T_m, omega_m, omega_w, T_hs, T_load]``, ``y~ = S_y^-1 [T_m, omega_m, omega_w]``), fed the same sensor stream
as the runtime observer (:func:`models.sensors.measure` of a :func:`models.simulate.simulate` run):

``imm``
    an interacting-multiple-model filter (Blom & Bar-Shalom) over mode-conditioned Kalman filters. Written here in
    numpy (filterpy is not installed; the filter is 60 lines and tested against a plain KF). Two models: *contact*
    and *traverse*. The two contact modes share ``(A, B, C)`` (docs/design.md §4.2), so no likelihood can tell them
    apart; the contact side is the sign of the IMM's ``T_hs^``. Markov chain ``P(stay) = 1 - p``,
    ``P(switch) = p`` with ``p = switching_probability`` per sample. Mode estimate: the more probable model.
    ``theta_b^``: ``+-alpha`` by the sign of ``T_hs^`` in contact; in the traverse the relative speed
    ``omega_m^ / i - omega_w^`` integrated from the flank it left (clipped to ``[-alpha, alpha]``), like the runtime.
``kf``
    one Kalman filter on the contact model always (it ignores backlash): mode ``positive_contact`` /
    ``negative_contact`` by the sign of ``T_hs^``, ``theta_b^ = +-alpha`` by that sign.
``place_lqe``
    our runtime observer (:class:`observer.runtime.HybridStateObserver`) on a copy of the gain file whose detection
    gains ``L`` come from ``control.place`` and estimation gains ``G`` from ``control.dlqe`` (the discrete
    steady-state Kalman gain of the predictor form the runtime runs) instead of the gain file's designs. Its
    ``sigma`` is the gain file's, i.e. **not** re-certified for the new ``L``: the certificates of that document do
    not apply.

Noise model of the Kalman filters (:class:`KalmanOptions`): ``R = diag(sensor std / S_y)^2`` from the plant's sensor
parameters (the scaling equals the sensor noise, so ``R = I`` with the defaults), ``Q`` diagonal in scaled units
with a random-walk load. The same ``Q, R`` give the ``dlqe`` gains.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from hybridcert.base import HybridcertInputError
from hybridcert.certificates.verification import metrics as mx
from hybridcert.models.automaton import Mode
from hybridcert.observer.gainfile import MODE_LABELS, GainDocument, as_gain_document
from hybridcert.observer.gains import model_drift

if TYPE_CHECKING:
    from hybridcert.models.parameters import PowertrainParams
    from hybridcert.models.plant import Plant
    from hybridcert.models.scenarios import Scenario

ESTIMATORS = ("certified_observer", "place_lqe_observer", "imm", "kf_contact")
"""Row order of the comparison (``certified_observer`` is the gain file's own observer, with its certified gains:
Kalman gains under a common P, or the LMI least-gain design, as the file says)."""

_LOG_2PI = math.log(2.0 * math.pi)


# ---------------------------------------------------------------------------------------------------------------
# Kalman filter and IMM (numpy only)


@dataclass(frozen=True)
class LinearModel:
    """``x+ = A x + B u + f + w``, ``y = C x + v``, ``w ~ N(0, Q)``, ``v ~ N(0, R)``; ``f`` a known constant drift
    (the tyre model's mean load rate, ``F d0``; None for none)."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    f: np.ndarray | None = None


def kf_update(model: LinearModel, x: np.ndarray, P: np.ndarray, y: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray, float]:
    """Measurement update of a predicted ``(x, P)`` with ``y``; returns ``(x, P, log-likelihood of y)``.

    Joseph form for the covariance, so that it stays symmetric positive definite.
    """
    C, R = model.C, model.R
    nu = y - C @ x
    S = C @ P @ C.T + R
    S = 0.5 * (S + S.T)
    chol = np.linalg.cholesky(S)
    K = np.linalg.solve(S, C @ P).T  # P C^T S^-1 (P and S symmetric)
    x = x + K @ nu
    IKC = np.eye(P.shape[0]) - K @ C
    P = IKC @ P @ IKC.T + K @ R @ K.T
    w = np.linalg.solve(chol, nu)
    loglik = -0.5 * float(w @ w) - float(np.sum(np.log(np.diag(chol)))) - 0.5 * len(y) * _LOG_2PI
    return x, P, loglik


def kf_predict(model: LinearModel, x: np.ndarray, P: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Time update ``x+ = A x + B u + f``, ``P+ = A P A^T + Q``."""
    x_next = model.A @ x + model.B @ u
    if model.f is not None:
        x_next = x_next + model.f
    return x_next, model.A @ P @ model.A.T + model.Q


class KalmanFilter:
    """A time-varying Kalman filter; :meth:`step` is update with ``y_k`` then prediction with ``u_k``.

    The estimate returned at sample ``k`` is the filtered one (measurements up to ``k``), as the IMM's.
    """

    def __init__(self, model: LinearModel, x0: np.ndarray, P0: np.ndarray):
        self.model = model
        self.x, self.P = np.asarray(x0, dtype=float).copy(), np.asarray(P0, dtype=float).copy()

    def step(self, u: np.ndarray, y: np.ndarray) -> np.ndarray:
        x, P, _ = kf_update(self.model, self.x, self.P, y)
        self.x, self.P = kf_predict(self.model, x, P, u)
        return x


def markov_matrix(n: int, switching_probability: float) -> np.ndarray:
    """``Pi[i, j] = P(mode j at k+1 | mode i at k)``: stay ``1 - p``, switch to the others ``p / (n - 1)`` each."""
    if n == 1:
        return np.ones((1, 1))
    if not 0 <= switching_probability < 1:
        raise HybridcertInputError(f"switching_probability must be in [0, 1) (got {switching_probability})")
    Pi = np.full((n, n), switching_probability / (n - 1))
    np.fill_diagonal(Pi, 1.0 - switching_probability)
    return Pi


class IMM:
    """Interacting multiple models: mixing, mode-matched Kalman filters, mode probabilities, combination.

    Per sample, with the predicted mode-conditioned ``(x_j, P_j)`` and probabilities ``mu_j``:

    .. math::

        \\bar c_j = \\sum_i \\Pi_{ij} \\mu_i, \\quad \\mu_{i|j} = \\Pi_{ij} \\mu_i / \\bar c_j, \\quad
        x^0_j = \\sum_i \\mu_{i|j} x_i, \\quad
        P^0_j = \\sum_i \\mu_{i|j} (P_i + (x_i - x^0_j)(x_i - x^0_j)^T),

    each filter ``j`` updates ``(x^0_j, P^0_j)`` with ``y`` (likelihood ``\\Lambda_j``), ``mu_j \\propto
    \\Lambda_j \\bar c_j``, the output is ``x = \\sum_j \\mu_j x_j``, then each filter predicts with its model.
    (Mixing before the update is the usual ordering shifted by half a step: the prediction uses the model of the
    mode the filter is conditioned on.)
    """

    def __init__(self, models: Sequence[LinearModel], Pi: np.ndarray, x0: np.ndarray, P0: np.ndarray,
                 mu0: np.ndarray | None = None):
        self.models = tuple(models)
        n = len(self.models)
        self.Pi = np.asarray(Pi, dtype=float)
        if self.Pi.shape != (n, n) or not np.allclose(self.Pi.sum(axis=1), 1.0, atol=1e-12) or np.any(self.Pi < 0):
            raise HybridcertInputError("IMM: the transition matrix must be n x n, non-negative, rows summing to 1")
        self.mu = np.full(n, 1.0 / n) if mu0 is None else np.asarray(mu0, dtype=float) / np.sum(mu0)
        self.x = [np.asarray(x0, dtype=float).copy() for _ in range(n)]
        self.P = [np.asarray(P0, dtype=float).copy() for _ in range(n)]

    def step(self, u: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
        """One sample: returns the combined filtered estimate, the mode probabilities and each filter's estimate."""
        n = len(self.models)
        c_bar = self.Pi.T @ self.mu
        mix = self.Pi * self.mu[:, None] / np.where(c_bar > 0, c_bar, 1.0)[None, :]  # mix[i, j] = mu_{i|j}
        logs = np.empty(n)
        xs, Ps = [], []
        for j, model in enumerate(self.models):
            x0 = sum(mix[i, j] * self.x[i] for i in range(n))
            P0 = sum(mix[i, j] * (self.P[i] + np.outer(self.x[i] - x0, self.x[i] - x0)) for i in range(n))
            x, P, logs[j] = kf_update(model, x0, P0, y)
            xs.append(x)
            Ps.append(P)
        logw = logs + np.log(np.maximum(c_bar, 1e-300))
        w = np.exp(logw - np.max(logw))
        self.mu = w / np.sum(w)
        x_comb = sum(self.mu[j] * xs[j] for j in range(n))
        for j, model in enumerate(self.models):
            self.x[j], self.P[j] = kf_predict(model, xs[j], Ps[j], u)
        return x_comb, self.mu.copy(), xs


# ---------------------------------------------------------------------------------------------------------------
# models from the gain file


@dataclass(frozen=True)
class KalmanOptions:
    """Noise model and settings of the KF/IMM baselines and of the ``dlqe`` gains (scaled units unless named).

    Attributes
    ----------
    q_diag
        Process-noise variances of ``[T_m, omega_m, omega_w, T_hs]`` per sample (scaled).
    load_rate_rms_N_m_per_s
        The load ``T_load`` is a random walk with this rms rate: variance ``(T_s rate / S_load)^2`` per sample.
    initial_variance
        ``P0 = diag`` of these (scaled); the measured states start at the first measurement, the others at 0.
    switching_probability
        IMM: probability per sample of leaving the current model (``1 / 100`` samples: a 0.1 s mean stay at 1 ms).
    traverse_T_hs_variance
        Process-noise variance of ``T_hs`` in the traverse model (its ``A`` row is zero: ``T_hs = 0`` in the gap).
    """

    q_diag: tuple[float, float, float, float] = (1e-2, 1e-2, 1e-2, 1.0)
    load_rate_rms_N_m_per_s: float = 2000.0
    initial_variance: tuple[float, float, float, float, float] = (1.0, 1.0, 1.0, 400.0, 400.0)
    switching_probability: float = 0.01
    traverse_T_hs_variance: float = 1e-6

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def noise_covariances(doc: GainDocument, params: PowertrainParams, options: KalmanOptions,
                      traverse: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """``(Q, R)`` in the gain file's scaled coordinates (see :class:`KalmanOptions`)."""
    S_x, S_y = np.diag(doc.S_x), np.diag(doc.S_y)
    if len(S_x) != 5:
        raise HybridcertInputError("gain file: the baselines need the 5 observer states [T_m, omega_m, omega_w, "
                                   "T_hs, T_load]")
    s = params.sensors
    std = np.array([s.T_m_noise_std_N_m, s.omega_m_noise_std_rad_s, s.omega_w_noise_std_rad_s])
    R = np.diag((std / S_y) ** 2)
    load = (doc.sample_time_s * options.load_rate_rms_N_m_per_s / S_x[doc.state_index("T_load_N_m")]) ** 2
    q = [*options.q_diag, load]
    if traverse:
        q[doc.state_index("T_hs_N_m")] = options.traverse_T_hs_variance
    return np.diag(q), R


def mode_model(doc: GainDocument, params: PowertrainParams, label: str, options: KalmanOptions) -> LinearModel:
    """The discrete per-mode model of ``label`` with the baselines' noise model, and the runtime's known drift
    ``F d0`` (the tyre model's mean load rate), so that the baselines run the same model as the observer."""
    Q, R = noise_covariances(doc, params, options, traverse=label == "traverse")
    e = doc.modes[label].estimation_discrete
    return LinearModel(np.array(e.A), np.array(e.B), np.array(e.C), Q, R, model_drift(doc, label))


def place_lqe_document(doc: GainDocument | dict[str, Any], params: PowertrainParams,
                       options: KalmanOptions | None = None) -> GainDocument:
    """The gain document with each mode's detection ``L`` by ``control.place`` and estimation ``G`` by
    ``control.dlqe``.

    Poles of ``A - L C`` (detection): real, spread geometrically between the smallest and the largest eigenvalue
    modulus of the LMI design's ``A - L C`` of the same mode (the same speed range, a different structure).
    ``G``: the steady-state Kalman gain of ``(A, C)`` with :func:`noise_covariances`. The document is marked in
    ``provenance.baseline``; its certificates do not hold for these gains.
    """
    import control

    doc = as_gain_document(doc)
    options = options or KalmanOptions()
    modes = {}
    for label in MODE_LABELS:
        mode = doc.modes[label]
        det, est = mode.detection_discrete, mode.estimation_discrete
        A, C, L = det.A, det.C, det.L
        radii = np.abs(np.linalg.eigvals(A - L @ C))
        lo, hi = max(float(np.min(radii)), 1e-3), min(float(np.max(radii)), 0.999)
        poles = np.geomspace(lo, max(hi, lo * 1.0001), A.shape[0]) if A.shape[0] > 1 else np.array([hi])
        poles = poles * (1 + 1e-3 * np.arange(A.shape[0]))  # distinct even when lo == hi
        poles = np.minimum(poles, 0.999)
        try:
            L_place = np.asarray(control.place(A.T, C.T, poles)).T
        except ValueError as err:
            raise HybridcertInputError(f"gain file: control.place failed for mode {label} ({err})") from None
        Q, R = noise_covariances(doc, params, options, traverse=label == "traverse")
        G, _, _ = control.dlqe(est.A, np.eye(est.A.shape[0]), est.C, Q, R)
        modes[label] = replace(mode, detection_discrete=replace(det, L=_read_only(L_place)),
                               estimation_discrete=replace(est, G=_read_only(G)))
    baseline = {
        "detection_L": "control.place, real poles spread over the LMI design's |eig(A - L C)|",
        "estimation_G": "control.dlqe with the KF baseline's Q, R", "kalman_options": options.to_dict(),
        "note": "sigma and the certificates are the gain file's and do not hold for these gains",
    }
    return replace(doc, modes=modes, provenance=replace(doc.provenance, baseline=baseline))


def _read_only(M: Any) -> np.ndarray:
    out = np.array(M, dtype=float)
    out.setflags(write=False)
    return out


# ---------------------------------------------------------------------------------------------------------------
# running the baselines


@dataclass(frozen=True)
class EstimatorRun:
    """Per-sample estimates of one estimator and its compute time."""

    name: str
    mode_hat: np.ndarray
    T_hs_hat: np.ndarray
    theta_b_hat: np.ndarray
    compute_s: float
    extra: dict[str, np.ndarray] = field(default_factory=dict, repr=False)

    @property
    def us_per_sample(self) -> float:
        return 1e6 * self.compute_s / max(1, len(self.T_hs_hat))


def _inputs(doc: GainDocument, columns: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """``u = [T_m_ref, T_hb]`` (SI, as the models take them) and ``y~`` (scaled) per sample."""
    u = np.column_stack([np.asarray(columns["T_m_ref_N_m"], dtype=float),
                         doc.runtime.T_hb_N_m_per_Pa * np.asarray(columns["p_FW_Pa"], dtype=float)])
    y = np.column_stack([np.asarray(columns[n], dtype=float) for n in doc.output_names]) / np.diag(doc.S_y)
    return u, y


def _start(doc: GainDocument | dict[str, Any], columns: dict[str, np.ndarray], options: KalmanOptions | None
           ) -> tuple[KalmanOptions, GainDocument, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """What the KF and the IMM start from: the options, the typed gain file, ``u`` and ``y~`` per sample, and
    ``(x0, P0)``: the measured states at the first measurement, the others at 0."""
    options = options or KalmanOptions()
    doc = as_gain_document(doc)
    u, y = _inputs(doc, columns)
    x0 = np.zeros(len(doc.state_names))
    for j, name in enumerate(doc.output_names):
        x0[doc.state_index(name)] = y[0, j]
    return options, doc, u, y, x0, np.diag(options.initial_variance)


def run_kf(doc: GainDocument | dict[str, Any], params: PowertrainParams, columns: dict[str, np.ndarray],
           options: KalmanOptions | None = None) -> EstimatorRun:
    """The single Kalman filter on the contact model (backlash ignored)."""
    options, doc, u, y, x0, P0 = _start(doc, columns, options)
    kf = KalmanFilter(mode_model(doc, params, "positive_contact", options), x0, P0)
    n = y.shape[0]
    X = np.empty((n, len(x0)))
    t0 = time.perf_counter()
    for k in range(n):
        X[k] = kf.step(u[k], y[k])
    elapsed = time.perf_counter() - t0
    i_hs = doc.state_index("T_hs_N_m")
    T_hs = X[:, i_hs] * doc.S_x[i_hs, i_hs]
    sign = np.where(T_hs >= 0, 1.0, -1.0)
    mode = np.where(sign > 0, "positive_contact", "negative_contact").astype(object)
    return EstimatorRun("kf_contact", mode, T_hs, sign * doc.runtime.backlash_half_gap_rad, elapsed)


def run_imm(doc: GainDocument | dict[str, Any], params: PowertrainParams, columns: dict[str, np.ndarray],
            options: KalmanOptions | None = None) -> EstimatorRun:
    """The IMM over the contact and traverse models (module docstring)."""
    options, doc, u, y, x0, P0 = _start(doc, columns, options)
    models = [mode_model(doc, params, label, options) for label in ("positive_contact", "traverse")]
    imm = IMM(models, markov_matrix(2, options.switching_probability), x0, P0, mu0=np.array([0.99, 0.01]))
    n = y.shape[0]
    S = np.diag(doc.S_x)
    i_hs, alpha = doc.state_index("T_hs_N_m"), doc.runtime.backlash_half_gap_rad
    Ts, ratio = doc.sample_time_s, doc.runtime.gear_ratio
    mode = np.empty(n, dtype=object)
    T_hs, theta, mu_t = np.empty(n), np.empty(n), np.empty(n)
    side = 1.0 if y[0, 0] >= 0 else -1.0
    theta_b = side * alpha
    t0 = time.perf_counter()
    for k in range(n):
        x, mu, _ = imm.step(u[k], y[k])
        xp = x * S
        T_hs[k] = xp[i_hs]
        mu_t[k] = mu[1]
        if mu[1] > mu[0]:
            if k == 0 or mode[k - 1] != "traverse":
                theta_b = side * alpha  # start at the flank it left
            mode[k] = "traverse"
            theta[k] = theta_b
            theta_b = float(np.clip(theta_b + (xp[1] / ratio - xp[2]) * Ts, -alpha, alpha))
        else:
            side = 1.0 if xp[i_hs] >= 0 else -1.0
            mode[k] = "positive_contact" if side > 0 else "negative_contact"
            theta[k] = side * alpha
    elapsed = time.perf_counter() - t0
    return EstimatorRun("imm", mode, T_hs, theta, elapsed, {"mu_traverse": mu_t})


def run_runtime(doc: GainDocument | dict[str, Any], columns: dict[str, np.ndarray], name: str) -> EstimatorRun:
    """The runtime observer on ``doc`` (its ``run``), timed."""
    from hybridcert.observer.runtime import HybridStateObserver

    obs = HybridStateObserver(as_gain_document(doc))
    t0 = time.perf_counter()
    out = obs.run(columns)
    elapsed = time.perf_counter() - t0
    return EstimatorRun(name, np.asarray(out["mode_hat"], dtype=object), np.asarray(out["T_hs_hat_N_m"], float),
                        np.asarray(out["theta_b_hat_rad"], float), elapsed)


# ---------------------------------------------------------------------------------------------------------------
# metrics (the verifier's definitions, certificates.verification.metrics)


@dataclass(frozen=True)
class Truth:
    """The simulated truth at the observer's samples."""

    t_s: np.ndarray
    mode: np.ndarray
    T_hs: np.ndarray
    theta_b: np.ndarray
    switch_times_s: tuple[float, ...]
    switch_targets: tuple[str, ...]
    end_s: float


def estimator_metrics(truth: Truth, est: EstimatorRun, startup_s: float = 0.5,
                      settle_s: float = 0.015) -> dict[str, Any]:
    """The verifier's headline metrics for one estimator (same windows as
    :meth:`.verify._Evaluation.metrics`): identification delay per true transition (worst, mean; a
    never-identified transition makes the worst ``inf``), ``T_hs`` max error as a fraction of the peak ``|T_hs|``
    and rms outside ``[0, startup_s)`` and ``[t_j, t_j + settle_s)``, ``theta_b`` max error there, and whether the
    collapsed mode sequence equals the true one."""
    ident = mx.identify_transitions(truth.t_s, est.mode_hat, truth.switch_times_s, truth.switch_targets, truth.end_s)
    delays = [i.delay_s for i in ident]
    found = [d for d in delays if d is not None]
    kept = ~mx.excluded_mask(truth.t_s, startup_s, truth.switch_times_s, settle_s)
    err = est.T_hs_hat - truth.T_hs
    peak = float(np.max(np.abs(truth.T_hs)))
    max_err = float(np.max(np.abs(err[kept]))) if np.any(kept) else math.nan
    seq_true, seq_hat = mx.collapse(truth.mode), mx.collapse(est.mode_hat)
    return {
        "estimator": est.name,
        "identification_delay_worst_s": (math.inf if len(found) < len(delays) else max(found)) if delays else None,
        "identification_delay_mean_s": float(np.mean(found)) if found else None,
        "transitions_never_identified": len(delays) - len(found),
        "identification_delays_s": delays,
        "T_hs_max_error_percent_of_peak": 100.0 * max_err / peak if peak > 0 else math.nan,
        "T_hs_rms_error_N_m": float(np.sqrt(np.mean(err[kept] ** 2))) if np.any(kept) else math.nan,
        "theta_b_max_error_rad": float(np.max(np.abs(est.theta_b_hat[kept] - truth.theta_b[kept])))
        if np.any(kept) else math.nan,
        "mode_sequence_exact": seq_hat == seq_true,
        "mode_sequence_estimated": seq_hat,
        "compute_us_per_sample": est.us_per_sample,
    }


@dataclass(frozen=True)
class Comparison:
    scenario: str
    scenario_settings: dict[str, float]
    noise: bool
    seed: int
    mode_sequence_true: list[str]
    rows: tuple[dict[str, Any], ...]
    options: dict[str, Any]
    runs: dict[str, EstimatorRun] = field(repr=False, default_factory=dict)
    truth: Truth | None = field(repr=False, default=None)

    def to_dict(self) -> dict[str, Any]:
        from hybridcert.certificates.verification.verify import json_safe

        return json_safe({"scenario": {"name": self.scenario, "settings": self.scenario_settings},
                          "noise": self.noise, "seed": self.seed, "mode_sequence_true": self.mode_sequence_true,
                          "options": self.options, "estimators": list(self.rows)})


def compare(doc: GainDocument | dict[str, Any], params: PowertrainParams, scenario: Scenario, *, noise: bool, seed: int,
            options: KalmanOptions | None = None, startup_s: float = 0.5, settle_s: float = 0.015,
            plant: Plant | None = None) -> Comparison:
    """Simulate ``scenario``, measure it, run the gain file's observer and the three baselines, and measure each."""
    from hybridcert.models.plant import build_plant
    from hybridcert.models.sensors import measure, sample_indices
    from hybridcert.models.simulate import simulate

    options = options or KalmanOptions()
    if seed < 0:
        raise HybridcertInputError(f"seed must be a non-negative integer (got {seed})")
    from hybridcert.certificates.verification.verify import observer_gains_for

    doc = observer_gains_for(doc, params)  # the typed file, which must run on this plant's sensor sample time
    Ts = params.sensors.sample_time_s
    result = simulate(plant or build_plant(params), scenario)
    cols = measure(result, params.sensors, seed=seed, noise=noise).columns
    rows_idx = sample_indices(result, Ts)
    t_s = np.asarray(cols["t_s"], dtype=float)
    truth = Truth(t_s=t_s, mode=np.array([Mode(int(m)).label for m in result.mode[rows_idx]], dtype=object),
                  T_hs=result.signal("T_hs")[rows_idx], theta_b=result.state("theta_b")[rows_idx],
                  switch_times_s=tuple(float(s.time_s) for s in result.switches),
                  switch_targets=tuple(s.target.label for s in result.switches), end_s=float(t_s[-1]) + Ts)
    runs = {
        "certified_observer": run_runtime(doc, cols, "certified_observer"),
        "place_lqe_observer": run_runtime(place_lqe_document(doc, params, options), cols, "place_lqe_observer"),
        "imm": run_imm(doc, params, cols, options),
        "kf_contact": run_kf(doc, params, cols, options),
    }
    rows = tuple(estimator_metrics(truth, runs[name], startup_s, settle_s) for name in ESTIMATORS)
    return Comparison(scenario.name, scenario.settings(), bool(noise), int(seed), mx.collapse(truth.mode), rows,
                      {"kalman": options.to_dict(), "startup_s": startup_s, "settle_s": settle_s,
                       "compute_time": "wall time of the whole pass / samples (observer: its batch run())"},
                      runs, truth)


CSV_COLUMNS = ("estimator", "identification_delay_worst_ms", "identification_delay_mean_ms",
               "transitions_never_identified", "T_hs_max_error_percent_of_peak", "T_hs_rms_error_N_m",
               "theta_b_max_error_rad", "mode_sequence_exact", "compute_us_per_sample")


def csv_row(row: dict[str, Any]) -> dict[str, Any]:
    """One comparison row in the CSV's units (delays in ms)."""
    def ms(v: float | None) -> float | None:
        return None if v is None else 1e3 * v

    return {"estimator": row["estimator"], "identification_delay_worst_ms": ms(row["identification_delay_worst_s"]),
            "identification_delay_mean_ms": ms(row["identification_delay_mean_s"]),
            "transitions_never_identified": row["transitions_never_identified"],
            "T_hs_max_error_percent_of_peak": row["T_hs_max_error_percent_of_peak"],
            "T_hs_rms_error_N_m": row["T_hs_rms_error_N_m"], "theta_b_max_error_rad": row["theta_b_max_error_rad"],
            "mode_sequence_exact": row["mode_sequence_exact"], "compute_us_per_sample": row["compute_us_per_sample"]}


def csv_text(comparison: Comparison) -> str:
    lines = [",".join(CSV_COLUMNS)]
    for row in comparison.rows:
        r = csv_row(row)
        cells = []
        for c in CSV_COLUMNS:
            v = r[c]
            cells.append("" if v is None else str(v).lower() if isinstance(v, bool) else
                         f"{v:.6g}" if isinstance(v, float) else str(v))
        lines.append(",".join(cells))
    return "\n".join(lines) + "\n"
