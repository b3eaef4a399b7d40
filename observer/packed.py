"""The packed observer: a gain document (and the runtime options) as the arrays and named constants the step needs.

:func:`pack` is the one place where the discrete-time generators and estimators of a
:class:`~hybridcert.observer.gainfile.GainDocument` become the stacked recursions the step runs. The numpy runtime
(:class:`~hybridcert.observer.runtime.HybridStateObserver`) and the C generator (:mod:`hybridcert.observer.codegen`)
both consume the :class:`PackedObserver` value, so they cannot drift apart. State indices are found by the state
names of ``coordinates.states``; no index is assumed.

The packed vectors are ``vg = [z_contact, z_traverse, u, y~, 1]`` (generator bank) and ``ve = [x~, u, y~, 1]``
(estimator); every packed matrix is ``[state | u | y~ | offset]``, the last column the per-sample offset ``F d0``
of the known mean load rate ``d0`` (``runtime.load_rate_offset_N_m_per_s``), which multiplies the constant 1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from hybridcert.observer.gainfile import MODE_LABELS, GainDocument, GainFileError, runtime_impact_settings

if TYPE_CHECKING:
    from hybridcert.observer.runtime import ObserverOptions

MEASURED_OUTPUTS: tuple[str, ...] = ("T_m_N_m", "omega_m_rad_s", "omega_w_rad_s")
"""The outputs the step measures, in the order of its arguments (and of the log columns)."""

N_INPUTS = 2
"""``u = [T_m_ref, T_hb]``."""

SQRT_HALF_PI = math.sqrt(math.pi / 2.0)


@dataclass(frozen=True)
class GuardConstants:
    """The constants of the guard "T_hs would change sign" (runtime ``_guard``), per sample.

    Attributes
    ----------
    filter_samples : int
        N, the moving mean's length.
    lag_samples : int
        N // 2, the filter's lag (back-dating the relative-speed integral).
    i_T_hs : int
        The index of T_hs in the state.
    S_T_hs : float
        Its scale [N m per scaled unit].
    a_omega_m : float
        ``S_x[omega_m] / i * T_s``: scaled motor speed to relative-speed increment [rad].
    a_omega_w : float
        ``S_x[omega_w] * T_s``.
    min_margin_N_m, max_margin_N_m : float
        The margin's bounds.
    noise_factor : float
        ``guard_noise_factor * sqrt(pi / 2)`` (the mean absolute value to a standard deviation).
    theta_margin_rad : float
        The relative-speed integral's threshold (0: off).
    noise_weight : float
        ``1 / guard_noise_time_constant_samples``, the noise estimate's update weight.
    """

    filter_samples: int
    lag_samples: int
    i_T_hs: int
    S_T_hs: float
    a_omega_m: float
    a_omega_w: float
    min_margin_N_m: float
    max_margin_N_m: float
    noise_factor: float
    theta_margin_rad: float
    noise_weight: float

    def as_tuple(self) -> tuple:
        """The fields in order (unpacked once per sample by the runtime's guard)."""
        return (self.filter_samples, self.lag_samples, self.i_T_hs, self.S_T_hs, self.a_omega_m, self.a_omega_w,
                self.min_margin_N_m, self.max_margin_N_m, self.noise_factor, self.theta_margin_rad,
                self.noise_weight)


@dataclass(frozen=True)
class LoadSchedule:
    """The steady gain's tyre-load schedule: ``G`` below ``|T_load^| = low``, ``G_loaded`` above ``low + width``.

    Attributes
    ----------
    i_T_load : int
        The index of T_load in the state.
    S_T_load : float
        Its scale [N m per scaled unit].
    low_N_m, width_N_m : float
        Where the blend starts, and ``high - low``.
    """

    i_T_load: int
    S_T_load: float
    low_N_m: float
    width_N_m: float


@dataclass(frozen=True)
class BandConstants:
    """The gain file's T_hs error band and standard deviation, as the step reads them (``error_band``).

    Attributes
    ----------
    band, std : dict of str to tuple of float
        Per mode, by age since the observer's entry [N m] (the last entry for every later age).
    std_loaded : dict of str to float
        Per mode, the steady standard deviation with the loaded gain (the blend's other end).
    steady_age : dict of str to int
        Per mode, the age from which the steady gain (and its tyre-load blend) runs: the entry schedule's length.
    traverse_window_N_m : float
        The band in the traverse once the plant may have hit a flank.
    after_samples : int
        ``switch_possible_after_samples - 1``: the age from which the plant may have left the identified mode.
    loss_step_N_m : float
        The most ``|T_hs|`` can be at the last sample before contact is lost.
    loss_margin_N_m : float
        How far ``side T_hs^`` can be above the band while the plant is in the gap, not yet identified: after a
        possible loss, ``|T_hs^|`` bounds the error while ``side T_hs^`` is within the band plus this.
    length : int
        The longest table.
    """

    band: dict[str, tuple[float, ...]]
    std: dict[str, tuple[float, ...]]
    std_loaded: dict[str, float]
    steady_age: dict[str, int]
    traverse_window_N_m: float
    after_samples: int
    loss_step_N_m: float
    loss_margin_N_m: float
    length: int


@dataclass(frozen=True)
class InertiaConstants:
    """The motor inertia's identification in the traverse and the estimator models it blends (``motor_inertia``).

    Attributes
    ----------
    dMe_low, dMe_high : dict of str to array
        Per mode, the packed change of the estimator at the interval's ends, ``[A_end - A | B_end - B | 0 | 0]``
        (n_x, n_x + 6): the estimator of the estimated inertia is the file's packed matrix plus ``s`` times it.
    theta_nominal, theta_low, theta_high : float
        ``1 / J_m`` nominal and at the interval's ends (``theta_low = 1 / lower`` is the largest).
    prior_information : float
        ``1 / var`` of the prior on ``1 / J_m`` (a uniform draw in the interval).
    b_m : float
        The motor's viscous friction [N m s/rad].
    b_m_uncertainty : float
        The most it may be off [N m s/rad] (the parameter box's half width; 0 outside it).
    information_per_sum : float
        ``1 / sigma^2``: the fit's information is the regressor's centred sum of squares times this.
    forgetting : float
        Weight of the earlier information per traverse.
    trim_start, trim_end, min_samples : int
        Samples left out at the start and the end of a traverse, and the fewest a fit uses.
    """

    dMe_low: dict[str, np.ndarray]
    dMe_high: dict[str, np.ndarray]
    theta_nominal: float
    theta_low: float
    theta_high: float
    prior_information: float
    b_m: float
    b_m_uncertainty: float
    information_per_sum: float
    forgetting: float
    trim_start: int
    trim_end: int
    min_samples: int


def _inertia_constants(document: GainDocument) -> InertiaConstants | None:
    mi = document.motor_inertia
    if mi is None or not mi.upper_kg_m2 > mi.lower_kg_m2:  # nothing to identify in an interval of zero width
        return None
    dlow, dhigh = {}, {}
    for label in MODE_LABELS:
        e = document.modes[label].estimation_discrete
        n_x, n_u = e.B.shape
        pad = np.zeros((n_x, 6 - n_u))
        dlow[label] = _frozen(np.hstack([mi.A_low[label] - e.A, mi.B_low[label] - e.B, pad]))
        dhigh[label] = _frozen(np.hstack([mi.A_high[label] - e.A, mi.B_high[label] - e.B, pad]))
    t_low, t_high = 1.0 / mi.lower_kg_m2, 1.0 / mi.upper_kg_m2
    width = t_low - t_high
    return InertiaConstants(
        dMe_low=dlow, dMe_high=dhigh, theta_nominal=1.0 / mi.nominal_kg_m2, theta_low=t_low, theta_high=t_high,
        prior_information=12.0 / (width * width) if width > 0 else math.inf, b_m=mi.viscous_friction_N_m_s_per_rad,
        b_m_uncertainty=mi.viscous_friction_uncertainty_N_m_s_per_rad,
        information_per_sum=1.0 / mi.omega_m_noise_std_rad_s**2, forgetting=mi.forgetting,
        trim_start=mi.trim_start_samples, trim_end=mi.trim_end_samples, min_samples=mi.min_samples)


def _band_constants(document: GainDocument, entry_lengths: dict[str, int]) -> BandConstants | None:
    """The band the step outputs: over the gain file's parameter box when the file has one (``error_band.robust``:
    it holds for a plant anywhere in the box, which the real car is, not for the file's parameters alone), else the
    nominal band."""
    eb = document.error_band
    if eb is None:
        return None
    r = eb.robust
    band = r["band_N_m"] if r is not None else eb.band_N_m
    std_loaded = {label: float(eb.std_loaded_N_m.get(label, eb.std_N_m[label][-1])) for label in MODE_LABELS}
    return BandConstants(
        band={k: tuple(float(v) for v in band[k]) for k in MODE_LABELS},
        std={k: tuple(float(v) for v in eb.std_N_m[k]) for k in MODE_LABELS}, std_loaded=std_loaded,
        steady_age=dict(entry_lengths),
        traverse_window_N_m=float(r["traverse_window_N_m"] if r is not None else eb.traverse_window_N_m),
        after_samples=max(0, int(eb.switch_possible_after_samples) - 1), loss_step_N_m=float(eb.loss_step_N_m),
        loss_margin_N_m=float(r["loss_margin_N_m"] if r is not None else eb.loss_margin_N_m),
        length=max(max(len(band[k]), len(eb.std_N_m[k])) for k in MODE_LABELS),
    )


@dataclass(frozen=True, eq=False)
class PackedObserver:
    """Everything the observer's step reads, from one gain document and one set of options.

    Attributes
    ----------
    source : str
        The gain file it came from (for messages and the generated code's header).
    options : ObserverOptions
        The runtime settings it was packed with.
    sample_time_s : float
        T_s.
    state_names, output_names : tuple of str
        The observer coordinates.
    n_x : int
        States of the continuous-state estimate.
    n_contact, n_generator : int
        Contact generator states, and both generators' (contact, then traverse).
    i_T_m, i_omega_m, i_omega_w, i_T_hs, i_T_load : int
        State indices, by name.
    output_states : tuple of int
        The state index of each measured output.
    S_x : (n_x,) array
        The state scales, ``x = S_x * x~``.
    S_y_inv : (n_y,) array
        The inverse output scales, ``y~ = S_y_inv * y``.
    Mg : (n_generator, n_generator + 6) array
        The generator bank ``[A - L C | B | L | F d0]``, contact and traverse stacked.
    Cg : (6, n_generator) array
        Both generators' output maps (rows 0-2 contact, 3-5 traverse).
    W_contact, W_traverse : array
        The generators' observable bases in the scaled state (``z = W^T x~`` at the start).
    sigma_contact, sigma_traverse : float
        The certified residual thresholds.
    Me : dict
        Per mode, the steady estimator ``[A - G C | B | G | W F d0]`` (n_x, n_x + 6).
    Me_entry : dict
        Per mode, the entry schedule's packed matrices (a tuple, empty without a schedule).
    Me_loaded : dict
        Per mode, the steady estimator under tyre load (empty without ``G_loaded``).
    load_schedule : LoadSchedule or None
        The blend between ``Me`` and ``Me_loaded`` (None without ``G_loaded``).
    T_hb_N_m_per_Pa, backlash_half_gap_rad, gear_ratio : float
        Runtime constants.
    omega_m_per_gear_scale : float
        ``S_x[omega_m] / i``: scaled motor speed to wheel-side speed [rad/s].
    omega_w_scale : float
        ``S_x[omega_w]``.
    relax_samples : float
        The half-shaft's relaxation time ``c / k`` in samples.
    relax_decay : float
        ``exp(-1 / relax_samples)`` (0 for a rigid shaft).
    impact_c : float
        Scaled T_hs^ per rad/s of relative speed at an impact (``c / S_x[T_hs]``; 0 with
        ``impact_shaft_torque`` off).
    impact_window_rad, impact_evidence : float
        The impact test's window and evidence.
    impact_timeout_samples, impact_backdate_samples : int
        Saturated options (timeout >= 1, back-dating >= 0); the back-dating is the gain file's
        ``runtime.impact_backdate_samples`` unless the options override it.
    impact_shaft_torque : bool
        The gain file's ``runtime.impact_shaft_torque`` unless the options override it.
    runtime_options_differ : tuple of str
        The impact settings the options set to another value than the gain file's runtime constants (the ones
        its dwell-time certificate covers), as ``"name: file -> run"``; empty when the runtime is the certified one.
    history_rows : int
        ``impact_backdate_samples + 1``: stored estimator vectors for back-dating.
    age_cap : int
        The longest entry schedule, ``impact_backdate_samples`` or error-band table, whichever is more.
    guard : GuardConstants
        The guard's constants.
    band : BandConstants or None
        The T_hs error band and standard deviation (None: the gain file has none; the step outputs an infinite
        band and an unknown std).
    inertia : InertiaConstants or None
        The motor inertia's identification (None: the gain file has no ``motor_inertia``; the estimators run the
        file's model).
    """

    source: str
    options: ObserverOptions
    sample_time_s: float
    state_names: tuple[str, ...]
    output_names: tuple[str, ...]
    n_x: int
    n_contact: int
    n_generator: int
    i_T_m: int
    i_omega_m: int
    i_omega_w: int
    i_T_hs: int
    i_T_load: int
    output_states: tuple[int, ...]
    S_x: np.ndarray
    S_y_inv: np.ndarray
    Mg: np.ndarray
    Cg: np.ndarray
    W_contact: np.ndarray
    W_traverse: np.ndarray
    sigma_contact: float
    sigma_traverse: float
    Me: dict[str, np.ndarray]
    Me_entry: dict[str, tuple[np.ndarray, ...]]
    Me_loaded: dict[str, np.ndarray]
    load_schedule: LoadSchedule | None
    T_hb_N_m_per_Pa: float
    backlash_half_gap_rad: float
    gear_ratio: float
    omega_m_per_gear_scale: float
    omega_w_scale: float
    relax_samples: float
    relax_decay: float
    impact_c: float
    impact_window_rad: float
    impact_evidence: float
    impact_timeout_samples: int
    impact_backdate_samples: int
    impact_shaft_torque: bool
    runtime_options_differ: tuple[str, ...]
    history_rows: int
    age_cap: int
    guard: GuardConstants
    band: BandConstants | None
    inertia: InertiaConstants | None = None

    @property
    def entry_lengths(self) -> tuple[int, ...]:
        """The entry schedule's length per mode, in :data:`MODE_LABELS` order."""
        return tuple(len(self.Me_entry[label]) for label in MODE_LABELS)


def _frozen(M: np.ndarray) -> np.ndarray:
    out = np.array(M, dtype=float)
    out.setflags(write=False)
    return out


def _index(document: GainDocument, name: str) -> int:
    return document.state_index(name)


def pack(document: GainDocument, options: ObserverOptions) -> PackedObserver:
    """Pack a gain document's discrete-time family and the runtime options into what the step needs.

    Parameters
    ----------
    document : GainDocument
        The gain file (:func:`~hybridcert.observer.gainfile.read_gain_document`).
    options : ObserverOptions
        The runtime settings (:class:`~hybridcert.observer.runtime.ObserverOptions`).

    Returns
    -------
    PackedObserver

    Raises
    ------
    GainFileError
        The document lacks a state the step needs (``T_m_N_m``, ``omega_m_rad_s``, ``omega_w_rad_s``,
        ``T_hs_N_m``, ``T_load_N_m``), or its outputs are not the measured ``T_m_N_m, omega_m_rad_s,
        omega_w_rad_s`` in that order.
    """
    source = document.source
    outputs = document.output_names
    if outputs != MEASURED_OUTPUTS:
        raise GainFileError(f"{source}: coordinates.outputs: expected {', '.join(MEASURED_OUTPUTS)} (the measured "
                            f"signals, in order), got {', '.join(outputs)}")
    if document.coordinates.inputs.__len__() != N_INPUTS:
        raise GainFileError(f"{source}: coordinates.inputs: expected the {N_INPUTS} inputs T_m_ref, T_hb")
    i_T_m, i_omega_m, i_omega_w = (_index(document, n) for n in MEASURED_OUTPUTS)
    i_hs, i_load = _index(document, "T_hs_N_m"), _index(document, "T_load_N_m")
    rt = document.runtime
    d0 = rt.load_rate_offset_N_m_per_s
    Sx = np.array([document.scaling.states[n] for n in document.state_names], dtype=float)
    Sy_inv = 1.0 / np.array([document.scaling.outputs[n] for n in outputs], dtype=float)
    n_x = len(Sx)

    # the generator bank: the contact generator (shared by both flanks) and the traverse's, stacked
    contact, traverse = document.modes["positive_contact"], document.modes["traverse"]
    gc, gt = contact.detection_discrete, traverse.detection_discrete
    nc, nt = gc.A.shape[0], gt.A.shape[0]
    ng = nc + nt
    Phi = np.zeros((ng, ng))
    Phi[:nc, :nc] = gc.A - gc.L @ gc.C
    Phi[nc:, nc:] = gt.A - gt.L @ gt.C
    f_g = np.concatenate([gc.F[:, 0] * d0 if d0 != 0.0 else np.zeros(nc),
                          gt.F[:, 0] * d0 if d0 != 0.0 else np.zeros(nt)])
    Mg = np.hstack([Phi, np.vstack([gc.B, gt.B]), np.vstack([gc.L, gt.L]), f_g[:, None]])
    Cg = np.zeros((6, ng))
    Cg[:3, :nc] = gc.C
    Cg[3:, nc:] = gt.C

    # the estimators: steady, entry schedule, under tyre load; the offset is the generator's model lifted by W
    Me, Me_entry, Me_loaded = {}, {}, {}
    for label in MODE_LABELS:
        mode = document.modes[label]
        g, e = mode.detection_discrete, mode.estimation_discrete
        drift = g.F[:, 0] * d0 if d0 != 0.0 else np.zeros(g.A.shape[0])
        f_e = (mode.W @ drift)[:, None]
        Me[label] = _frozen(np.hstack([e.A - e.G @ e.C, e.B, e.G, f_e]))
        Me_entry[label] = tuple(_frozen(np.hstack([e.A - G @ e.C, e.B, G, f_e])) for G in e.entry_gains)
        if e.G_loaded is not None:
            Me_loaded[label] = _frozen(np.hstack([e.A - e.G_loaded @ e.C, e.B, e.G_loaded, f_e]))
    sched = rt.load_schedule_N_m if Me_loaded else None
    load_schedule = None if sched is None else LoadSchedule(i_load, float(Sx[i_load]), sched[0], sched[1] - sched[0])

    Ts = document.sample_time_s
    omega_m_per_gear = float(Sx[i_omega_m]) / rt.gear_ratio
    omega_w = float(Sx[i_omega_w])
    relax_n = rt.shaft_relaxation_s / Ts
    S_hs = float(Sx[i_hs])
    backdate, shaft_torque, differ = runtime_impact_settings(document, options)
    g_min = float(options.guard_min_margin_N_m)
    N = max(1, int(options.guard_filter_samples))
    guard = GuardConstants(
        filter_samples=N, lag_samples=N // 2, i_T_hs=i_hs, S_T_hs=S_hs, a_omega_m=omega_m_per_gear * Ts,
        a_omega_w=omega_w * Ts, min_margin_N_m=g_min, max_margin_N_m=max(g_min, float(options.guard_margin_N_m)),
        noise_factor=float(options.guard_noise_factor) * SQRT_HALF_PI,
        theta_margin_rad=float(options.guard_theta_margin_rad),
        noise_weight=1.0 / max(1.0, float(options.guard_noise_time_constant_samples)),
    )
    band = _band_constants(document, {k: len(v) for k, v in Me_entry.items()})
    return PackedObserver(
        source=source, options=options, sample_time_s=Ts, state_names=document.state_names, output_names=outputs,
        n_x=n_x, n_contact=nc, n_generator=ng, i_T_m=i_T_m, i_omega_m=i_omega_m, i_omega_w=i_omega_w, i_T_hs=i_hs,
        i_T_load=i_load, output_states=(i_T_m, i_omega_m, i_omega_w), S_x=_frozen(Sx), S_y_inv=_frozen(Sy_inv),
        Mg=_frozen(Mg), Cg=_frozen(Cg), W_contact=_frozen(contact.W), W_traverse=_frozen(traverse.W),
        sigma_contact=gc.sigma, sigma_traverse=gt.sigma, Me=Me, Me_entry=Me_entry, Me_loaded=Me_loaded,
        load_schedule=load_schedule, T_hb_N_m_per_Pa=rt.T_hb_N_m_per_Pa,
        backlash_half_gap_rad=rt.backlash_half_gap_rad, gear_ratio=rt.gear_ratio,
        omega_m_per_gear_scale=omega_m_per_gear, omega_w_scale=omega_w, relax_samples=relax_n,
        relax_decay=math.exp(-1.0 / relax_n) if relax_n > 0 else 0.0,
        impact_c=(rt.half_shaft_damping_N_m_s_per_rad / S_hs) if shaft_torque else 0.0,
        impact_window_rad=float(options.impact_window_rad), impact_evidence=float(options.impact_evidence),
        impact_timeout_samples=max(1, int(options.impact_timeout_samples)), impact_backdate_samples=backdate,
        impact_shaft_torque=shaft_torque, runtime_options_differ=differ,
        history_rows=backdate + 1,
        age_cap=max(max(len(v) for v in Me_entry.values()), backdate, band.length if band is not None else 0),
        guard=guard, band=band, inertia=_inertia_constants(document),
    )
