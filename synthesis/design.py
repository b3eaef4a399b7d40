"""Gain design that meets the certificates' inequalities: detection gains L_i (Prop. 1) and estimation gains G_i
(the dwell-time bound), in continuous time (the paper) and discrete time on the ZOH model (what an ECU runs).

Everything here is stated in the observer coordinates ``x = [T_m, omega_m, omega_w, T_hs, T_load]`` scaled by the
spec's ``error_scale`` (``x = S x~``), restricted per mode to its observable subspace (Kalman decomposition): in the
traverse T_hs is unobservable and supplied by the automaton (T_hs = 0, docs/design.md §4.1).

The two contact modes share (A, B, C): they get one gain, and the automaton tells them apart (docs/design.md §4.2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hybridcert.certificates import bounds
from hybridcert.models.automaton import MODES, Mode, contact_side
from hybridcert.models.mode_models import ModeModel, mode_models
from hybridcert.models.parameters import PowertrainParams
from hybridcert.observer.gainfile import DEFAULT_IMPACT_BACKDATE_SAMPLES, DEFAULT_IMPACT_SHAFT_TORQUE
from hybridcert.synthesis.errors import SynthesisError
from hybridcert.synthesis.lmi import CommonDecayDesign, LmiOptions, ModeBlock, common_decay_design, decay_design_at
from hybridcert.synthesis.spec import DesignSpec
from hybridcert.synthesis.structure import kalman_observable_decomposition

TIMES = ("continuous", "discrete")
ENVELOPE_COORDINATES = ("T_m_N_m", "omega_m_rad_s", "twist_rate_rad_s", "T_hs_N_m", "T_load_N_m")


@dataclass(frozen=True)
class ScaledMode:
    """One mode in scaled observer coordinates: full model and its observable subspace basis W."""

    mode: Mode
    A: np.ndarray  # continuous, full (5 x 5), scaled
    B: np.ndarray
    F: np.ndarray
    Ad: np.ndarray  # ZOH at the sample time, full, scaled
    Bd: np.ndarray
    Fd: np.ndarray
    C: np.ndarray
    W: np.ndarray  # observable-subspace basis (n x n_o), orthonormal

    def restricted(self, time: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(A_o, B_o, F_o, C_o) on the observable subspace."""
        A, B, F = (self.A, self.B, self.F) if time == "continuous" else (self.Ad, self.Bd, self.Fd)
        W = self.W
        return W.T @ A @ W, W.T @ B, W.T @ F, self.C @ W

    def full(self, time: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return (self.A, self.B, self.F) if time == "continuous" else (self.Ad, self.Bd, self.Fd)


@dataclass(frozen=True)
class Scaling:
    """x = S_x x~, y = S_y y~, u = S_u u~ (u~ in physical units: S_u = I), d = S_d d~ (S_d = I)."""

    state_names: tuple[str, ...]
    output_names: tuple[str, ...]
    S_x: np.ndarray
    S_y: np.ndarray

    def to_dict(self) -> dict:
        return {
            "convention": "x = S_x x~, y = S_y y~; inputs and the load rate stay in SI units",
            "states": dict(zip(self.state_names, np.diag(self.S_x).tolist(), strict=True)),
            "outputs": dict(zip(self.output_names, np.diag(self.S_y).tolist(), strict=True)),
        }


def error_scaling(spec: DesignSpec, model: ModeModel) -> Scaling:
    s = spec.error_scale.model_dump()
    S_x = np.diag([s[name] for name in model.state_names])
    S_y = np.diag([s[name] for name in model.output_names])
    return Scaling(model.state_names, model.output_names, S_x, S_y)


def scaled_modes(params: PowertrainParams, spec: DesignSpec) -> tuple[dict[Mode, ScaledMode], Scaling,
                                                                       dict[Mode, ModeModel]]:
    models = mode_models(params, "observer", tyre_speed_m_s=spec.tyre_speed_m_s)
    scaling = error_scaling(spec, models[Mode.POSITIVE_CONTACT])
    Sx, Sy = scaling.S_x, scaling.S_y
    Sx_inv = np.diag(1.0 / np.diag(Sx))
    out = {}
    for mode, m in models.items():
        sysd = m.sampled(spec.sample_time_s)
        n_u = m.n_u
        A = Sx_inv @ m.A @ Sx
        C = np.linalg.solve(Sy, m.C @ Sx)
        Ad = Sx_inv @ np.asarray(sysd.A) @ Sx
        BFd = Sx_inv @ np.asarray(sysd.B)
        decomposition = kalman_observable_decomposition(A, C)
        W = _axis_aligned(decomposition.W_o)
        out[mode] = ScaledMode(mode, A, Sx_inv @ m.B, Sx_inv @ m.F, Ad, BFd[:, :n_u], BFd[:, n_u:], C, W)
    return out, scaling, models


def _axis_aligned(W: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """Replace an orthonormal basis by coordinate axes when it spans a coordinate subspace (runtime-friendly)."""
    weights = np.sum(W**2, axis=1)
    keep = np.flatnonzero(weights > 1 - tol)
    if keep.size == W.shape[1] and np.all((weights < tol) | (weights > 1 - tol)):
        return np.eye(W.shape[0])[:, keep]
    return W


def envelope_map(params: PowertrainParams, spec: DesignSpec, scaling: Scaling) -> tuple[np.ndarray, np.ndarray]:
    """(E, box): scaled observer state x~ = E xi for xi in the envelope coordinates, and |xi| <= box.

    The envelope coordinates are [T_m, omega_m, omega_m / i - omega_w, T_hs, T_load]: the mismatch between modes
    acts on the shaft law through the relative speed across the lash, which is small, not through the speeds.
    """
    i = params.driveline.gear_ratio
    E_phys = np.array([
        [1, 0, 0, 0, 0],
        [0, 1, 0, 0, 0],
        [0, 1 / i, -1, 0, 0],
        [0, 0, 0, 1, 0],
        [0, 0, 0, 0, 1],
    ], dtype=float)
    env = spec.envelope
    box = np.array([env.T_m_N_m, env.omega_m_rad_s, env.twist_rate_rad_s, env.T_hs_N_m, env.T_load_N_m])
    return np.linalg.solve(scaling.S_x, E_phys), box


def input_box(spec: DesignSpec) -> np.ndarray:
    return np.array([spec.envelope.T_m_ref_N_m, spec.envelope.T_hb_N_m])


def noise_radius(params: PowertrainParams, spec: DesignSpec, scaling: Scaling) -> float:
    """n_bar: Euclidean bound of the scaled measurement noise, noise_sigmas std + half a quantum per channel."""
    s = params.sensors
    per_channel = {
        "T_m_N_m": spec.noise_sigmas * s.T_m_noise_std_N_m + 0.5 * s.T_m_quantum_N_m,
        "omega_m_rad_s": spec.noise_sigmas * s.omega_m_noise_std_rad_s + 0.5 * s.omega_m_quantum_rad_s,
        "omega_w_rad_s": spec.noise_sigmas * s.omega_w_noise_std_rad_s + 0.5 * s.omega_w_quantum_rad_s,
    }
    scaled = [per_channel[name] / S for name, S in zip(scaling.output_names, np.diag(scaling.S_y), strict=True)]
    return float(np.linalg.norm(scaled))


def _distinct_models(modes: dict[Mode, ScaledMode], tol: float = 1e-12) -> dict[Mode, Mode]:
    """Each mode mapped to the first mode with the same (A, B, C) (q1 and q3 share one)."""
    rep: dict[Mode, Mode] = {}
    for mode in MODES:
        m = modes[mode]
        for other in rep.values():
            o = modes[other]
            if all(np.allclose(getattr(m, k), getattr(o, k), rtol=tol, atol=0) for k in ("A", "B", "C")):
                rep[mode] = other
                break
        else:
            rep[mode] = mode
    return rep


def mismatch_items(modes: dict[Mode, ScaledMode], observer_mode: Mode, W: np.ndarray, time: str,
                   E: np.ndarray, box: np.ndarray, u_box: np.ndarray) -> list[dict]:
    """The forcing W^T (A_j - A_i) x + W^T (B_j - B_i) u of an error in ``observer_mode`` by a plant in mode j,
    for every j whose model differs, with x in mode j's envelope (T_hs = 0 in the traverse)."""
    Ai, Bi, _ = modes[observer_mode].full(time)
    items = []
    for j in MODES:
        Aj, Bj, _ = modes[j].full(time)
        M = W.T @ (Aj - Ai) @ E
        N = W.T @ (Bj - Bi)
        if not (np.any(M) or np.any(N)):
            continue
        x_box = box.copy()
        if contact_side(j) == 0:
            x_box[ENVELOPE_COORDINATES.index("T_hs_N_m")] = 0.0
        items.append({"plant_mode": j.label, "M": M, "x_box": x_box, "N": N, "u_box": u_box.copy()})
    return items


# -------------------------------------------------------------------------------------------- detection (Prop. 1)


@dataclass(frozen=True)
class DetectionDesign:
    """A deviation generator's gain on its mode's observable subspace and what it certifies."""

    mode: Mode
    time: str
    W: np.ndarray
    A: np.ndarray  # restricted
    B: np.ndarray
    C: np.ndarray
    F: np.ndarray
    L: np.ndarray
    P: np.ndarray
    rate: float  # beta (continuous) or r (discrete)
    noise_forcing_P: float  # W_P
    mismatches: tuple[dict, ...]
    Z0_P: float
    jump_direction: np.ndarray  # W^T e_T_hs: the plant's T_hs jump in the generator's coordinates
    jump_magnitude: float  # the jump (scaled) at the plant's entry into this mode (0: entered continuously)
    J_P: float  # ||P^1/2 W^T e_T_hs|| x jump_magnitude, the part of Z0_P the jump adds
    noise_floor: float
    sigma: float
    lhs: float  # Prop. 1 bound at Delta
    shortest_delay_s: float
    paper_shortest_delay_s: float | None
    lmi: CommonDecayDesign


def design_detection(params: PowertrainParams, spec: DesignSpec, modes: dict[Mode, ScaledMode], scaling: Scaling,
                     time: str) -> dict[Mode, DetectionDesign]:
    """Detection gains for every mode: the largest decay rate under cond(P) <= detection_cond_max."""
    rep = _distinct_models(modes)
    designs: dict[Mode, DetectionDesign] = {}
    for mode in MODES:
        if rep[mode] != mode:
            designs[mode] = _replace_mode(designs[rep[mode]], mode)
            continue
        designs[mode] = certify_detection_gain(params, spec, modes, scaling, time, mode, None)
    return designs


def certify_detection_gain(params: PowertrainParams, spec: DesignSpec, modes: dict[Mode, ScaledMode],
                           scaling: Scaling, time: str, mode: Mode, gain: np.ndarray | None) -> DetectionDesign:
    """Design (``gain=None``) or certify a given gain (an analysis LMI in P only) for ``mode``'s generator, and
    evaluate Prop. 1 for it: Z0 from the envelope, the noise floor, sigma and the shortest certified Delta."""
    opts = LmiOptions(cond_max=spec.lmi.detection_cond_max, gain_norm_max=spec.lmi.detection_gain_norm_max)
    E, box = envelope_map(params, spec, scaling)
    u_box = input_box(spec)
    n_bar = noise_radius(params, spec, scaling)
    sm = modes[mode]
    A, B, F, C = sm.restricted(time)
    try:
        lmi = common_decay_design([ModeBlock(A, C, gain=gain)], time, opts)
    except SynthesisError as err:
        raise SynthesisError(f"{mode.label} ({time}) detection gain: {err}") from None
    L, P = lmi.gains[0], lmi.P
    rate = lmi.rate_per_s if time == "continuous" else lmi.contraction
    d_bar = spec.load_rate_bound_N_m_per_s
    W_P = bounds.noise_forcing_P_norm(P, L, n_bar, F, d_bar)
    mism = mismatch_items(modes, mode, sm.W, time, E, box, u_box)
    jump_dir, jump = detection_jump(spec, scaling, sm.W, mode)
    J_P = bounds.ball_forcing_P_norm(P, jump_dir, jump)
    Z0_P = (bounds.mismatch_forcing_P_norm(P, mism) + W_P) * bounds.ultimate_factor(time, rate) + J_P
    floor = bounds.residual_noise_floor(time, A - L @ C, C, L, F, P, rate, n_bar, d_bar)
    sigma = spec.threshold if spec.threshold is not None else spec.threshold_factor * floor
    lhs = bounds.detection_delay_lhs(C, P, Z0_P, floor, time, rate, spec.detection_delay_s, spec.sample_time_s)
    shortest = bounds.shortest_certified_delay(C, P, Z0_P, floor, time, rate, sigma, spec.sample_time_s)
    paper = None
    if time == "continuous" and sigma > floor:
        Z0_euclid = Z0_P * bounds.spectral_norm(bounds.inv_sqrtm_psd(P))
        paper = bounds.paper_shortest_delay(A - L @ C, C, Z0_euclid, sigma - floor)
    return DetectionDesign(mode, time, sm.W, A, B, C, F, L, P, rate, W_P, tuple(mism), Z0_P, jump_dir, jump, J_P,
                           floor, sigma, lhs, shortest, paper, lmi)


def detection_jump(spec: DesignSpec, scaling: Scaling, W: np.ndarray, mode: Mode) -> tuple[np.ndarray, float]:
    r"""The plant's T_hs jump at its entry into ``mode``, as it reaches the generator's error: (direction, size).

    Entering contact is an impact: T_hs jumps from 0 by at most the envelope's ``T_hs_jump_N_m`` while the
    generator's estimate does not, so the error at the entry is the ultimate bound in the other mode plus
    ``W^T e_{T_hs}`` times the scaled jump, and Prop. 1's

    .. math::

        Z_{0,P} = (V_P + W_P)\, u + \|P^{1/2} W^T e_{T_{hs}}\| \, \frac{T_{hs,jump}}{S_{T_{hs}}}

    (``u = 1 / beta`` or ``1 / (1 - r)``). The traverse is entered continuously (T_hs passes through 0): size 0.
    """
    i_hs = scaling.state_names.index("T_hs_N_m")
    direction = W.T @ np.eye(W.shape[0])[:, [i_hs]]
    size = spec.envelope.T_hs_jump_N_m / scaling.S_x[i_hs, i_hs] if contact_side(mode) != 0 else 0.0
    return direction, float(size)


def _replace_mode(d: DetectionDesign, mode: Mode) -> DetectionDesign:
    from dataclasses import replace

    return replace(d, mode=mode)


def explain_detection_failure(designs: dict[Mode, DetectionDesign], spec: DesignSpec, time: str) -> str | None:
    """One line naming the mode, the inequality, the best achievable value and what would make it feasible."""
    failing = [d for d in designs.values() if d.lhs > d.sigma]
    for d in sorted(failing, key=lambda d: -d.shortest_delay_s)[:1]:
        mode = d.mode
        rate_txt = (f"beta_max = {d.rate:.4g} 1/s" if time == "continuous"
                    else f"r_min = {d.rate:.4g} ({-math.log(d.rate) / spec.sample_time_s:.4g} 1/s)")
        need = ("no Delta works at this sigma (the noise floor exceeds it): raise the threshold or lower the noise"
                if not math.isfinite(d.shortest_delay_s)
                else f"Prop. 1 needs Delta >= {d.shortest_delay_s * 1e3:.3g} ms at sigma = {d.sigma:.4g}")
        return (f"{mode.label} ({time}): {rate_txt} under cond(P) <= {spec.lmi.detection_cond_max:g}; "
                f"Prop. 1 bound {d.lhs:.4g} > sigma {d.sigma:.4g} at Delta = {spec.detection_delay_s * 1e3:g} ms; "
                f"{need}; a larger lmi.detection_cond_max or a smaller envelope shortens it")
    return None


# -------------------------------------------------------------------------------------------- estimation (dwell)


@dataclass(frozen=True)
class EstimationDesign:
    """The continuous-state observer: one gain per mode on its subspace, a common Lyapunov matrix P."""

    time: str
    P: np.ndarray
    gains: dict[Mode, np.ndarray]  # (n x p) in the full scaled coordinates (zero rows off the subspace)
    closed_loops: dict[Mode, np.ndarray]  # full-space closed loop A - G C (zero T_hs rows in the traverse)
    rate: float
    mu: float
    window_growth: float
    V_P: float
    W_P: float
    J_P: float
    rho: float
    Z: float
    rho_required: float
    resets: tuple[tuple[int, int, np.ndarray], ...]
    mismatches: dict[Mode, tuple[dict, ...]]
    lmi: CommonDecayDesign
    decoupled: tuple[int, ...]
    method: str = "least_gain"
    entry_gains: dict[Mode, tuple[np.ndarray, ...]] | None = None  # full scaled coordinates, per mode
    entry: tuple[float, float] | None = None  # (contract, accumulation) of bounds.entry_schedule_terms
    note: str = ""  # why this method was used when another was asked for
    loaded_gains: dict[Mode, np.ndarray] | None = None  # the steady gain under tyre load (kalman.loaded)
    impact: bounds.ImpactCycle | None = None  # the entry into contact confirmed by the impact (discrete)
    impact_reset: np.ndarray | None = None  # R_imp (bounds.impact_reset_map)
    impact_shaft_torque: bool = DEFAULT_IMPACT_SHAFT_TORQUE  # the runtime options it was certified for
    impact_backdate_samples: int = DEFAULT_IMPACT_BACKDATE_SAMPLES
    # discrete: every switch identified at any time, each window bounded by a torque (scaled): out of contact, into
    # contact; their forcings per contact mode, (directions, box) per unit torque (certificates.band.loss_forcing,
    # entry_forcing); and (V_S, V_W, J_W, g1) of bounds.dwell_time_bound
    window_torques: tuple[float, float] | None = None
    window_forcings: tuple[dict[Mode, tuple[np.ndarray, np.ndarray]], ...] | None = None
    windows: tuple[float, float, float, float] | None = None


def measurement_noise_covariance(params: PowertrainParams, scaling: Scaling) -> np.ndarray:
    """R: the scaled sensor-noise covariance per sample (std^2 + quantum^2 / 12 per channel, independent)."""
    s = params.sensors
    var = {
        "T_m_N_m": s.T_m_noise_std_N_m**2 + s.T_m_quantum_N_m**2 / 12.0,
        "omega_m_rad_s": s.omega_m_noise_std_rad_s**2 + s.omega_m_quantum_rad_s**2 / 12.0,
        "omega_w_rad_s": s.omega_w_noise_std_rad_s**2 + s.omega_w_quantum_rad_s**2 / 12.0,
    }
    S_y = np.diag(scaling.S_y)
    return np.diag([var[name] / S**2 for name, S in zip(scaling.output_names, S_y, strict=True)])


def kalman_gains(params: PowertrainParams, spec: DesignSpec, mode: ScaledMode, scaling: Scaling, time: str,
                 T_load_process_noise: float | None = None) -> tuple[np.ndarray, tuple[np.ndarray, ...]]:
    """The steady-state Kalman gain of ``mode`` on its observable subspace, and the entry schedule (discrete).

    ``T_load_process_noise`` replaces the spec's T_load intensity (the loaded gain, ``kalman.loaded``).

    Scaled coordinates. Discrete: the predictor gain ``G = A K`` of ``x+ = A x + B u + G (y - C x)`` (the update
    the runtime runs), with ``K = P C^T (C P C^T + R)^-1`` from the Riccati equation with ``Q = q T_s`` (q the
    spec's process-noise intensities) and R the sensor-noise covariance; the schedule is the Riccati recursion
    from ``P_0 = diag(entry_std^2)`` for ``entry_samples`` samples, at most ``(D - Delta) / T_s``. Continuous:
    ``G = P C^T R_c^-1`` with ``R_c = R T_s`` (the spectral density of the sampled noise), no schedule.
    """
    from scipy.linalg import solve_continuous_are, solve_discrete_are

    k = spec.kalman
    Sx = np.diag(scaling.S_x)
    names = scaling.state_names
    q = np.array([T_load_process_noise if (n == "T_load_N_m" and T_load_process_noise is not None)
                  else getattr(k.process_noise, n) for n in names]) / Sx**2
    p0 = (np.array([getattr(k.entry_std, n) for n in names]) / Sx) ** 2
    A, _, _, C = mode.restricted(time)
    W = mode.W
    Q = W.T @ np.diag(q) @ W
    R = measurement_noise_covariance(params, scaling)
    Ts = spec.sample_time_s
    try:
        if time == "continuous":
            Rc = R * Ts
            P = solve_continuous_are(A.T, C.T, Q, Rc)
            return P @ C.T @ np.linalg.inv(Rc), ()
        Qd = Q * Ts
        P = solve_discrete_are(A.T, C.T, Qd, R)
    except (np.linalg.LinAlgError, ValueError) as err:
        raise SynthesisError(f"{mode.mode.label} ({time}): no stabilising Kalman gain for the spec's process and "
                             f"sensor noise ({err}); give the unobserved states some process noise") from None
    G = A @ P @ C.T @ np.linalg.inv(C @ P @ C.T + R)
    schedule = []
    Pk = W.T @ np.diag(p0) @ W
    room = bounds.right_mode_samples(spec.min_dwell_s, spec.detection_delay_s, Ts)
    for _ in range(min(k.entry_samples, room)):
        K = Pk @ C.T @ np.linalg.inv(C @ Pk @ C.T + R)
        schedule.append(A @ K)
        Pk = A @ (Pk - K @ C @ Pk) @ A.T + Qd
        Pk = 0.5 * (Pk + Pk.T)
    return G, tuple(schedule)


def design_estimation(params: PowertrainParams, spec: DesignSpec, modes: dict[Mode, ScaledMode], scaling: Scaling,
                      time: str) -> EstimationDesign:
    """Estimation gains G_i with a common P and the dwell-time ultimate bound.

    Candidates: P with the reset coordinates decoupled (mu = 1, no growth while T_hs is held) or unstructured; the
    least gain at ``estimation_rate_per_s``, then (only if none certifies) the fastest rate. Among those meeting
    rho <= e^(-lambda_req D) the one with the least noise forcing is kept; if none, the smallest rho.
    """
    candidates = []
    errors = []
    fallback_note = ""
    kalman_cache: dict = {}  # the Kalman gains do not depend on the P structure tried: solved once per mode
    if spec.estimation_method == "kalman" and time == "discrete":
        # the runtime's family; the continuous family (the paper's setting, not run) keeps the LMI design. With a
        # tyre-load schedule first: its loaded gains share P with the free-rolling ones, which can cost the entry
        # schedule's contraction in that P; if no such design meets the dwell time, the schedule is dropped
        # (a warning) before the LMI design is
        schedules = (True, False) if spec.kalman.loaded is not None else (False,)
        for scheduled in schedules:
            tried = []
            for decouple in (True, False):
                try:
                    family = design_estimation_gains(params, spec, modes, scaling, time, decouple, True,
                                                     kalman=True, load_schedule=scheduled,
                                                     kalman_cache=kalman_cache)
                    tried.append(certify_dwell_time(params, spec, modes, scaling, family))
                except SynthesisError as err:
                    errors.append(str(err))
            candidates += tried
            meeting = [e for e in tried if e.rho <= e.rho_required]
            if meeting:
                chosen = min(meeting, key=lambda e: e.W_P)
                if scheduled or spec.kalman.loaded is None:
                    return chosen
                best = min((e for e in candidates if e.loaded_gains is not None), key=lambda e: e.rho, default=None)
                return _noted(chosen, (
                    "the tyre-load schedule of the steady gain does not meet the dwell-time requirement"
                    + (f" (best rho = {best.rho:.4g} > e^(-lambda_req D) = {best.rho_required:.4g})" if best else "")
                    + ": one steady Kalman gain (kalman.process_noise) is used at every load; a lower "
                    "kalman.loaded.T_load_process_noise, or a lower convergence_rate_per_s, lets it certify"))
        # no Kalman design meets the dwell-time requirement: fall back to the LMI design below, and say so
        best = min(candidates, key=lambda e: e.rho) if candidates else None
        fallback_note = (
            f"no Kalman design meets the dwell-time requirement (best rho = {best.rho:.4g} > "
            f"e^(-lambda_req D) = {best.rho_required:.4g}): the LMI least-gain design is used, whose T_hs^ is far "
            "noisier; a shorter detection_delay_s or min_dwell_s, or a lower convergence_rate_per_s, lets the Kalman "
            "design certify" if best is not None else f"no Kalman design: {errors[0] if errors else ''}")
        candidates = []
    # first the least gain at the design rate (smooth estimates); only if no such P meets the dwell-time
    # requirement, the fastest rate the cond bound allows
    for fastest in (False, True):
        for decouple in (True, False):
            try:
                family = design_estimation_gains(params, spec, modes, scaling, time, decouple, fastest)
                candidates.append(certify_dwell_time(params, spec, modes, scaling, family))
            except SynthesisError as err:
                errors.append(str(err))
        meeting = [e for e in candidates if e.rho <= e.rho_required]
        if meeting:
            return _noted(min(meeting, key=lambda e: e.W_P), fallback_note)  # the least noise that certifies
    if not candidates:
        raise SynthesisError(errors[0])
    return _noted(min(candidates, key=lambda e: e.rho), fallback_note)


def _noted(design: EstimationDesign, note: str) -> EstimationDesign:
    from dataclasses import replace

    return replace(design, note=note) if note else design


@dataclass(frozen=True)
class EstimationGains:
    """A family of estimation gains with a common Lyapunov matrix P, before its dwell-time bound.

    Everything is in the full scaled observer coordinates (zero rows off a mode's subspace).
    """

    time: str
    P: np.ndarray
    gains: dict[Mode, np.ndarray]  # the steady gain per mode (n x p)
    closed_loops: dict[Mode, np.ndarray]  # A - G C on the mode's subspace model (zero T_hs rows in the traverse)
    loaded_gains: dict[Mode, np.ndarray] | None  # the steady gain under tyre load (kalman.loaded), sharing P
    rate: float  # the common decay rate (continuous, 1/s) or contraction (discrete, per sample)
    entry_gains: dict[Mode, tuple[np.ndarray, ...]]  # the entry schedule per mode (empty without one)
    entry_closed_loops: dict[Mode, list[np.ndarray]]  # A - G_k C of the schedule, same model as closed_loops
    lmi: CommonDecayDesign
    decoupled: tuple[int, ...]  # coordinates decoupled in P (T_hs: held in the traverse)
    method: str  # "kalman" or "least_gain"


def design_estimation_gains(params: PowertrainParams, spec: DesignSpec, modes: dict[Mode, ScaledMode],
                            scaling: Scaling, time: str, decouple: bool, fastest: bool, kalman: bool = False,
                            load_schedule: bool = True, kalman_cache: dict | None = None) -> EstimationGains:
    """Design one family of estimation gains G_i with a common P (one gain per distinct model).

    Parameters
    ----------
    params, spec
        The plant parameters and the design spec.
    modes, scaling
        The scaled mode models and their scaling (:func:`scaled_modes`).
    time
        ``"continuous"`` or ``"discrete"``.
    decouple
        Decouple in P the coordinates outside some mode's subspace (T_hs), so that its reset is non-expansive.
    fastest
        The fastest common rate the cond bound allows; otherwise the least gain at ``estimation_rate_per_s``.
    kalman
        Certify the steady Kalman gains and their entry schedules (:func:`kalman_gains`) instead of designing the
        gains (an analysis LMI in P only).
    load_schedule
        With ``kalman`` in discrete time and ``spec.kalman.loaded``: add the loaded gains, sharing P.
    kalman_cache
        Kalman gains already solved for these ``params, spec, modes, scaling`` (by mode, time and T_load
        intensity), shared by the families a design tries; filled with those solved here.

    Returns
    -------
    EstimationGains
        The family: gains, closed loops, entry schedules, P and its rate.

    Raises
    ------
    SynthesisError
        If the LMI has no solution, or (``kalman``) a mode has no stabilising Kalman gain.
    """
    opts = LmiOptions(cond_max=spec.lmi.estimation_cond_max, gain_norm_max=spec.lmi.estimation_gain_norm_max)
    rep = _distinct_models(modes)
    distinct = [m for m in MODES if rep[m] == m]
    blocks, schedules, loaded_o = _estimation_blocks(params, spec, modes, scaling, time, distinct, kalman,
                                                     load_schedule, {} if kalman_cache is None else kalman_cache)
    # coordinates outside some mode's subspace (T_hs: reset to 0 in the traverse) are decoupled in P, so that the
    # reset is non-expansive (mu = 1) and the T_hs error neither grows nor shrinks while it is held
    covered = np.min([np.sum(modes[m].W**2, axis=1) for m in MODES], axis=0)
    decoupled = tuple(int(j) for j in np.flatnonzero(covered < 0.5)) if decouple else ()
    # a fixed design rate with the least gain (noise), not the fastest rate: the estimate must be smooth
    q = spec.estimation_rate_per_s * (1.0 if time == "continuous" else spec.sample_time_s)
    try:
        if fastest:
            lmi = common_decay_design(blocks, time, opts, decoupled=decoupled)
        else:
            lmi = decay_design_at(blocks, time, q, opts, decoupled=decoupled)
    except SynthesisError as err:
        raise SynthesisError(f"estimation gains ({time}, common P): {err}") from None
    gains: dict[Mode, np.ndarray] = {}
    closed: dict[Mode, np.ndarray] = {}
    for mode in MODES:
        k = distinct.index(rep[mode])
        sm = modes[mode]
        G_full = sm.W @ lmi.gains[k]
        Afull, _, _ = sm.full(time)
        W = sm.W
        A_restricted_full = W @ (W.T @ Afull @ W) @ W.T  # the observer's model: nothing off the subspace
        gains[mode] = G_full
        closed[mode] = A_restricted_full - G_full @ sm.C
    loaded = {m: modes[m].W @ loaded_o[rep[m]] for m in MODES} if loaded_o else None
    rate = lmi.rate_per_s if time == "continuous" else lmi.contraction
    entry_gains: dict[Mode, tuple[np.ndarray, ...]] = {}
    entry_closed: dict[Mode, list[np.ndarray]] = {}
    for mode in MODES:
        sm = modes[mode]
        entry_gains[mode] = tuple(sm.W @ G_o for G_o in schedules.get(rep[mode], ()))
        # the same restricted model as the steady closed loop: closed[mode] + G C
        entry_closed[mode] = [closed[mode] + gains[mode] @ sm.C - G @ sm.C for G in entry_gains[mode]]
    return EstimationGains(time, lmi.P, gains, closed, loaded, rate, entry_gains, entry_closed, lmi, decoupled,
                           "kalman" if kalman else "least_gain")



def _estimation_blocks(params: PowertrainParams, spec: DesignSpec, modes: dict[Mode, ScaledMode], scaling: Scaling,
                       time: str, distinct: list[Mode], kalman: bool, load_schedule: bool, cache: dict
                       ) -> tuple[list[ModeBlock], dict[Mode, tuple[np.ndarray, ...]], dict[Mode, np.ndarray]]:
    """The LMI's blocks of :func:`design_estimation_gains`, one per ``distinct`` mode (with its steady Kalman
    gain fixed if ``kalman``), then one per loaded gain; and the entry schedules and loaded gains on the modes'
    subspaces. ``cache``: the Kalman gains by ``(mode, time, T_load intensity)``, read and filled."""

    def kalman_of(mode: Mode, T_load_process_noise: float | None = None) -> tuple[np.ndarray, tuple[np.ndarray, ...]]:
        key = (mode, time, T_load_process_noise)
        if key not in cache:
            cache[key] = kalman_gains(params, spec, modes[mode], scaling, time, T_load_process_noise)
        return cache[key]

    blocks = []
    schedules: dict[Mode, tuple[np.ndarray, ...]] = {}
    loaded_o: dict[Mode, np.ndarray] = {}
    loaded_spec = spec.kalman.loaded if kalman and time == "discrete" and load_schedule else None
    for mode in distinct:
        A, _, _, C = modes[mode].restricted(time)
        gain = None
        if kalman:
            gain, schedules[mode] = kalman_of(mode)
            if loaded_spec is not None:
                loaded_o[mode], _ = kalman_of(mode, loaded_spec.T_load_process_noise)
        blocks.append(ModeBlock(A, C, modes[mode].W, gain=gain))
    # the loaded gains share P with the free-rolling ones: every blend of the two is then certified as well
    for mode in loaded_o:
        A, _, _, C = modes[mode].restricted(time)
        blocks.append(ModeBlock(A, C, modes[mode].W, gain=loaded_o[mode]))
    return blocks, schedules, loaded_o

def certify_dwell_time(params: PowertrainParams, spec: DesignSpec, modes: dict[Mode, ScaledMode], scaling: Scaling,
                       family: EstimationGains, impact_shaft_torque: bool = DEFAULT_IMPACT_SHAFT_TORQUE,
                       impact_backdate_samples: int = DEFAULT_IMPACT_BACKDATE_SAMPLES) -> EstimationDesign:
    """The dwell-time ultimate bound of a gain family: rho (required: ``rho <= e^(-lambda_req D)``) and Z.

    Evaluates the switching gain mu of the observer's resets, the worst growth and forcing over the detection
    window, the forcing of the mismatch between modes (V_P), of the noise (W_P) and of the T_hs jump (J_P), the
    entry schedule's terms and (discrete) the impact's reset and back-dated re-run (:func:`impact_cycle`), then
    :func:`certificates.bounds.dwell_time_bound`.

    Parameters
    ----------
    params, spec
        The plant parameters and the design spec (envelope, noise, dwell time, detection delay).
    modes, scaling
        The scaled mode models and their scaling (:func:`scaled_modes`).
    family
        The gains (:func:`design_estimation_gains`).
    impact_shaft_torque, impact_backdate_samples
        The runtime's impact settings the certificate covers (written to the gain file's runtime constants):
        discrete family, an entry into contact confirmed by the impact is a cycle of its own
        (:func:`impact_cycle`).

    Returns
    -------
    EstimationDesign
        The family with its certificate.

    Raises
    ------
    SynthesisError
        If the family has loaded gains and its common P does not contract.
    """
    time, P, gains, closed, loaded, rate = (family.time, family.P, family.gains, family.closed_loops,
                                            family.loaded_gains, family.rate)
    entry_gains = family.entry_gains
    # switching gain: the observer resets T_hs^ := 0 when it enters a mode whose subspace excludes it
    n = P.shape[0]
    resets = []
    for a, i in enumerate(MODES):
        for b, j in enumerate(MODES):
            if i == j:
                continue
            R = modes[i].W @ modes[i].W.T if modes[i].W.shape[1] < n else np.eye(n)
            resets.append((a, b, R))
    mu = bounds.switching_gain_mu([P, P, P], resets)
    vertices = [closed[m] for m in MODES] + ([closed[m] + (gains[m] - loaded[m]) @ modes[m].C for m in MODES]
                                             if loaded else [])
    if loaded and not 0.0 <= rate < 1.0:
        raise SynthesisError(f"estimation gains ({time}, common P): the free-rolling and loaded gains share no P "
                             f"that contracts (r = {rate:.6g})")
    growth, forcing = bounds.worst_window(time, vertices, P, spec.detection_delay_s, spec.sample_time_s,
                                          rate if loaded else None)
    E, box = envelope_map(params, spec, scaling)
    u_box = input_box(spec)
    eye = np.eye(n)
    mism = {m: tuple(mismatch_items(modes, m, eye, time, E, box, u_box)) for m in MODES}
    V_P = max(bounds.mismatch_forcing_P_norm(P, list(v)) for v in mism.values())
    n_bar = noise_radius(params, spec, scaling)
    F = modes[Mode.POSITIVE_CONTACT].full(time)[2]
    W_P = max(bounds.noise_forcing_P_norm(P, G, n_bar, F, spec.load_rate_bound_N_m_per_s)
              for G in list(gains.values()) + (list(loaded.values()) if loaded else []))
    i_hs = scaling.state_names.index("T_hs_N_m")
    J_P = bounds.ball_forcing_P_norm(P, eye[:, [i_hs]], spec.envelope.T_hs_jump_N_m / scaling.S_x[i_hs, i_hs])
    entry = None
    if any(entry_gains.values()):
        entry = bounds.worst_entry_schedule_terms(
            P, [(family.entry_closed_loops[m], list(entry_gains[m])) for m in MODES], [closed[m] for m in MODES],
            n_bar, F, spec.load_rate_bound_N_m_per_s, W_P, rate,
            bounds.right_mode_samples(spec.min_dwell_s, spec.detection_delay_s, spec.sample_time_s),
            steady_varies=loaded is not None)
    impact, R_imp = None, None
    if time == "discrete" and (impact_shaft_torque or impact_backdate_samples > 0):
        R_imp, impact = impact_cycle(params, spec, modes, scaling, family, W_P, entry, impact_shaft_torque,
                                     impact_backdate_samples)
    windows = None
    if time == "discrete":
        from hybridcert.certificates.band import entry_forcing, loss_forcing

        S_hs, Ts = scaling.S_x[i_hs, i_hs], spec.sample_time_s
        contact = [m for m in MODES if contact_side(m) != 0]
        torques = (spec.envelope.loss_window_torque_N_m / S_hs, spec.envelope.entry_window_torque_N_m / S_hs)
        forcings = ({m: loss_forcing(modes[m].A, i_hs, Ts) for m in contact},
                    {m: entry_forcing(modes[Mode.TRAVERSE].A, modes[m].A, i_hs, Ts) for m in contact})
        windows = bounds.any_time_windows(P, vertices, i_hs, (list(forcings[0].values()), torques[0]),
                                          (list(forcings[1].values()), torques[1]))
    rho, Z = bounds.dwell_time_bound(
        time=time, rate=rate, window_growth=growth, window_forcing=forcing, mu=mu, dwell_s=spec.min_dwell_s,
        delay_s=spec.detection_delay_s, sample_time_s=spec.sample_time_s, V_P=V_P, W_P=W_P, J_P=J_P,
        P_inv_sqrt_norm=bounds.spectral_norm(bounds.inv_sqrtm_psd(P)), entry=entry, impact=impact, windows=windows,
    )
    rho_required = math.exp(-spec.convergence_rate_per_s * spec.min_dwell_s)
    return EstimationDesign(time, P, gains, closed, rate, mu, growth, V_P, W_P, J_P, rho, Z, rho_required,
                            tuple(resets), mism, family.lmi, family.decoupled, family.method,
                            entry_gains if entry is not None else None, entry, loaded_gains=loaded,
                            impact=impact, impact_reset=R_imp, impact_shaft_torque=impact_shaft_torque,
                            impact_backdate_samples=impact_backdate_samples,
                            window_torques=torques if windows else None,
                            window_forcings=forcings if windows else None, windows=windows)


def impact_cycle(params: PowertrainParams, spec: DesignSpec, modes: dict[Mode, ScaledMode], scaling: Scaling,
                 family: EstimationGains, W_P: float, entry: tuple[float, float] | None, shaft_torque: bool,
                 backdate: int) -> tuple[np.ndarray, bounds.ImpactCycle]:
    r"""The cycle of an entry into contact confirmed by the impact, as the runtime runs it (discrete family).

    The runtime resets ``T_hs^ := c (omega_m^ / i - omega_w^)`` (``R_imp``, :func:`bounds.impact_reset_map`) on
    the estimate stored ``b = impact_backdate_samples`` samples before the confirmation, and re-runs those samples
    with the contact estimator's entry schedule; the stay after the reset is then ``n_right + beta`` samples of
    ``F_0, F_1, ...`` (the schedule, then the steady closed loops), ``beta = min(b, age)`` the samples re-run.
    Every ``beta`` in ``0..b`` is covered (:func:`bounds.impact_stay_terms`); per contact mode:

    .. math::

        \text{contract} = \sup \|P^{1/2} S \cdots F_{b-1} \cdots F_0 R_{imp} P^{-1/2}\|, \quad
        K = \sup \|P^{1/2} S \cdots F_0 e_{T_{hs}}\| \frac{T_{hs,jump} + c\, \omega_{rel,max}}{S_{T_{hs}}}

    the forcing of the error map ``e^+ = R_imp e + e_T_hs (T_hs - h x)`` carried through the stay.

    Returns
    -------
    R_imp : (n, n) numpy.ndarray
    cycle : bounds.ImpactCycle
    """
    P, closed, gains, loaded, rate = family.P, family.closed_loops, family.gains, family.loaded_gains, family.rate
    n = P.shape[0]
    names = scaling.state_names
    i_hs, i_wm, i_ww = (names.index(k) for k in ("T_hs_N_m", "omega_m_rad_s", "omega_w_rad_s"))
    S = np.diag(scaling.S_x)
    d = params.driveline
    R = bounds.impact_reset_map(n, i_hs, i_wm, i_ww, damping_N_m_s_per_rad=d.half_shaft_damping_N_m_s_per_rad,
                                gear_ratio=d.gear_ratio, S_T_hs=S[i_hs], S_omega_m=S[i_wm], S_omega_w=S[i_ww],
                                shaft_torque=shaft_torque)
    e_hs = np.eye(n)[:, [i_hs]]
    n_right = bounds.right_mode_samples(spec.min_dwell_s, spec.detection_delay_s, spec.sample_time_s)
    terms = []
    for m in MODES:
        if contact_side(m) == 0:
            continue
        vertices = [closed[m]] + ([closed[m] + (gains[m] - loaded[m]) @ modes[m].C] if loaded else [])
        terms.append(bounds.impact_stay_terms(P, R, e_hs, list(family.entry_closed_loops[m]), vertices, rate,
                                              n_right, backdate, loaded is not None))
    noise = entry[1] if entry is not None else W_P * bounds.ultimate_factor("discrete", rate)
    magnitude = bounds.impact_forcing_magnitude(
        entry_torque_N_m=spec.envelope.entry_window_torque_N_m, twist_rate_rad_s=spec.envelope.twist_rate_rad_s,
        damping_N_m_s_per_rad=d.half_shaft_damping_N_m_s_per_rad, S_T_hs=S[i_hs], shaft_torque=shaft_torque,
        T_hs_max_N_m=spec.envelope.T_hs_N_m)
    cycle = bounds.ImpactCycle(
        contract=max(t[0] for t in terms), noise_sum=noise, forcing_gain=max(t[1] for t in terms),
        forcing_magnitude=magnitude, reset_gain=bounds.spectral_norm(bounds.sqrtm_psd(P) @ e_hs),
        mu=bounds.switching_gain_mu([P], [(0, 0, R)]))
    return R, cycle
