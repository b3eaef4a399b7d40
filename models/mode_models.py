"""Per-mode affine models, derived by ``casadi.jacobian`` from the plant's equations (never typed by hand).

.. math::

    \\dot x = A_i x + B_i u + F_i d, \\qquad y = C_i x

in two coordinate sets (docs/design.md §3):

``paper``
    ``x = [T_m, omega_m, omega_w, theta_d, theta_b, T_hs]``, ``u = [T_m_ref, T_hb]``, ``d = [T_load]``,
    ``y = [T_m, omega_m, omega_w]`` — the paper's Eq. (10). The half-shaft torque is a state; in contact its rate
    is the derivative of the shaft law along the flow, in the gap it is 0.
``observer``
    ``x = [T_m, omega_m, omega_w, T_hs, T_load]`` with the tyre/road torque ``T_load = r F_x`` as a state; same
    ``u`` and ``y``. Two load models:

    - constant load (``tyre_speed_m_s=None``): ``dT_load/dt = d``, an unknown slowly varying torque (the paper's
      view);
    - tyre (``tyre_speed_m_s=v0``): ``T_load = r F_x(kappa(omega_w, v))`` differentiated along the flow and
      linearised at free rolling at ``v0`` (``omega_w = v0 / r``, ``kappa = 0``)::

          dT_load/dt = d_t (domega_w/dt) + (dT/dv) (n / m) T_load / r + d

      with ``d_t = dT/domega_w`` (the tyre's slip damping, r^2 F_z B C D / sqrt(v0^2 + v_floor^2) for the magic
      formula) and ``dT/dv = -d_t / r`` — the tyre reacts to the wheel's acceleration within milliseconds, which a
      constant-load model can only follow with a large gain. Drag, rolling resistance and the curvature of the
      tyre curve stay in the unknown ``d`` (the residual load rate). Both Jacobians are CasADi's.

Each model is also available as a continuous ``control.StateSpace`` and ZOH-sampled at the sensor sample time
(inputs ``[u, d]``).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import control
import numpy as np

from hybridcert.models import equations as eq
from hybridcert.models.automaton import MODES, Mode, contact_side
from hybridcert.models.coordinates import COORDINATES, INPUT_NAMES, OUTPUT_NAMES, SIGNAL_NAMES
from hybridcert.models.parameters import PowertrainParams


@dataclass(frozen=True)
class ModeModel:
    """One mode's affine model in one coordinate set."""

    mode: Mode
    coordinates: str
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    disturbance_names: tuple[str, ...]
    output_names: tuple[str, ...]
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    F: np.ndarray

    @property
    def n_x(self) -> int:
        return self.A.shape[0]

    @property
    def n_u(self) -> int:
        return self.B.shape[1]

    @property
    def n_y(self) -> int:
        return self.C.shape[0]

    def state_space(self) -> control.StateSpace:
        """Continuous ``control.StateSpace`` with inputs ``[u, d]``."""
        BF = np.hstack([self.B, self.F])
        return control.ss(
            self.A, BF, self.C, np.zeros((self.n_y, BF.shape[1])),
            states=list(self.state_names), inputs=list(self.input_names + self.disturbance_names),
            outputs=list(self.output_names), name=f"{self.mode.label}_{self.coordinates}",
        )

    def sampled(self, sample_time_s: float) -> control.StateSpace:
        """ZOH discretisation at ``sample_time_s`` (inputs ``[u, d]`` held over each sample)."""
        return control.sample_system(self.state_space(), sample_time_s, method="zoh")

    def matrices(self) -> dict[str, list[list[float]]]:
        """``A, B, C, F`` as nested lists, for printing and result files."""
        return {k: getattr(self, k).tolist() for k in ("A", "B", "C", "F")}


def _rates(mode: Mode, T_m, om, ow, thd, thb, T_hs, T_ref, T_hb, T_load, K: eq.Constants) -> dict:
    """Time derivatives of the powertrain signals in ``mode``, from the shared equations."""
    side = contact_side(mode)
    T_hs_eff = T_hs if side != 0 else 0.0
    om_dot = eq.motor_acceleration(T_m, om, T_hs_eff, K)
    ow_dot = eq.wheel_acceleration(T_hs_eff, ow, T_hb, T_load, K)
    thd_dot = eq.twist_rate(om, ow, K)
    if side != 0:
        thb_dot = ca.SX(0.0)
        # T_hs' = d/dt of the contact shaft law along the flow (chain rule by CasADi)
        law = eq.contact_shaft_torque(thd, om, ow, side, K)
        z = ca.vertcat(thd, om, ow)
        T_hs_dot = ca.mtimes(ca.jacobian(law, z), ca.vertcat(thd_dot, om_dot, ow_dot))
    else:
        thb_dot = eq.traverse_backlash_rate(thd, thb, om, ow, K)
        T_hs_dot = ca.SX(0.0)
    return {
        "T_m": eq.motor_torque_rate(T_m, T_ref, K),
        "omega_m": om_dot,
        "omega_w": ow_dot,
        "theta_d": thd_dot,
        "theta_b": thb_dot,
        "T_hs": T_hs_dot,
    }


def tyre_load_jacobians(K: eq.Constants, speed_m_s: float) -> tuple[float, float, float]:
    """``(dT/domega_w, dT/dv, dv'/dF_x)`` of ``T_load = r F_x(kappa(omega_w, v))`` and of the vehicle's
    acceleration, at free rolling at ``speed_m_s`` (CasADi Jacobians of the shared equations)."""
    ow, v, F = ca.SX.sym("omega_w"), ca.SX.sym("v"), ca.SX.sym("F_x")
    T = K.r * eq.tyre_force(eq.longitudinal_slip(ow, v, K), K)
    grad = ca.Function("tyre", [ow, v], [ca.jacobian(T, ca.vertcat(ow, v))])(speed_m_s / K.r, speed_m_s)
    dv_dF = ca.Function("veh", [F, v], [ca.jacobian(eq.vehicle_acceleration(F, v, K), F)])(0.0, speed_m_s)
    return float(grad[0]), float(grad[1]), float(dv_dF)


def load_rate_offset(params: PowertrainParams, tyre_speed_m_s: float | None) -> float:
    """The constant term of the tyre load row, ``(dT/dv) dv/dt`` at ``F_x = 0`` and ``v0`` [N m/s] (0 for the
    constant-load model).

    At free rolling the vehicle still decelerates (drag and rolling resistance), so the linearised tyre torque
    rises at this rate until it balances them: without it, the load row pulls T_load^ towards 0 at constant speed
    and the estimator carries a steady T_hs^ bias (-0.29 N m on the default plant). The observer adds it as the
    known mean of the residual load rate ``d`` (CasADi Jacobian and value of the shared equations).
    """
    if tyre_speed_m_s is None:
        return 0.0
    K = eq.Constants.from_params(params)
    _, dT_dv, _ = tyre_load_jacobians(K, tyre_speed_m_s)
    F, v = ca.SX.sym("F_x"), ca.SX.sym("v")
    accel = float(ca.Function("veh", [F, v], [eq.vehicle_acceleration(F, v, K)])(0.0, tyre_speed_m_s))
    return dT_dv * accel


def _affine_model(mode: Mode, coordinates: str, K: eq.Constants, tyre_speed_m_s: float | None = None) -> ModeModel:
    u = ca.SX.sym("u", 2)
    T_ref, T_hb = u[0], u[1]
    if coordinates == "paper":
        x = ca.SX.sym("x", 6)
        d = ca.SX.sym("d", 1)
        T_m, om, ow, thd, thb, T_hs = (x[j] for j in range(6))
        r = _rates(mode, T_m, om, ow, thd, thb, T_hs, T_ref, T_hb, d[0], K)
        f = ca.vertcat(r["T_m"], r["omega_m"], r["omega_w"], r["theta_d"], r["theta_b"], r["T_hs"])
    elif coordinates == "observer":
        x = ca.SX.sym("x", 5)
        d = ca.SX.sym("d", 1)
        T_m, om, ow, T_hs, T_load = (x[j] for j in range(5))
        thd = ca.SX.sym("theta_d")  # does not enter the observer-coordinate rates of T_m, omega, T_hs
        r = _rates(mode, T_m, om, ow, thd, thd, T_hs, T_ref, T_hb, T_load, K)
        T_load_rate = d[0]
        if tyre_speed_m_s is not None:
            dT_dw, dT_dv, dv_dF = tyre_load_jacobians(K, tyre_speed_m_s)
            T_load_rate = dT_dw * r["omega_w"] + dT_dv * dv_dF * T_load / K.r + d[0]
        f = ca.vertcat(r["T_m"], r["omega_m"], r["omega_w"], r["T_hs"], T_load_rate)
        if ca.depends_on(f, thd):
            raise AssertionError("observer-coordinate rates must not depend on theta_d")
    else:
        raise ValueError(f"unknown coordinates '{coordinates}' (known: {', '.join(COORDINATES)})")
    y = x[0:3]
    fn = ca.Function(
        "affine", [x, u, d],
        [ca.jacobian(f, x), ca.jacobian(f, u), ca.jacobian(y, x), ca.jacobian(f, d), f],
    )
    zeros = (np.zeros(x.shape[0]), np.zeros(2), np.zeros(1))
    A, B, C, F, f0 = (np.array(m, dtype=float) for m in fn(*zeros))
    if np.any(f0 != 0.0):
        raise AssertionError(f"{mode.label}: the mode model is not linear (f(0) = {f0.ravel()})")
    names = SIGNAL_NAMES[coordinates]
    return ModeModel(
        mode=mode, coordinates=coordinates, state_names=names["states"], input_names=INPUT_NAMES,
        disturbance_names=names["disturbances"], output_names=OUTPUT_NAMES, A=A, B=B, C=C, F=F,
    )


def mode_models(params: PowertrainParams, coordinates: str = "paper",
                tyre_speed_m_s: float | None = None) -> dict[Mode, ModeModel]:
    """The affine model of every mode of ``params`` in ``coordinates`` (``paper`` or ``observer``).

    ``tyre_speed_m_s``: observer coordinates only; the speed at which the tyre's load model is linearised (None:
    the constant-load model).
    """
    if tyre_speed_m_s is not None:
        if coordinates != "observer":
            raise ValueError("a tyre load model exists in observer coordinates only")
        if not (np.isfinite(tyre_speed_m_s) and tyre_speed_m_s > 0):
            raise ValueError(f"tyre linearisation speed must be > 0 (got {tyre_speed_m_s})")
    K = eq.Constants.from_params(params)
    return {mode: _affine_model(mode, coordinates, K, tyre_speed_m_s) for mode in MODES}
