"""The hybrid-state observer at run time: ``step`` for streaming, ``run`` for whole logs (numpy only).

Per sample k, with the measurements ``y = [T_m, omega_m, omega_w]`` and the input ``u = [T_m_ref, T_hb]``
(``T_hb = T_hb_N_m_per_Pa * p_FW``), in the gain file's scaled coordinates:

1. every deviation generator i gives its residual ``delta_i = C_i z_i - y~`` and updates
   ``z_i+ = A_i z_i + B_i u + L_i (y~ - C_i z_i)`` — the discrete update the gain file certifies;
2. the indicators ``Phi_i = ||delta_i|| <= sigma_i`` and the automaton decide the mode (DESIGN §4.2): from contact
   to the traverse when the traverse's indicator holds and the contact's does not; from the traverse to contact
   when the integrated backlash position reaches a flank, or when the contact's indicator holds and the
   traverse's does not (the side is the flank theta_b^ is nearer to). Only the edges q1 <-> q2 <-> q3 exist;
3. the continuous-state observer updates with the gain of the identified mode; entering the traverse resets
   T_hs^ := 0 and starts theta_b^ at the flank it left, then integrates ``omega_m^ / i - omega_w^``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from observer.gains import MODE_LABELS, SIDE, ObserverGains

CONTACT, TRAVERSE = "contact", "traverse"


@dataclass(frozen=True)
class ObserverOptions:
    """Runtime settings (recorded with results).

    confirm_samples
        A mode change needs its condition on this many consecutive samples (chattering suppression).
    guard_margin_N_m
        Leaving contact: the estimated half-shaft torque must cross zero against the flank by this much (the
        guard "T_hs would change sign" of the automaton, with a margin above the estimate's noise).
    """

    confirm_samples: int = 2
    guard_margin_N_m: float = 5.0


@dataclass(frozen=True)
class Estimate:
    mode: str
    T_hs_N_m: float
    theta_b_rad: float
    residuals: dict[str, float]
    x_hat: np.ndarray  # physical observer-coordinate state [T_m, omega_m, omega_w, T_hs, T_load]


@dataclass
class _GeneratorRun:
    Z: np.ndarray  # packed update [A - L C, B, L]
    C: np.ndarray
    W: np.ndarray
    sigma: float
    z: np.ndarray = field(default_factory=lambda: np.zeros(0))


class HybridStateObserver:
    """The observer of one gain file. Holds its state; :meth:`reset` starts it again."""

    def __init__(self, gains: ObserverGains, options: ObserverOptions | None = None):
        self.gains = gains
        self.options = options or ObserverOptions()
        self._Sx = np.diag(gains.S_x).copy()
        self._Sy_inv = 1.0 / np.diag(gains.S_y)
        # the two contact modes share (A, B, C) and their generator; the automaton tells them apart
        self._gen = {}
        for key, label in ((CONTACT, "positive_contact"), (TRAVERSE, "traverse")):
            g = gains.generators[label]
            self._gen[key] = _GeneratorRun(np.hstack([g.A - g.L @ g.C, g.B, g.L]), g.C, g.W, g.sigma)
        self._est = {}
        for label in MODE_LABELS:
            e = gains.estimators[label]
            self._est[label] = np.hstack([e.A - e.G @ e.C, e.B, e.G])
        self._C_est = gains.estimators["positive_contact"].C
        self.reset()

    # ------------------------------------------------------------------------------------------------ state

    def reset(self, mode: str | None = None, y: np.ndarray | None = None) -> None:
        """Start again in ``mode`` (default: chosen from the first sample's torque sign) at measurement ``y``."""
        self.mode = mode
        self.x = np.zeros(len(self._Sx))  # scaled estimate
        for g in self._gen.values():
            g.z = np.zeros(g.W.shape[1])
        self.theta_b = 0.0
        self._pending: str | None = None
        self._pending_count = 0
        self._started = False
        if y is not None:
            self._start(np.asarray(y, dtype=float), mode)

    def _start(self, y: np.ndarray, mode: str | None) -> None:
        y_s = y * self._Sy_inv
        self.x[:3] = y_s
        for g in self._gen.values():
            g.z = g.W.T @ self.x
        if mode is None:
            mode = "positive_contact" if y[0] >= 0 else "negative_contact"
        self.mode = mode
        self.theta_b = SIDE[mode] * self.gains.backlash_half_gap_rad
        self._started = True

    # ------------------------------------------------------------------------------------------------ step

    def step(self, T_m_ref_N_m: float, T_m_N_m: float, omega_m_rad_s: float, omega_w_rad_s: float,
             p_FW_Pa: float) -> Estimate:
        """One sample: residuals, mode decision, continuous-state update. Returns the estimate at this sample."""
        y = np.array([T_m_N_m, omega_m_rad_s, omega_w_rad_s])
        if not self._started:
            self._start(y, self.mode)
        u = np.array([T_m_ref_N_m, self.gains.T_hb_N_m_per_Pa * p_FW_Pa])
        y_s = y * self._Sy_inv
        residuals = {}
        for key, g in self._gen.items():
            residuals[key] = float(np.linalg.norm(g.C @ g.z - y_s))
            g.z = g.Z @ np.concatenate([g.z, u, y_s])
        self._decide(residuals)
        estimate = self._estimate(residuals)
        # continuous-state observer, then theta_b^ integration over the coming sample
        self.x = self._est[self.mode] @ np.concatenate([self.x, u, y_s])
        if self.mode == "traverse":
            x_phys = self.x * self._Sx
            rate = x_phys[1] / self.gains.gear_ratio - x_phys[2]
            alpha = self.gains.backlash_half_gap_rad
            self.theta_b = float(np.clip(self.theta_b + rate * self.gains.sample_time_s, -alpha, alpha))
        return estimate

    def _estimate(self, residuals: dict[str, float]) -> Estimate:
        x_phys = self.x * self._Sx
        T_hs = 0.0 if self.mode == "traverse" else float(x_phys[self.gains.i_T_hs])
        return Estimate(self.mode, T_hs, self.theta_b, dict(residuals), x_phys)

    def _decide(self, residuals: dict[str, float]) -> None:
        """The automaton: residual indicators, the integrated backlash position, and the sign of T_hs^.

        Contact is left continuously at T_hs = 0, so the contact generator's residual hardly rises in the gap
        (DESIGN §4.6); the guard of the automaton, T_hs^ crossing zero against the flank, detects it instead.
        Entering contact is an impact: the traverse generator's residual jumps above its sigma at once.
        """
        phi_c = residuals[CONTACT] <= self._gen[CONTACT].sigma
        phi_t = residuals[TRAVERSE] <= self._gen[TRAVERSE].sigma
        alpha = self.gains.backlash_half_gap_rad
        target = None
        if self.mode == "traverse":
            if abs(self.theta_b) >= alpha * (1 - 1e-9):
                target = "positive_contact" if self.theta_b > 0 else "negative_contact"
            elif phi_c and not phi_t:
                target = "positive_contact" if self.theta_b >= 0 else "negative_contact"
        else:
            side = SIDE[self.mode]
            T_hs = float(self.x[self.gains.i_T_hs] * self._Sx[self.gains.i_T_hs])
            if side * T_hs < -self.options.guard_margin_N_m or (phi_t and not phi_c):
                target = "traverse"
        if target is None:
            self._pending, self._pending_count = None, 0
            return
        if self.mode == "traverse" and abs(self.theta_b) >= alpha * (1 - 1e-9):
            self._switch(target)  # the integrated position reached a flank: no confirmation needed
            return
        if target != self._pending:
            self._pending, self._pending_count = target, 0
        self._pending_count += 1
        if self._pending_count >= self.options.confirm_samples:
            self._switch(target)

    def _switch(self, target: str) -> None:
        if target == "traverse":
            self.theta_b = SIDE[self.mode] * self.gains.backlash_half_gap_rad
            self.x[self.gains.i_T_hs] = 0.0  # reset map: no torque in the gap
        else:
            self.theta_b = SIDE[target] * self.gains.backlash_half_gap_rad
        self.mode = target
        self._pending, self._pending_count = None, 0

    # ------------------------------------------------------------------------------------------------ batch

    def run(self, columns: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Run over a whole log (measurement columns of the simulator's measurements.csv).

        Missing samples (NaN) are held at the last valid value and flagged in ``held``.
        """
        names = ("T_m_ref_N_m", "T_m_N_m", "omega_m_rad_s", "omega_w_rad_s", "p_FW_Pa")
        data = np.column_stack([np.asarray(columns[n], dtype=float) for n in names])
        held = ~np.all(np.isfinite(data), axis=1)
        last = None
        n = data.shape[0]
        mode = np.empty(n, dtype=object)
        T_hs = np.empty(n)
        theta_b = np.empty(n)
        r_c = np.empty(n)
        r_t = np.empty(n)
        for k in range(n):
            row = data[k]
            if held[k]:
                if last is None:
                    row = np.nan_to_num(row)
                else:
                    row = np.where(np.isfinite(row), row, last)
            last = row
            est = self.step(*row)
            mode[k] = est.mode
            T_hs[k] = est.T_hs_N_m
            theta_b[k] = est.theta_b_rad
            r_c[k] = est.residuals[CONTACT]
            r_t[k] = est.residuals[TRAVERSE]
        return {"t_s": np.asarray(columns["t_s"], dtype=float), "mode_hat": mode, "T_hs_hat_N_m": T_hs,
                "theta_b_hat_rad": theta_b, "residual_contact": r_c, "residual_traverse": r_t, "held": held}
