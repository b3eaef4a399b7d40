"""The integrated nonlinear plant (DESIGN §2), built once from a parameter set, then frozen.

State ``x = [T_m, omega_m, omega_w, theta_d, theta_b, v, p_FW]`` (SI units), input ``w = [T_m_ref, p_MC]`` (motor
torque command, master-cylinder pressure). The half-shaft torque is not a state of the nonlinear plant: it is the
shaft law of the current mode, ``T_hs = k (theta_d - theta_b) + c (omega_m / i - omega_w)`` in contact and exactly
0 in the gap.

For each mode, :class:`Plant` holds compiled CasADi Functions: the vector field, a classic RK4 step, a
``mapaccum`` chunk of RK4 steps (for the simulator's inner loop), the guard values of the mode's outgoing edges,
and the signals (T_hs, T_hb, T_load, slip, F_x) a recorder needs. Consumers call them; nobody rebuilds them.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from models import equations as eq
from models.automaton import MODES, Mode, contact_side, outgoing_edges
from models.parameters import PowertrainParams

STATE_NAMES: tuple[str, ...] = ("T_m", "omega_m", "omega_w", "theta_d", "theta_b", "v", "p_FW")
STATE_UNITS: tuple[str, ...] = ("N_m", "rad_s", "rad_s", "rad", "rad", "m_s", "Pa")
INPUT_NAMES: tuple[str, ...] = ("T_m_ref", "p_MC")
INPUT_UNITS: tuple[str, ...] = ("N_m", "Pa")
SIGNAL_NAMES: tuple[str, ...] = ("T_hs", "T_hb", "T_load", "slip", "F_x", "T_m_ref_limited")
N_X = len(STATE_NAMES)
N_W = len(INPUT_NAMES)
IX = {name: j for j, name in enumerate(STATE_NAMES)}

BRAKE_DIRECTION_SPEED_RAD_S = 0.5
"""Brake friction opposes wheel rotation: T_hb * tanh(omega_w / this). Above a few rad/s it is T_hb."""


class BufferedFunction:
    """Zero-copy evaluation of a CasADi Function on preallocated numpy arrays (about a microsecond a call).

    ``args[j]`` and ``res[j]`` are C-ordered arrays holding the transpose of the CasADi (column-major) matrices.
    """

    def __init__(self, fn: ca.Function):
        self.fn = fn
        self.args = [np.zeros(fn.size_in(j)[::-1]) for j in range(fn.n_in())]
        self.res = [np.zeros(fn.size_out(j)[::-1]) for j in range(fn.n_out())]
        self._buf, self._eval = fn.buffer()
        for j, a in enumerate(self.args):
            self._buf.set_arg(j, memoryview(a))
        for j, r in enumerate(self.res):
            self._buf.set_res(j, memoryview(r))

    def __call__(self) -> list[np.ndarray]:
        self._eval()
        return self.res


def _shaft_torque(mode: Mode, x, K: eq.Constants):
    side = contact_side(mode)
    if side == 0:
        return ca.SX(0.0)
    return eq.contact_shaft_torque(x[IX["theta_d"]], x[IX["omega_m"]], x[IX["omega_w"]], side, K)


def _contact_shaft_torque_any(mode_side: int, x, K: eq.Constants):
    return eq.contact_shaft_torque(x[IX["theta_d"]], x[IX["omega_m"]], x[IX["omega_w"]], mode_side, K)


def _vector_field(mode: Mode, x, w, K: eq.Constants):
    T_m, omega_m, omega_w, theta_d, theta_b, v, p_FW = (x[j] for j in range(N_X))
    T_ref, p_MC = w[0], w[1]
    T_hs = _shaft_torque(mode, x, K)
    T_hb = eq.brake_torque(p_FW, K) * ca.tanh(omega_w / BRAKE_DIRECTION_SPEED_RAD_S)
    F_x = eq.tyre_force(eq.longitudinal_slip(omega_w, v, K), K)
    if contact_side(mode) == 0:
        theta_b_rate = eq.traverse_backlash_rate(theta_d, theta_b, omega_m, omega_w, K)
    else:
        theta_b_rate = ca.SX(0.0)
    return ca.vertcat(
        eq.motor_torque_rate(T_m, eq.motor_torque_limit(T_ref, omega_m, K), K),
        eq.motor_acceleration(T_m, omega_m, T_hs, K),
        eq.wheel_acceleration(T_hs, omega_w, T_hb, K.r * F_x, K),
        eq.twist_rate(omega_m, omega_w, K),
        theta_b_rate,
        eq.vehicle_acceleration(F_x, v, K),
        eq.wheel_cylinder_pressure_rate(p_FW, p_MC, K),
    )


def _guard_values(mode: Mode, x, K: eq.Constants):
    """One value per outgoing edge (automaton order); an edge fires when its value becomes > 0."""
    values = []
    for edge in outgoing_edges(mode):
        g = edge.guard
        if g.signal == "T_hs":
            signal = _contact_shaft_torque_any(contact_side(mode), x, K)
        else:
            signal = x[IX[g.signal]]
        values.append(g.direction * (signal - g.threshold_alpha * K.alpha))
    return ca.vertcat(*values)


def _signals(mode: Mode, x, w, K: eq.Constants):
    omega_m, omega_w, v, p_FW = x[IX["omega_m"]], x[IX["omega_w"]], x[IX["v"]], x[IX["p_FW"]]
    kappa = eq.longitudinal_slip(omega_w, v, K)
    F_x = eq.tyre_force(kappa, K)
    return ca.vertcat(
        _shaft_torque(mode, x, K),
        eq.brake_torque(p_FW, K),
        K.r * F_x,
        kappa,
        F_x,
        eq.motor_torque_limit(w[0], omega_m, K),
    )


@dataclass(frozen=True)
class ModeFunctions:
    """Compiled CasADi Functions of one mode."""

    mode: Mode
    rhs: ca.Function  # (x, w) -> xdot
    jacobian: ca.Function  # (x, w) -> d xdot / d x
    step: ca.Function  # (x, W[3 x n_w], h) -> (x_next, guards(x_next))
    guards: ca.Function  # (x) -> guard values
    signals: ca.Function  # (x, w) -> SIGNAL_NAMES
    chunk: ca.Function  # mapaccum of step over chunk_steps


@dataclass(frozen=True)
class Plant:
    """The nonlinear plant of one parameter set: constants and per-mode compiled functions."""

    params: PowertrainParams
    constants: eq.Constants
    chunk_steps: int
    modes: dict[Mode, ModeFunctions] = field(repr=False)

    def shaft_torque(self, mode: Mode, x: np.ndarray) -> float:
        """T_hs of ``mode`` at state ``x`` (0 in the traverse)."""
        return float(self.modes[mode].signals(x, np.zeros(N_W))[0])

    def contact_shaft_torque(self, side: int, x: np.ndarray) -> float:
        """The contact shaft law at ``x`` as if in contact on ``side`` (+1/-1), whatever the current mode."""
        K = self.constants
        return (
            K.k * (x[IX["theta_d"]] - side * K.alpha)
            + K.c * (x[IX["omega_m"]] / K.i - x[IX["omega_w"]])
        )

    def spectral_radius(self, x: np.ndarray, w: np.ndarray) -> float:
        """Largest |eigenvalue| of the vector field's Jacobian over all modes at (x, w): the stiffness."""
        radii = [np.max(np.abs(np.linalg.eigvals(np.array(f.jacobian(x, w))))) for f in self.modes.values()]
        return float(max(radii))


def build_plant(params: PowertrainParams, chunk_steps: int = 200) -> Plant:
    """Build, compile and freeze the nonlinear plant for ``params``."""
    K = eq.Constants.from_params(params)
    x = ca.SX.sym("x", N_X)
    w = ca.SX.sym("w", N_W)
    W = ca.SX.sym("W", N_W, 3)  # inputs at t, t + h/2, t + h
    h = ca.SX.sym("h")
    modes: dict[Mode, ModeFunctions] = {}
    for mode in MODES:
        f = _vector_field(mode, x, w, K)
        rhs = ca.Function(f"rhs_{mode.label}", [x, w], [f], ["x", "w"], ["xdot"])
        k1 = rhs(x, W[:, 0])
        k2 = rhs(x + 0.5 * h * k1, W[:, 1])
        k3 = rhs(x + 0.5 * h * k2, W[:, 1])
        k4 = rhs(x + h * k3, W[:, 2])
        x_next = x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
        guards = ca.Function(f"guards_{mode.label}", [x], [_guard_values(mode, x, K)], ["x"], ["g"])
        step = ca.Function(
            f"rk4_{mode.label}", [x, W, h], [x_next, guards(x_next)], ["x", "W", "h"], ["x_next", "g"]
        )
        modes[mode] = ModeFunctions(
            mode=mode,
            rhs=rhs,
            jacobian=ca.Function(f"jac_{mode.label}", [x, w], [ca.jacobian(f, x)]),
            step=step,
            guards=guards,
            signals=ca.Function(f"signals_{mode.label}", [x, w], [_signals(mode, x, w, K)]),
            chunk=step.mapaccum(f"chunk_{mode.label}", chunk_steps),
        )
    return Plant(params=params, constants=K, chunk_steps=chunk_steps, modes=modes)
