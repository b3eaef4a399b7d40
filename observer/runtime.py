"""The hybrid-state observer at run time: ``step`` for streaming, ``run`` for whole logs (numpy only).

Per sample k, with the measurements ``y = [T_m, omega_m, omega_w]`` and the input ``u = [T_m_ref, T_hb]``
(``T_hb = T_hb_N_m_per_Pa * p_FW``), in the gain file's scaled coordinates:

1. every deviation generator i gives its residual ``delta_i = C_i z_i - y~`` and updates
   ``z_i+ = A_i z_i + B_i u + L_i (y~ - C_i z_i)`` — the discrete update the gain file certifies;
2. the indicators ``Phi_i = ||delta_i|| <= sigma_i`` and the automaton decide the mode (docs/design.md §4.2): from
   contact to the traverse when the guard "T_hs would change sign" holds (a filtered T_hs^ past a noise-following
   margin, or the integrated relative speed showing the lash opening, :meth:`HybridStateObserver._guard`), or when the
   traverse's indicator holds and the contact's does not; from the traverse to contact when the integrated
   backlash position reaches a flank, or when the contact's indicator holds and the traverse's does not (the side
   is the flank theta_b^ is nearer to). Only the edges q1 <-> q2 <-> q3 exist. The indicators use the gain file's
   certified sigma unchanged;
3. the continuous-state observer updates with the gain of the identified mode (for the first samples after each
   identified switch, and after the start, the gain file's entry schedule ``G_entry[age]``, then the steady gain
   ``G``, or with a tyre-load schedule the blend ``(1 - lambda) G + lambda G_loaded``, ``lambda`` rising from 0 to 1
   as ``|T_load^|`` goes across ``runtime.load_schedule_N_m``: the certified gains of a Kalman design (one common P,
   so every blend too); a contact entry confirmed by the impact's residuals starts T_hs^ at the impact's shaft
   torque ``c (omega_m^ / i - omega_w^)``, is back-dated by ``impact_backdate_samples`` and those samples are run
   again with the contact updates); every update adds ``F d0``, the known mean load rate of the tyre model;
   entering the traverse resets
   T_hs^ := 0 and starts theta_b^ at the flank it left, moved by the relative speed integrated since the filtered
   T_hs^ crossed zero (back-dated, so that a late confirmation does not delay theta_b^), then integrates
   ``omega_m^ / i - omega_w^``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hybridcert.observer.gainfile import GainDocument, read_gain_document
from hybridcert.observer.gains import SIDE
from hybridcert.observer.packed import PackedObserver, pack

CONTACT, TRAVERSE = "contact", "traverse"
_INV_SQRT6 = 1.0 / math.sqrt(6.0)


@dataclass(frozen=True)
class ObserverOptions:
    """Runtime settings (recorded with results).

    None of these changes the certified quantities: the generators, their sigma (the Prop. 1 residual check) and
    the estimator gains are the gain file's. They set how the automaton's guard "T_hs would change sign" is read
    from a noisy T_hs^ (docs/design.md §4.6: leaving contact is continuous, so the residuals rarely decide it), and
    how an impact is recognised on entering contact. The measurements behind the defaults and the alternatives
    tried are in docs/calibration.md ("Runtime observer options").

    Attributes
    ----------
    confirm_samples : int
        A mode change needs its condition on this many consecutive samples (chattering suppression). Default 2.
    guard_margin_N_m : float
        Leaving contact: the most the filtered T_hs^ must cross zero against the flank by [N m] (the cap of the
        noise-following margin below). Default 5.0: above the raw T_hs^ noise with the default sensors.
    guard_filter_samples : int
        N, the length of the moving mean of T_hs^ the guard reads [samples] (restarted at every contact stay, so
        the guard is closed for the first N samples of a stay). Default 10: a compromise between noise and lag.
    guard_min_margin_N_m : float
        The least margin [N m], when no noise is measured (simulation without noise). Default 0.05: with the tyre
        model's drag term T_hs^ has no steady bias left, and a larger floor delays slow crossings.
    guard_noise_factor : float
        The margin is this many standard deviations of the filtered T_hs^, estimated on line from its second
        difference over three adjacent windows (blind to torque ramps). Default 3.0.
    guard_noise_time_constant_samples : float
        Time constant of that noise estimate [samples]. Default 200 (0.2 s at 1 ms).
    guard_theta_margin_rad : float
        Second reading of the same guard [rad]: once the filtered T_hs^ is past zero, the relative speed
        ``omega_m^ / i - omega_w^`` integrated since then exceeding this means the lash has opened. Default
        0.5e-3: above the integral's wander in contact near zero torque with the default sensor noise. It decides
        slow crossings, where T_hs^ in the gap stays within the torque margin, and rebounds off a flank; 0 turns it
        off.
    retro_date_theta_b : bool
        Entering the traverse, start theta_b^ at the flank moved by that integral (back-dated by the filter's lag
        of N/2 samples) less the shaft's twist at the opening as it relaxes (tau omega_rel, tau = c / k, Eq. 6),
        not at the flank itself, so theta_b^ reaches the other flank on time even when the traverse was confirmed
        late. Default True.
    impact_window_rad : float
        Entering contact is an impact (docs/design.md §4.6): when theta_b^ is at a flank, or within this distance
        of one [rad], contact is declared once the impact shows in the residuals. Default 1.5e-3, about 2 sigma of
        the integrated wheel-speed noise over a long traverse.
    impact_evidence : float
        The impact shows when the contact generator explains the last three samples better than the traverse
        generator by this much in the sum of ``r_t - r_c`` [scaled residual units]. Default 3.0, above the
        residuals' noise.
    impact_timeout_samples : int
        If no impact shows, this many consecutive samples at the flank declare contact anyway. Default 5. With the
        window and the evidence, theta_b^ integrated from noisy speeds can neither declare contact before the
        impact nor wait long after it.
    impact_backdate_samples : int
        Contact confirmed by the impact's evidence: the impact was about this many samples earlier, so the contact
        estimator (its entry schedule from the start) is run over them again from the stored estimate
        (:meth:`HybridStateObserver._rerun_from`). Default None: the gain file's
        ``runtime.impact_backdate_samples`` (1 as synthesized), which the dwell-time certificate covers; another
        value overrides it for experiments only: the packed observer names it
        (:attr:`PackedObserver.runtime_options_differ`) and ``check_gain_file(..., runtime_options=...)`` fails
        ``runtime_consistency/options``.
    impact_shaft_torque : bool
        The reset map of that entry: T_hs^ starts at the shaft torque of the impact, ``c (omega_m^ / i -
        omega_w^)`` (Eq. 3 with the twist at the flank, theta_d - theta_b = 0), not at the gap's 0, because an
        impact carries c times the closing speed at once. Entries declared without the impact's evidence (the
        timeout, the indicators) keep 0: they may be a sample early, while T_hs is still 0. Default None: the gain
        file's ``runtime.impact_shaft_torque`` (True as synthesized), which the dwell-time certificate covers;
        another value overrides it for experiments only, as ``impact_backdate_samples``.
    """

    confirm_samples: int = 2
    guard_margin_N_m: float = 5.0
    guard_filter_samples: int = 10
    guard_min_margin_N_m: float = 0.05
    guard_noise_factor: float = 3.0
    guard_noise_time_constant_samples: float = 200.0
    retro_date_theta_b: bool = True
    guard_theta_margin_rad: float = 0.5e-3
    impact_window_rad: float = 1.5e-3
    impact_evidence: float = 3.0
    impact_timeout_samples: int = 5
    impact_backdate_samples: int | None = None
    impact_shaft_torque: bool | None = None


@dataclass(frozen=True)
class Estimate:
    """The observer's estimate at one sample (:meth:`HybridStateObserver.step`)."""

    mode: str
    T_hs_N_m: float
    theta_b_rad: float
    residuals: dict[str, float]
    x_hat: np.ndarray  # the full state estimate, physical units, in the gain file's state order
    T_hs_band_N_m: float = math.inf  # the certified bound on |T_hs - T_hs^| at this sample, over the gain file's
    # parameter box when it has one (inf: no band)
    T_hs_std_N_m: float = math.nan  # the filter's standard deviation of the T_hs error at this sample
    J_m_hat_kg_m2: float = math.nan  # the motor inertia the estimators run (nan: the file identifies none)



def packed_observer(gains: GainDocument | PackedObserver, options: ObserverOptions | None = None) -> PackedObserver:
    """The packed observer of a gain document (or the packed observer itself), as the numpy and C engines take it.

    Parameters
    ----------
    gains : GainDocument or PackedObserver
        The gain file, or a value :func:`~hybridcert.observer.packed.pack` made.
    options : ObserverOptions, optional
        The runtime settings (default: :class:`ObserverOptions`, the gain file's impact settings).

    Returns
    -------
    PackedObserver

    Raises
    ------
    ValueError
        A packed observer given with other options than it was packed with.
    """
    if isinstance(gains, PackedObserver):
        if options is not None and options != gains.options:
            raise ValueError("a packed observer carries its options: pack the gain document with these instead")
        return gains
    return pack(gains, options or ObserverOptions())


class HybridStateObserver:
    """The observer of one gain file. Holds its state; :meth:`reset` starts it again.

    Implementation: the two generators (contact, shared by both flanks, and traverse) are stacked into one
    recursion ``z+ = [A - L C | B | L] [z; u; y~]`` and the estimator of each mode is packed the same way
    (:func:`~hybridcert.observer.packed.pack`), so a sample costs three small matrix products; :meth:`step` and
    :meth:`run` share that code. The C generator (:mod:`hybridcert.observer.codegen`) transcribes the same packed
    value.

    Parameters
    ----------
    gains : GainDocument or PackedObserver
        The gain file (packed here with ``options``), or a packed observer (whose options are used).
    options : ObserverOptions, optional
        Runtime settings (default :class:`ObserverOptions`); only with a :class:`GainDocument`.

    Attributes
    ----------
    packed : PackedObserver
        The arrays and constants the step runs.
    options : ObserverOptions
        The runtime settings.
    mode : str or None
        The identified mode (None before the first sample unless given to :meth:`reset`).
    theta_b : float
        The estimated backlash position [rad].
    """

    def __init__(self, gains: GainDocument | PackedObserver, options: ObserverOptions | None = None):
        packed = packed_observer(gains, options)
        self.packed = packed
        self.options = packed.options
        # the packed value's arrays and constants as attributes: the per-sample code reads them often
        self._Sx = packed.S_x
        self._Sy_inv = packed.S_y_inv
        self._sy = tuple(float(v) for v in packed.S_y_inv)
        self._out_idx = list(packed.output_states)
        self._nc = packed.n_contact
        self._ng = packed.n_generator
        self._nx = packed.n_x
        self._Mg, self._Cg = packed.Mg, packed.Cg
        self._Wc, self._Wt = packed.W_contact, packed.W_traverse
        self._sigma = {CONTACT: packed.sigma_contact, TRAVERSE: packed.sigma_traverse}
        self._Me, self._Me_entry, self._Me_loaded = packed.Me, packed.Me_entry, packed.Me_loaded
        sched = packed.load_schedule
        # the steady gain's schedule in scaled units for the per-sample test (lo = inf: no schedule, never true)
        self._sched_i = packed.i_T_load
        self._sched_lo = math.inf if sched is None else sched.low_N_m / sched.S_T_load
        self._sched_inv = 0.0 if sched is None else sched.S_T_load / sched.width_N_m
        self._i_hs = packed.i_T_hs
        self._i_wm, self._i_ww = packed.i_omega_m, packed.i_omega_w
        self._S_hs = float(self._Sx[self._i_hs])
        self._alpha = packed.backlash_half_gap_rad
        self._kb = packed.T_hb_N_m_per_Pa
        self._Ts = packed.sample_time_s
        self._sx1_over_i = packed.omega_m_per_gear_scale
        self._sx2 = packed.omega_w_scale
        self._relax_n = packed.relax_samples
        self._relax_a = packed.relax_decay
        self._impact_window = packed.impact_window_rad
        self._impact_ev = packed.impact_evidence
        self._impact_timeout = packed.impact_timeout_samples
        self._impact_backdate = packed.impact_backdate_samples
        self._impact_c = packed.impact_c
        self._H = packed.history_rows
        self._age_cap = packed.age_cap
        # the identified mode is held for the band's D - Delta after each switch (0 without a band)
        self._hold = packed.band.after_samples + 1 if packed.band is not None else 0
        self._gN = packed.guard.filter_samples
        self._gconst = packed.guard.as_tuple()
        self._bandc = packed.band
        self._inertia = packed.inertia
        self.reset()

    @classmethod
    def from_gain_file(cls, path: str | Path, options: ObserverOptions | None = None) -> HybridStateObserver:
        """The observer of a gain file on disk.

        Parameters
        ----------
        path : str or pathlib.Path
            The gain file (YAML).
        options : ObserverOptions, optional
            Runtime settings (default :class:`ObserverOptions`).

        Returns
        -------
        HybridStateObserver

        Raises
        ------
        GainFileError
            One line naming the file and the missing or malformed field.
        """
        return cls(read_gain_document(path), options)

    # ------------------------------------------------------------------------------------------------ state

    def reset(self, mode: str | None = None, y: np.ndarray | None = None) -> None:
        """Start again, forgetting every state of the generators, the estimator and the automaton.

        Parameters
        ----------
        mode : str, optional
            The initial mode (one of ``MODE_LABELS``); default: chosen at the first sample from the sign of
            ``T_m``.
        y : (3,) array_like, optional
            The first measurement ``[T_m, omega_m, omega_w]``: start the estimate there now (default: at the first
            sample given to :meth:`step` or :meth:`run`).
        """
        self.mode = mode
        self._vg = np.zeros(self._ng + 6)  # [z_contact, z_traverse, u, y~, 1]
        self._ve = np.zeros(self._nx + 6)  # [x~, u, y~, 1]
        self._vg[-1] = self._ve[-1] = 1.0
        self.theta_b = 0.0
        self._age = 0  # samples since the last identified switch (or the start): the entry gain schedule's clock
        self._relax = 0.0
        self._ev1 = self._ev2 = 0.0
        self._flank_count = 0
        self._backdate = -1  # set by the impact evidence: the samples to back-date the coming contact entry by
        self._hist = np.zeros((self._H, self._nx + 6))
        # with the motor inertia identified: the estimator of the file's own model beside it (its certified band
        # holds for that one; the band output adds the two estimates' difference)
        self._ven = np.zeros(self._nx + 6) if self._inertia is not None else None
        self._hist_n = np.zeros((self._H, self._nx)) if self._inertia is not None else None
        self._hi = 0
        self._pending: str | None = None
        self._pending_count = 0
        self._started = False
        self._gabs = 0.0
        self._lam = 0.0  # the tyre-load blend of the last steady update
        self._entry_update = True  # the last update ran the entry schedule's gain
        self._sample = -1  # the sample being decided (counted by _decide)
        self._why = ""  # the mechanism behind the pending or coming switch
        self._guard_why = ""
        self.switch_events: list[dict[str, object]] = []  # every identified switch: sample, from, to, mechanism
        self._loss_possible = False  # the plant may have lost contact since a sample of this stay, unidentified
        self._guard_reset()
        self._inertia_reset()
        if y is not None:
            self._start(np.asarray(y, dtype=float), mode)

    @property
    def x(self) -> np.ndarray:
        """The continuous-state estimate in scaled coordinates."""
        return self._ve[: self._nx]

    def recursion_states(self) -> dict[str, np.ndarray]:
        """Views of the states the certified linear recursions update, in scaled coordinates.

        ``estimate`` is the output estimator's ``x~``; ``nominal_estimate`` the estimator of the gain file's own
        model run beside it when the motor inertia is identified (else the same view as ``estimate``);
        ``contact_generator`` and ``traverse_generator`` the deviation generators' ``z``. Writing into a view
        changes the observer: verification follows the difference of two copies of one observer through them
        (:mod:`hybridcert.certificates.verification.twin`).

        Returns
        -------
        dict of str to array
            The four views, by name.
        """
        nx, nc, ng = self._nx, self._nc, self._ng
        ven = self._ve if self._ven is None else self._ven
        return {"estimate": self._ve[:nx], "nominal_estimate": ven[:nx], "contact_generator": self._vg[:nc],
                "traverse_generator": self._vg[nc:ng]}

    @property
    def last_update(self) -> tuple[str | None, bool, float]:
        """The continuous-state update of the last sample: its mode, whether the entry schedule's gain ran
        (else the steady gain), and the tyre-load blend ``lambda`` of the steady gain (0 with the entry
        schedule)."""
        entry = self._entry_update
        return self.mode, entry, 0.0 if entry else self._lam

    def _start(self, y: np.ndarray, mode: str | None) -> None:
        x0 = np.zeros(self._nx)
        x0[self._out_idx] = y * self._Sy_inv  # the measured states, by name
        self._ve[: self._nx] = x0
        if self._ven is not None:
            self._ven[: self._nx] = x0
        self._vg[: self._nc] = self._Wc.T @ x0
        self._vg[self._nc : self._ng] = self._Wt.T @ x0
        if mode is None:
            mode = "positive_contact" if y[0] >= 0 else "negative_contact"
        self.mode = mode
        self.theta_b = SIDE[mode] * self._alpha
        self._started = True

    # ------------------------------------------------------------------------------------------------ step

    def _advance(self, T_m_ref: float, T_m: float, omega_m: float, omega_w: float, p_FW: float
                 ) -> tuple[float, float]:
        """One sample; returns the residual norms (contact, traverse) at this sample."""
        if not self._started:
            self._start(np.array([T_m, omega_m, omega_w]), self.mode)
        ng, nx = self._ng, self._nx
        vg, ve = self._vg, self._ve
        s0, s1, s2 = self._sy
        y0, y1, y2 = T_m * s0, omega_m * s1, omega_w * s2
        u1 = self._kb * p_FW
        vg[ng] = ve[nx] = T_m_ref
        vg[ng + 1] = ve[nx + 1] = u1
        vg[ng + 2] = ve[nx + 2] = y0
        vg[ng + 3] = ve[nx + 3] = y1
        vg[ng + 4] = ve[nx + 4] = y2
        d0, d1, d2, d3, d4, d5 = self._Cg.dot(vg[:ng]).tolist()
        d0, d1, d2, d3, d4, d5 = d0 - y0, d1 - y1, d2 - y2, d3 - y0, d4 - y1, d5 - y2
        r_c = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        r_t = math.sqrt(d3 * d3 + d4 * d4 + d5 * d5)
        vg[:ng] = self._Mg.dot(vg)
        self._decide(r_c, r_t)
        return r_c, r_t

    def _finish(self) -> None:
        """The continuous-state update over the coming sample, then theta_b^ integration."""
        nx, ve, mode = self._nx, self._ve, self.mode
        age = self._age
        M = None
        shadow = self._ven is not None
        if age < self._age_cap:  # the clock stops once neither the schedule nor the back-dating needs it
            entry = self._Me_entry_now[mode]
            if age < len(entry):
                M = entry[age]
                Mn = self._Me_entry[mode][age] if shadow else None
            self._age = age + 1
        self._entry_update = M is not None
        if M is None:  # the steady gain, scheduled on |T_load^| (scaled units)
            M = Mn = self._Me_now[mode]
            if shadow:
                Mn = self._Me[mode]
            a = ve.item(self._sched_i)
            lo = self._sched_lo
            if a > lo or -a > lo:
                lam = ((a if a >= 0.0 else -a) - lo) * self._sched_inv
                loaded = self._Me_loaded_now[mode]
                M = loaded if lam >= 1.0 else M + lam * (loaded - M)
                if shadow:
                    loaded_n = self._Me_loaded[mode]
                    Mn = loaded_n if lam >= 1.0 else Mn + lam * (loaded_n - Mn)
                self._lam = 1.0 if lam >= 1.0 else lam
            else:
                self._lam = 0.0
        if mode == "traverse":
            # [x^ before this sample's update, this sample's inputs], for back-dating the coming contact entry
            # (only traverse samples are ever re-run)
            i = self._hi
            self._hist[i] = ve
            if shadow:
                self._hist_n[i] = self._ven[:nx]
            self._hi = i + 1 if i + 1 < self._H else 0
            if self._inertia is not None:
                self._inertia_sample(ve.item(nx + 2), ve.item(nx + 3))
        if shadow:
            ven = self._ven
            ven[nx:] = ve[nx:]
            ven[:nx] = Mn.dot(ven)
        ve[:nx] = M.dot(ve)
        if mode == "traverse":
            # the measured relative speed (unbiased; the estimator's speeds follow its model), plus what remains
            # of the shaft's relaxation after the lash opened
            rate = float(ve[nx + 3]) * self._sx1_over_i - float(ve[nx + 4]) * self._sx2
            relax = self._relax
            self._relax = relax * self._relax_a
            theta = self.theta_b + rate * self._Ts + relax * (1.0 - self._relax_a)
            self.theta_b = -self._alpha if theta < -self._alpha else self._alpha if theta > self._alpha else theta

    def _band(self, T_hs_hat_N_m: float) -> tuple[float, float]:
        """The certified T_hs error band and the filter's T_hs standard deviation at this sample [N m]
        (:mod:`hybridcert.certificates.band`): the gain file's tables at the age since the identified switch; in
        contact at least ``|T_hs^|`` from a sample at which the plant may be in the gap (its T_hs is then 0) for as
        long as ``side T_hs^`` is within what the plant in the gap allows; in the traverse at least the window's
        bound (the plant may be at a flank, not yet identified, or never have left it)."""
        b = self._bandc
        if b is None:
            return math.inf, math.nan
        mode, age = self.mode, self._age
        table = b.band[mode]
        band = table[age] if age < len(table) else table[-1]
        stds = b.std[mode]
        std = stds[age] if age < len(stds) else stds[-1]
        if mode == "traverse":  # the plant may be at a flank from the first sample (a wrong loss identified)
            if band < b.traverse_window_N_m:
                band = b.traverse_window_N_m
            return band, std
        if age >= b.steady_age[mode] and self._lam > 0.0:
            std += self._lam * (b.std_loaded[mode] - stds[-1])
        side_T = T_hs_hat_N_m if mode == "positive_contact" else -T_hs_hat_N_m
        if side_T <= band + b.loss_step_N_m:  # from the first sample: a wrong entry leaves the plant in the gap
            self._loss_possible = True
        elif side_T > band + b.loss_margin_N_m:
            self._loss_possible = False  # the plant in the gap, unidentified, cannot give this T_hs^
        if self._loss_possible:
            a = T_hs_hat_N_m if T_hs_hat_N_m >= 0.0 else -T_hs_hat_N_m
            if a > band:
                band = a
        return band, std

    def _band_out(self, T_hs_hat_N_m: float) -> tuple[float, float]:
        """The band and std this sample outputs: :meth:`_band`; with the motor inertia identified, the band of the
        file's own-model estimator (run beside it) plus the two T_hs^'s difference, ``|T_hs - T_hs^| <= |T_hs -
        T_hs^_nominal| + |T_hs^_nominal - T_hs^|`` (the triangle inequality: the certified band holds for the
        nominal-model estimator, and the difference is known at every sample)."""
        ven = self._ven
        if ven is None:
            return self._band(T_hs_hat_N_m)
        T_n = 0.0 if self.mode == "traverse" else ven.item(self._i_hs) * self._S_hs
        band, std = self._band(T_n)
        d = T_hs_hat_N_m - T_n
        return band + (d if d >= 0.0 else -d), std

    def step(self, T_m_ref_N_m: float, T_m_N_m: float, omega_m_rad_s: float, omega_w_rad_s: float,
             p_FW_Pa: float) -> Estimate:
        """One sample: residuals, mode decision, then the continuous-state update over the coming sample.

        Parameters
        ----------
        T_m_ref_N_m : float
            The motor torque command [N m] (input).
        T_m_N_m, omega_m_rad_s, omega_w_rad_s : float
            The measured motor torque [N m], motor speed and wheel speed [rad/s].
        p_FW_Pa : float
            The front-wheel brake pressure [Pa] (input, through ``T_hb_N_m_per_Pa``).

        Returns
        -------
        Estimate
            The mode, ``T_hs^`` (0 in the traverse), ``theta_b^``, both residual norms and the full state estimate
            ``x_hat`` (physical units) at this sample, before the update.
        """
        r_c, r_t = self._advance(T_m_ref_N_m, T_m_N_m, omega_m_rad_s, omega_w_rad_s, p_FW_Pa)
        x_phys = self.x * self._Sx
        T_hs = 0.0 if self.mode == "traverse" else float(x_phys[self._i_hs])
        band, std = self._band_out(T_hs)
        estimate = Estimate(self.mode, T_hs, self.theta_b, {CONTACT: r_c, TRAVERSE: r_t}, x_phys, band, std,
                            self.motor_inertia_kg_m2)
        self._finish()
        return estimate

    def _decide(self, r_c: float, r_t: float) -> None:
        """The automaton: residual indicators, the integrated backlash position, and the sign of T_hs^.

        Contact is left continuously at T_hs = 0, so the contact generator's residual hardly rises in the gap
        (docs/design.md §4.6); the guard of the automaton, T_hs^ crossing zero against the flank (:meth:`_guard`),
        detects it instead. Entering contact is decided by theta_b^ reaching a flank, or by an impact that lifts
        the traverse generator's residual above its sigma.
        """
        self._sample += 1
        phi_c = r_c <= self._sigma[CONTACT]
        phi_t = r_t <= self._sigma[TRAVERSE]
        alpha = self._alpha
        target = None
        at_flank = False
        why = ""
        if self.mode == "traverse":
            # the impact: the contact generator explains the last three samples better than the traverse one
            d = r_t - r_c
            evidence = d + self._ev1 + self._ev2
            self._ev2, self._ev1 = self._ev1, d
            side_hat = "positive_contact" if self.theta_b >= 0 else "negative_contact"
            if abs(self.theta_b) >= alpha * (1 - 1e-9):
                self._flank_count += 1
                if evidence > self._impact_ev:
                    target, at_flank, self._backdate = side_hat, True, self._impact_backdate
                    why = "impact evidence at the flank"
                elif self._flank_count >= self._impact_timeout:
                    target, at_flank = side_hat, True
                    why = "flank timeout"
            else:
                self._flank_count = 0  # the timeout counts consecutive samples at the flank
                if abs(self.theta_b) >= alpha - self._impact_window and evidence > self._impact_ev:
                    target, at_flank, self._backdate = side_hat, True, self._impact_backdate
                    why = "impact evidence near the flank"
                elif phi_c and not phi_t:
                    target = side_hat
                    why = "residual indicators"
        else:
            if self._guard(SIDE[self.mode]):
                target = "traverse"
                why = self._guard_why
            elif phi_t and not phi_c:
                target = "traverse"
                why = "residual indicators"
        if target is not None and self._age < self._hold:
            # no switch within D - Delta of the last identified one (the band's stays last at least that long: a
            # true transition cannot come sooner, so only a wrong one is held back)
            target, self._backdate = None, -1
        if target is None:
            self._pending, self._pending_count = None, 0
            return
        self._why = why
        if at_flank:
            self._switch(target)  # the integrated position reached a flank: no confirmation needed
            return
        if target != self._pending:
            self._pending, self._pending_count = target, 0
        self._pending_count += 1
        if self._pending_count >= self.options.confirm_samples:
            self._switch(target)

    def _guard(self, side: int) -> bool:
        """The guard "T_hs would change sign" on a filtered torque, with a margin that follows its noise.

        ``T_f`` is the mean of T_hs^ over the last ``N = guard_filter_samples`` samples of this contact stay. Its
        noise is estimated from the second difference of ``T_f`` over three adjacent windows,
        ``(T_f[k] - 2 T_f[k-N] + T_f[k-2N]) / sqrt(6)`` (blind to a linear trend such as a torque ramp), by an
        exponentially weighted mean of its magnitude, each sample clipped at three times the current estimate
        (plus the minimum margin) so that one transient does not inflate it. The margin is ``guard_noise_factor``
        times that standard deviation, at least ``guard_min_margin_N_m`` and at most ``guard_margin_N_m``.
        Meanwhile the relative speed ``omega_m^ / i - omega_w^`` is integrated from the last sample at which
        ``T_f`` had the flank's sign (back-dated by the filter's lag of N/2 samples): the backlash position the
        traverse starts from when it is confirmed (:meth:`_switch`); once ``T_f`` is past zero, that integral
        moving more than ``guard_theta_margin_rad`` away from the flank also satisfies the guard.
        """
        N, lag_n, i_hs, S_hs, a1, a2, gmin, gmax, gfactor, gtheta, gvar_a = self._gconst
        item = self._ve.item
        T = item(i_hs) * S_hs
        rate_dt = item(self._i_wm) * a1 - item(self._i_ww) * a2  # the estimated relative speed x T_s
        buf, rbuf = self._gbuf, self._grate
        i = self._gidx
        self._gsum += T - buf[i]
        buf[i] = T
        # running sum of the last N//2 rates (the filter's lag), for back-dating the integration
        j = i - lag_n
        self._glag += rate_dt - rbuf[j if j >= 0 else j + N]
        rbuf[i] = rate_dt
        self._gidx = i + 1 if i + 1 < N else 0
        count = self._gcount = self._gcount + 1
        if count < N:
            self._theta_acc = 0.0
            return False
        T_f = self._gsum / N
        fb = self._gfbuf
        j = self._gfidx
        if count >= 3 * N:
            n3 = 2 * N + 1
            a, b = j - N, j - 2 * N
            d2 = T_f - 2.0 * fb[a if a >= 0 else a + n3] + fb[b if b >= 0 else b + n3]
            d2 = (d2 if d2 >= 0.0 else -d2) * _INV_SQRT6
            gabs = self._gabs
            cap = 3.0 * gabs + gmin
            self._gabs = gabs + gvar_a * ((d2 if d2 < cap else cap) - gabs)
        fb[j] = T_f
        self._gfidx = j + 1 if j < 2 * N else 0
        margin = gfactor * self._gabs
        margin = gmax if margin > gmax else gmin if margin < gmin else margin
        sT = T_f if side > 0 else -T_f
        self._guard_why = "guard: filtered T_hs^ past zero"
        if sT >= 0.0:
            self._theta_acc = self._glag
            self._open_rate_dt = self._glag / lag_n if lag_n > 0 else rate_dt
            self._since_open = lag_n
            return False
        self._since_open += 1
        acc = self._theta_acc = self._theta_acc + rate_dt
        if sT < -margin:
            return True
        self._guard_why = "guard: relative-speed integral"
        return gtheta > 0.0 and (acc if side > 0 else -acc) < -gtheta

    def _guard_reset(self) -> None:
        """Restart the guard's filter at the start of a contact stay (the noise estimate is kept)."""
        N = self._gN
        self._gbuf = [0.0] * N
        self._grate = [0.0] * N
        self._gfbuf = [0.0] * (2 * N + 1)
        self._gfidx = 0
        self._gidx = 0
        self._gsum = 0.0
        self._glag = 0.0
        self._gcount = 0
        self._theta_acc = 0.0
        self._open_rate_dt = 0.0
        self._since_open = 0

    def _switch(self, target: str) -> None:
        self.switch_events.append({"sample": self._sample, "from": self.mode, "to": target, "mechanism": self._why})
        if target == "traverse":
            side = SIDE[self.mode]
            theta = side * self._alpha
            self._relax = 0.0
            if self.options.retro_date_theta_b:
                # theta_b = theta_d - (theta_d - theta_b): the twist at the opening, -tau omega_rel (tau = c / k),
                # relaxes with tau in the gap (Eq. 6); the integral theta_acc follows theta_d
                offset = -self._relax_n * self._open_rate_dt
                decayed = self._relax_a ** self._since_open
                theta += self._theta_acc + offset * (1.0 - decayed)
                self._relax = offset * decayed
            alpha = self._alpha
            self.theta_b = -alpha if theta < -alpha else alpha if theta > alpha else theta
            self._ve[self._i_hs] = 0.0  # reset map: no torque in the gap
            if self._ven is not None:
                self._ven[self._i_hs] = 0.0
            self._ev1 = self._ev2 = 0.0
            self._flank_count = 0
        else:
            self.theta_b = SIDE[target] * self._alpha
            self._guard_reset()
            if self._backdate >= 0:  # the impact showed: T_hs^ starts at its shaft torque (reset map)
                self._ve[self._i_hs] = self._impact_torque(self._ve)
                if self._ven is not None:
                    self._ven[self._i_hs] = self._impact_torque(self._ven)
        if self._inertia is not None:
            if self.mode == "traverse":
                self._inertia_fit()
            self._inertia_traverse_reset()
        back = min(self._backdate, self._age) if target != "traverse" and self._backdate > 0 else 0
        self._backdate = -1
        self.mode = target
        self._age = 0
        self._loss_possible = False
        self._pending, self._pending_count = None, 0
        if back > 0:
            self._rerun_from(back)

    # ------------------------------------------------------------------------------------------------ inertia

    def _inertia_reset(self) -> None:
        """Start the motor inertia at its nominal value, with the prior's information, and the file's models."""
        self._Me_now, self._Me_entry_now, self._Me_loaded_now = self._Me, self._Me_entry, self._Me_loaded
        c = self._inertia
        self.inertia_events: list[dict[str, object]] = []  # every traverse fit: sample, samples, fit, estimate
        if c is None:
            self._jm_theta = math.nan
            return
        self._jm_theta = c.theta_nominal
        self._jm_info = c.prior_information
        self._inertia_traverse_reset()

    def _inertia_traverse_reset(self) -> None:
        self._jm_count = 0
        self._jm_I = 0.0
        self._jm_prev = (0.0, 0.0)
        self._jm_fifo: list[tuple[float, float, int]] = []
        self._jm_sums = [0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]  # n, sum I, I^2, w, w I, w^2, t, t^2

    def _inertia_sample(self, T_m_scaled: float, omega_m_scaled: float) -> None:
        """One traverse sample of the fit ``omega_m = a + theta I``: the trapezoidal integral ``I`` of the measured
        ``T_m - b_m omega_m``; a sample enters the sums once ``trim_end`` later samples are in the traverse too."""
        c = self._inertia
        T = T_m_scaled / self._sy[0]
        w = omega_m_scaled / self._sy[1]
        k = self._jm_count
        if k > 0:
            T0, w0 = self._jm_prev
            self._jm_I += self._Ts * (0.5 * (T + T0) - c.b_m * 0.5 * (w + w0))
        self._jm_prev = (T, w)
        self._jm_count = k + 1
        fifo = self._jm_fifo
        fifo.append((w, self._jm_I, k))
        if len(fifo) > c.trim_end:
            wo, Io, ko = fifo.pop(0)
            if ko >= c.trim_start:
                S = self._jm_sums
                S[0] += 1
                S[1] += Io
                S[2] += Io * Io
                S[3] += wo
                S[4] += wo * Io
                S[5] += wo * wo
                to = ko * self._Ts
                S[6] += to
                S[7] += to * to

    def _inertia_fit(self) -> None:
        """The end of a traverse: the least-squares ``theta = 1 / J_m`` of its samples, its information added to
        the earlier estimate's (weighted by ``forgetting``), clipped to the interval; a fit whose residuals are
        not the sensor noise (more than 3 sigma rms: a sample in contact) is left out. Then the estimators' models
        move to the estimated inertia."""
        c = self._inertia
        n, sI, sII, sw, swI, sww, st, stt = self._jm_sums
        if n < c.min_samples:
            return
        Sxx = sII - sI * sI / n
        if not Sxx > 0.0:
            return
        Sxy = swI - sI * sw / n
        Syy = sww - sw * sw / n
        theta_fit = Sxy / Sxx
        sse = max(0.0, Syy - Sxy * theta_fit)
        # the information of the fit: the sensor noise's, and the friction's uncertainty as a bias bound (an
        # unmodelled torque db omega_m moves theta by at most theta db |mean omega_m| ||t_c|| / ||I_c||)
        Stt = max(0.0, stt - st * st / n)
        bias = theta_fit * c.b_m_uncertainty * abs(sw / n)
        info_fit = 1.0 / (1.0 / (Sxx * c.information_per_sum) + bias * bias * Stt / Sxx)
        rms_ok = sse * c.information_per_sum <= 9.0 * (n - 2)
        event = {"sample": self._sample, "samples": n, "J_m_fit_kg_m2": 1.0 / theta_fit if theta_fit > 0 else math.inf,
                 "std_fraction": 1.0 / (math.sqrt(info_fit) * abs(theta_fit)) if theta_fit != 0 else math.inf,
                 "used": bool(rms_ok and theta_fit > 0)}
        if event["used"]:
            prior = c.forgetting * self._jm_info
            theta = (prior * self._jm_theta + info_fit * theta_fit) / (prior + info_fit)
            theta = c.theta_high if theta < c.theta_high else c.theta_low if theta > c.theta_low else theta
            self._jm_theta, self._jm_info = theta, prior + info_fit
            self._inertia_models()
        event["J_m_hat_kg_m2"] = 1.0 / self._jm_theta
        self.inertia_events.append(event)

    def _inertia_models(self) -> None:
        """The estimators of the estimated inertia: the file's packed matrices plus ``s`` times the change to the
        interval's end on the estimate's side (``s`` the fraction of the way in ``1 / J_m``)."""
        c, theta = self._inertia, self._jm_theta
        if theta >= c.theta_nominal:
            span, dM = c.theta_low - c.theta_nominal, c.dMe_low
            s = (theta - c.theta_nominal) / span if span > 0 else 0.0
        else:
            span, dM = c.theta_nominal - c.theta_high, c.dMe_high
            s = (c.theta_nominal - theta) / span if span > 0 else 0.0
        self._Me_now = {m: self._Me[m] + s * dM[m] for m in self._Me}
        self._Me_entry_now = {m: tuple(E + s * dM[m] for E in self._Me_entry[m]) for m in self._Me_entry}
        self._Me_loaded_now = {m: self._Me_loaded[m] + s * dM[m] for m in self._Me_loaded}

    @property
    def motor_inertia_kg_m2(self) -> float:
        """The motor inertia the estimators run [kg m^2] (nan: the gain file identifies none)."""
        return 1.0 / self._jm_theta if self._inertia is not None else math.nan

    def _impact_torque(self, v: np.ndarray) -> float:
        """Scaled T_hs^ at an impact: c times the estimated relative speed of ``v = [x~, ...]`` (twist 0)."""
        return self._impact_c * (v.item(self._i_wm) * self._sx1_over_i - v.item(self._i_ww) * self._sx2)

    def _rerun_from(self, back: int) -> None:
        """Contact confirmed by the impact evidence: the impact was ``back`` samples ago, so run the new mode's
        estimator (its entry schedule from age 0) over those samples again from the stored estimate, with the
        impact's shaft torque as T_hs^ (``impact_shaft_torque``, else the gap's 0). The same certified updates,
        started at the impact instead of at its confirmation."""
        nx, H = self._nx, self._H
        j = self._hi - back
        j = j + H if j < 0 else j
        runs = [(self._ve, self._hist, self._Me_entry_now[self.mode], self._Me_now[self.mode])]
        if self._ven is not None:  # the nominal-model estimator, the same re-run from its own stored estimate
            runs.append((self._ven, None, self._Me_entry[self.mode], self._Me[self.mode]))
        for target, own, entry, steady in runs:
            j = self._hi - back
            j = j + H if j < 0 else j
            v = self._hist[j].copy()
            if own is None:
                v[:nx] = self._hist_n[j]
            v[self._i_hs] = self._impact_torque(v)
            for a in range(back):
                v[nx:] = self._hist[j, nx:]
                v[:nx] = (entry[a] if a < len(entry) else steady).dot(v)
                j = j + 1 if j + 1 < H else 0
            target[:nx] = v[:nx]
        self._age = back

    # ------------------------------------------------------------------------------------------------ batch

    def run(self, columns: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Run over a whole log (measurement columns of the simulator's measurements.csv).

        Missing samples (NaN) are held at the last valid value of each signal and flagged in ``held``. The
        generator bank does not depend on the identified mode, so it runs first as one recursion over the whole
        log and its residuals are computed at once; the decisions and the continuous-state observer then run
        sample by sample. Same update as :meth:`step` (equal to rounding).

        Parameters
        ----------
        columns : dict of str to array
            ``t_s``, ``T_m_ref_N_m``, ``T_m_N_m``, ``omega_m_rad_s``, ``omega_w_rad_s``, ``p_FW_Pa`` (equal
            lengths; NaN for a missing sample).

        Returns
        -------
        dict of str to array
            Per sample: ``t_s``, ``mode_hat`` (labels), ``T_hs_hat_N_m``, ``theta_b_hat_rad``,
            ``residual_contact``, ``residual_traverse``, ``held`` (bool), and ``x_hat`` (N, n_x), the full state
            estimate in physical units (columns ``packed.state_names``): what :meth:`step` returns sample by
            sample.
        """
        names = ("T_m_ref_N_m", "T_m_N_m", "omega_m_rad_s", "omega_w_rad_s", "p_FW_Pa")
        data = np.column_stack([np.asarray(columns[n], dtype=float) for n in names])
        held = ~np.all(np.isfinite(data), axis=1)
        if held.any():
            data = hold_last_valid(data)
        n = data.shape[0]
        mode = np.empty(n, dtype=object)
        T_hs = np.empty(n)
        theta_b = np.empty(n)
        band = np.empty(n)
        std = np.empty(n)
        J_m = np.empty(n)
        X = np.empty((n, self._nx))
        if n == 0:
            empty = np.empty(0)
            return {"t_s": empty, "mode_hat": mode, "T_hs_hat_N_m": T_hs, "theta_b_hat_rad": theta_b,
                    "residual_contact": empty, "residual_traverse": empty, "held": held, "x_hat": X,
                    "T_hs_band_N_m": band, "T_hs_std_N_m": std, "J_m_hat_kg_m2": J_m}
        if not self._started:
            self._start(data[0, 1:4], self.mode)
        ng, nx = self._ng, self._nx
        # inputs in the observer's units: w_k = [u_k, y~_k, 1]
        W = np.empty((n, 6))
        W[:, 5] = 1.0
        W[:, 0] = data[:, 0]
        W[:, 1] = self._kb * data[:, 4]
        W[:, 2:5] = data[:, 1:4] * self._Sy_inv
        # pass 1: the generator bank z+ = Phi z + Gamma w, then every residual at once
        Phi, Gamma = self._Mg[:, :ng], self._Mg[:, ng:]
        Z, z = linear_recursion(Phi, W.dot(Gamma.T), self._vg[:ng])
        self._vg[:ng] = z
        D = Z.dot(self._Cg.T)
        r_c = np.sqrt(np.sum((D[:, :3] - W[:, 2:5]) ** 2, axis=1))
        r_t = np.sqrt(np.sum((D[:, 3:] - W[:, 2:5]) ** 2, axis=1))
        # pass 2: the automaton and the continuous-state observer
        ve = self._ve
        decide, finish, band_of = self._decide, self._finish, self._band_out
        i_hs, S_hs = self._i_hs, self._S_hs
        rc_list, rt_list = r_c.tolist(), r_t.tolist()  # Python floats: cheaper comparisons in the automaton
        for k in range(n):
            ve[nx:] = W[k]
            decide(rc_list[k], rt_list[k])
            m = self.mode
            mode[k] = m
            t = T_hs[k] = 0.0 if m == "traverse" else ve[i_hs] * S_hs
            band[k], std[k] = band_of(t)
            theta_b[k] = self.theta_b
            J_m[k] = self._jm_theta
            X[k] = ve[:nx]
            finish()
        self._vg[ng:] = W[-1]
        X *= self._Sx
        J_m = 1.0 / J_m
        return {"t_s": np.asarray(columns["t_s"], dtype=float), "mode_hat": mode, "T_hs_hat_N_m": T_hs,
                "theta_b_hat_rad": theta_b, "residual_contact": r_c, "residual_traverse": r_t, "held": held,
                "x_hat": X, "T_hs_band_N_m": band, "T_hs_std_N_m": std, "J_m_hat_kg_m2": J_m}


def linear_recursion(Phi: np.ndarray, drive: np.ndarray, z0: np.ndarray, block: int = 32
                     ) -> tuple[np.ndarray, np.ndarray]:
    """``z_(k+1) = Phi z_k + drive_k`` from ``z0``: the states ``Z[k] = z_k`` (k < n) and the final ``z_n``.

    In blocks of ``block`` samples, as matrix products instead of a Python loop over samples (9x faster on the
    generator bank): within a block ``z_(s+j) = Phi^j z_s + sum_(i<j) Phi^(j-1-i) drive_(s+i)``, the sum for every
    block at once as one product with the block-Toeplitz matrix of the powers; only the block starts
    ``z_(s+B) = Phi^B z_s + ...`` are a loop. Equal to the sample-by-sample recursion to rounding (a different
    summation order: 2e-15 on the default bank).
    """
    n, m = drive.shape
    if n == 0:
        return np.empty((0, m)), np.array(z0, dtype=float)
    B = max(1, int(block))
    nb = -(-n // B)
    D = np.zeros((nb * B, m))
    D[:n] = drive
    powers = [np.eye(m)]
    for _ in range(B):
        powers.append(Phi @ powers[-1])
    T = np.zeros((B * m, B * m))  # row block j, column block i < j: Phi^(j-1-i)
    for j in range(1, B):
        for i in range(j):
            T[j * m:(j + 1) * m, i * m:(i + 1) * m] = powers[j - 1 - i]
    Db = D.reshape(nb, B * m)
    forced = Db @ T.T
    ends = Db @ np.hstack([powers[B - 1 - i] for i in range(B)]).T  # the forcing carried to the next block start
    starts = np.empty((nb, m))
    z = np.array(z0, dtype=float)
    PhiB = powers[B]
    for b in range(nb):
        starts[b] = z
        z = PhiB @ z + ends[b]
    Z = (forced + starts @ np.vstack(powers[:B]).T).reshape(nb * B, m)[:n]
    return Z, Phi @ Z[-1] + drive[n - 1]


def hold_last_valid(data: np.ndarray) -> np.ndarray:
    """Forward-fill non-finite entries of each column with its last finite value (0 before the first)."""
    out = np.array(data, dtype=float)
    finite = np.isfinite(out)
    idx = np.where(finite, np.arange(out.shape[0])[:, None], -1)
    np.maximum.accumulate(idx, axis=0, out=idx)
    filled = np.take_along_axis(np.where(finite, out, 0.0), np.maximum(idx, 0), axis=0)
    return np.where(idx >= 0, filled, 0.0)
