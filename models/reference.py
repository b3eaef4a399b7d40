"""An independent reference simulator of the nonlinear hybrid plant: plain numpy/scipy, ``solve_ivp`` with events.

This module re-implements the powertrain of docs/design.md §2-3 from the equations, without CasADi and without
:mod:`.equations` or :mod:`.plant`, so that it can check our fast fixed-step simulator
(:func:`.simulate.simulate`). It shares only data with the rest of ``models``: the validated parameters, the
scenarios' input programs and the automaton's edges and guards.

State ``x = [T_m, omega_m, omega_w, theta_d, theta_b, v, p_FW]`` (SI units), input ``w = [T_m_ref, p_MC]``.
Per driven wheel, in mode :math:`q` with contact side :math:`s_q \\in \\{-1, 0, +1\\}`:

.. math::

    \\tau_m \\dot T_m &= \\operatorname{sat}_{L(\\omega_m)}(T_{m,ref}) - T_m,
        \\qquad L(\\omega_m) = \\min(T_{max}, P_{max} / \\max(|\\omega_m|, 10^{-6})) \\\\
    J_m \\dot\\omega_m &= T_m - b_m \\omega_m - \\frac{n}{\\eta\\, i} T_{hs} \\\\
    J_w \\dot\\omega_w &= T_{hs} - b_w \\omega_w - T_{hb} \\tanh(\\omega_w / 0.5) - r F_x \\\\
    \\dot\\theta_d &= \\omega_m / i - \\omega_w \\\\
    \\dot\\theta_b &= \\begin{cases} 0 & \\text{contact} \\\\
        \\dot\\theta_d + (k / c)(\\theta_d - \\theta_b) & \\text{traverse}, c > 0 \\\\
        \\dot\\theta_d & \\text{traverse}, c = 0 \\end{cases} \\\\
    m \\dot v &= n F_x - \\tfrac12 \\rho C_d A v |v| - m g f_r \\tanh(v / 0.1) \\\\
    \\dot p_{FW} &= \\frac{k_{FW}}{\\pi^2 r_{FW}^4} C_{d,v} A_v \\sqrt{2/\\rho_{flu}}\\,
        \\frac{\\Delta p}{(\\Delta p^2 + p_{reg}^2)^{1/4}}, \\qquad \\Delta p = p_{MC} - p_{FW}

with :math:`T_{hs} = k(\\theta_d - s_q \\alpha) + c(\\omega_m / i - \\omega_w)` in contact and 0 in the traverse,
:math:`T_{hb} = 2 \\mu_b \\pi r_{FW}^2 r_b p_{FW}` (Eq. 8), :math:`F_x = F_z D \\sin(C \\arctan(B\\kappa -
E(B\\kappa - \\arctan B\\kappa)))` with :math:`\\kappa = (r\\omega_w - v) / \\sqrt{v^2 + v_{floor}^2}` and
:math:`F_z = m g\\, \\phi_{front} / n`.

Integration: each mode is integrated by :func:`scipy.integrate.solve_ivp` until a terminal event, one per outgoing
edge of the automaton (contact: ``T_hs`` crosses zero in the leaving direction; traverse: ``theta_b`` reaches
``+alpha`` or ``-alpha``). The event state is taken on the far side of the guard (see :func:`_past_the_guard`), the
reset ``theta_b := +-alpha`` is applied on entering contact, and the integration restarts in the new mode. The
default method is Radau: the plant is mildly stiff, which holds explicit methods at their stability boundary (see
:func:`simulate_reference`).

The scenarios' inputs have kinks (the corners of rate-limited ramps). An adaptive integrator that steps over a
kink loses its order there, and its error estimate does not see it reliably, so the reference also restarts the
integration at every input breakpoint (:func:`input_breakpoints`, known for the bundled scenarios). For an input
program without known breakpoints pass ``breakpoints_s`` yourself, or bound the step with ``max_step_s``. The motor
torque limit is also non-smooth (its corner in ``|omega_m|`` and the saturation); the bundled scenarios stay below
it, so no event is placed there.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.integrate import OdeSolution, solve_ivp

from hybridcert.models.automaton import Edge, Mode, contact_side, outgoing_edges
from hybridcert.models.parameters import GRAVITY_M_PER_S2, PowertrainParams
from hybridcert.models.scenarios import Scenario, Sine, TipIn, TipInOut, TipOut

if TYPE_CHECKING:
    from scipy.optimize import OptimizeResult  # the type of solve_ivp's result (an OdeResult)

REFERENCE_STATE_NAMES: tuple[str, ...] = ("T_m", "omega_m", "omega_w", "theta_d", "theta_b", "v", "p_FW")
_IX = {name: j for j, name in enumerate(REFERENCE_STATE_NAMES)}

STATE_SCALE: tuple[float, ...] = (100.0, 300.0, 40.0, 0.05, 0.02, 10.0, 3.0e6)
"""Nominal magnitude of each state (SI units): the default absolute tolerance is ``rtol * STATE_SCALE``."""

BRAKE_DIRECTION_SPEED_RAD_S = 0.5
"""The brake torque opposes the wheel's rotation: ``T_hb * tanh(omega_w / BRAKE_DIRECTION_SPEED_RAD_S)``."""

ROLLING_DIRECTION_SPEED_M_S = 0.1
"""Rolling resistance opposes motion: ``m g f_r tanh(v / ROLLING_DIRECTION_SPEED_M_S)``."""

MOTOR_SPEED_FLOOR_RAD_S = 1e-6
"""The power limit ``P_max / |omega_m|`` uses ``max(|omega_m|, MOTOR_SPEED_FLOOR_RAD_S)``."""


@dataclass(frozen=True)
class ReferenceConstants:
    """The scalars of the plant, computed here from the parameters (independently of :mod:`.equations`).

    Letters as in the paper; ``brake_gain`` is Eq. (8)'s ``T_hb / p_FW`` and ``valve_gain`` Eq. (9)'s factor of
    ``sgn(dp) sqrt(|dp|)``.
    """

    tau_m: float
    J_m: float
    b_m: float
    T_max: float
    P_max: float
    i: float
    eta: float
    alpha: float
    n: int
    k: float
    c: float
    J_w: float
    b_w: float
    r: float
    m: float
    drag_area: float  # 0.5 rho C_d A_f, N s^2 / m^2
    rolling_force: float  # m g f_r, N
    F_z: float
    B: float
    C: float
    D: float
    E: float
    v_floor: float
    brake_gain: float
    valve_gain: float
    p_reg: float

    @classmethod
    def from_params(cls, params: PowertrainParams) -> ReferenceConstants:
        """Constants of a validated parameter set."""
        mo, dl, wh, ve, ty, br = (params.motor, params.driveline, params.wheel, params.vehicle, params.tyre,
                                  params.brake)
        area_fw = math.pi * br.piston_radius_m**2
        return cls(
            tau_m=mo.time_constant_s,
            J_m=mo.inertia_kg_m2,
            b_m=mo.viscous_friction_N_m_s_per_rad,
            T_max=mo.max_torque_N_m,
            P_max=mo.peak_power_W,
            i=dl.gear_ratio,
            eta=dl.efficiency,
            alpha=dl.backlash_half_gap_rad,
            n=dl.half_shaft_count,
            k=dl.half_shaft_stiffness_N_m_per_rad,
            c=dl.half_shaft_damping_N_m_s_per_rad,
            J_w=wh.inertia_kg_m2,
            b_w=wh.viscous_friction_N_m_s_per_rad,
            r=wh.radius_m,
            m=ve.mass_kg,
            drag_area=0.5 * ve.air_density_kg_per_m3 * ve.drag_coefficient * ve.frontal_area_m2,
            rolling_force=ve.mass_kg * GRAVITY_M_PER_S2 * ve.rolling_resistance_coefficient,
            F_z=ve.mass_kg * GRAVITY_M_PER_S2 * ve.front_axle_load_fraction / dl.half_shaft_count,
            B=ty.B,
            C=ty.C,
            D=ty.D,
            E=ty.E,
            v_floor=ty.slip_speed_floor_m_s,
            # Eq. (8): clamp force = p * (pi r_FW^2), two pads, friction mu_b at radius r_b
            brake_gain=2.0 * br.pad_friction_coefficient * area_fw * br.effective_radius_m,
            # Eq. (9): orifice flow Q = C_d A_v sqrt(2 |dp| / rho); piston travel Q / area; p = k_FW travel / area
            valve_gain=(br.wheel_cylinder_stiffness_N_per_m / area_fw**2 * br.valve_flow_coefficient
                        * br.valve_area_m2 * math.sqrt(2.0 / br.fluid_density_kg_per_m3)),
            p_reg=br.pressure_regularisation_Pa,
        )


@dataclass(frozen=True)
class ReferenceSwitch:
    """A mode switch of the reference at ``time_s``."""

    time_s: float
    source: Mode
    target: Mode


@dataclass(frozen=True)
class ReferenceSegment:
    """One call of ``solve_ivp``: a stay in ``mode`` on ``[t_start_s, t_end_s]`` with its dense output."""

    t_start_s: float
    t_end_s: float
    mode: Mode
    solution: OdeSolution = field(repr=False)


@dataclass(frozen=True)
class ReferenceSamples:
    """The reference evaluated on a time grid (dense output): states, mode and half-shaft torque."""

    t_s: np.ndarray  # (N,)
    x: np.ndarray  # (N, 7)
    mode: np.ndarray  # (N,) Mode values
    T_hs: np.ndarray  # (N,) N m


@dataclass(frozen=True)
class ReferenceResult:
    """The reference trajectory at the integrator's own steps, its switches and its cost.

    At a switch the trajectory holds two points with the same time: the state reaching the guard (old mode) and
    the state after the reset (new mode).
    """

    t_s: np.ndarray  # (N,)
    x: np.ndarray  # (N, 7)
    mode: np.ndarray  # (N,) Mode values
    switches: tuple[ReferenceSwitch, ...]
    n_rhs_evaluations: int
    n_jacobian_evaluations: int
    method: str
    rtol: float
    atol: tuple[float, ...]
    max_step_s: float
    breakpoints_s: tuple[float, ...]
    constants: ReferenceConstants = field(repr=False)
    segments: tuple[ReferenceSegment, ...] = field(repr=False)

    def shaft_torque(self) -> np.ndarray:
        """``T_hs`` at the result's points (N m)."""
        return shaft_torque(self.constants, self.x, self.mode)

    def sample(self, t_s: np.ndarray) -> ReferenceSamples:
        """The trajectory on the grid ``t_s`` (see :func:`evaluate_reference`)."""
        return evaluate_reference(self, t_s)


def shaft_torque(K: ReferenceConstants, x: np.ndarray, mode: np.ndarray | Mode | int) -> np.ndarray:
    """Half-shaft torque of states ``x`` (N, 7) or (7,) in ``mode``: the contact law, or exactly 0 in the gap.

    .. math:: T_{hs} = k(\\theta_d - s_q \\alpha) + c(\\omega_m / i - \\omega_w) \\text{ in contact}, \\quad 0
        \\text{ in the traverse}
    """
    x = np.asarray(x, dtype=float)
    modes = np.asarray(mode, dtype=int)
    side = np.select([modes == int(Mode.NEGATIVE_CONTACT), modes == int(Mode.POSITIVE_CONTACT)], [-1.0, 1.0], 0.0)
    theta_d, omega_m, omega_w = x[..., _IX["theta_d"]], x[..., _IX["omega_m"]], x[..., _IX["omega_w"]]
    law = K.k * (theta_d - side * K.alpha) + K.c * (omega_m / K.i - omega_w)
    return np.where(side != 0.0, law, 0.0)


def _limited_torque(T_ref: float, omega_m: float, K: ReferenceConstants) -> float:
    limit = min(K.T_max, K.P_max / max(abs(omega_m), MOTOR_SPEED_FLOOR_RAD_S))
    return min(max(T_ref, -limit), limit)


def vector_field(mode: Mode, x: Sequence[float], w: Sequence[float], K: ReferenceConstants) -> np.ndarray:
    """The right-hand side ``dx/dt`` in ``mode`` at state ``x`` and input ``w = (T_m_ref, p_MC)``."""
    T_m, omega_m, omega_w, theta_d, theta_b, v, p_FW = (float(a) for a in x)
    T_ref, p_MC = float(w[0]), float(w[1])
    side = contact_side(mode)
    twist_rate = omega_m / K.i - omega_w
    if side == 0:
        T_hs = 0.0
        theta_b_rate = twist_rate if K.c == 0.0 else twist_rate + (K.k / K.c) * (theta_d - theta_b)
    else:
        T_hs = K.k * (theta_d - side * K.alpha) + K.c * twist_rate
        theta_b_rate = 0.0
    T_hb = K.brake_gain * p_FW * math.tanh(omega_w / BRAKE_DIRECTION_SPEED_RAD_S)
    kappa = (K.r * omega_w - v) / math.sqrt(v * v + K.v_floor * K.v_floor)
    Bk = K.B * kappa
    F_x = K.F_z * K.D * math.sin(K.C * math.atan(Bk - K.E * (Bk - math.atan(Bk))))
    dp = p_MC - p_FW
    return np.array((
        (_limited_torque(T_ref, omega_m, K) - T_m) / K.tau_m,
        (T_m - K.b_m * omega_m - K.n * T_hs / (K.eta * K.i)) / K.J_m,
        (T_hs - K.b_w * omega_w - T_hb - K.r * F_x) / K.J_w,
        twist_rate,
        theta_b_rate,
        (K.n * F_x - K.drag_area * v * abs(v) - K.rolling_force * math.tanh(v / ROLLING_DIRECTION_SPEED_M_S)) / K.m,
        K.valve_gain * dp / (dp * dp + K.p_reg * K.p_reg) ** 0.25,
    ))


def _guard_value(edge: Edge, x: Sequence[float], K: ReferenceConstants) -> float:
    """The edge fires when this becomes > 0 (``direction * (signal - threshold)``, as in the automaton)."""
    g = edge.guard
    if g.signal == "T_hs":
        side = contact_side(edge.source)
        signal = K.k * (x[_IX["theta_d"]] - side * K.alpha) + K.c * (x[_IX["omega_m"]] / K.i - x[_IX["omega_w"]])
    else:
        signal = x[_IX[g.signal]]
    return g.value(float(signal), K.alpha)


def _apply_reset(edge: Edge, x: np.ndarray, K: ReferenceConstants) -> np.ndarray:
    """theta_b := side * alpha on entering contact; leaving contact changes no state (T_hs := 0 is the mode's)."""
    x = np.array(x, dtype=float)
    side = contact_side(edge.target)
    if side != 0:
        x[_IX["theta_b"]] = side * K.alpha
    return x


def _ramp_corners(t0: float, v0: float, v1: float, rate: float) -> list[float]:
    if v0 == v1:
        return []
    if rate <= 0:
        return [t0]
    return [t0, t0 + abs(v1 - v0) / rate]


def input_breakpoints(scenario: Scenario, t_end_s: float | None = None) -> tuple[float, ...]:
    """Times in ``(0, t_end_s)`` where the scenario's input is not smooth (ramp corners and steps).

    Known for the bundled scenarios (tip-out, tip-in, tip-in-out; sine is smooth). Any other scenario returns no
    breakpoints: pass them to :func:`simulate_reference` yourself, or bound its step with ``max_step_s``.
    """
    t_end = float(scenario.duration_s if t_end_s is None else t_end_s)
    times: list[float] = []
    if isinstance(scenario, TipOut):
        s = scenario
        times += _ramp_corners(s.tip_out_time_s, s.drive_torque_N_m, s.regen_torque_N_m, s.torque_rate_N_m_per_s)
        p_rate = s.brake_pressure_Pa / s.brake_rise_time_s if s.brake_rise_time_s > 0 else 0.0
        times += _ramp_corners(s.tip_out_time_s, 0.0, s.brake_pressure_Pa, p_rate)
    elif isinstance(scenario, TipIn):
        s = scenario
        times += _ramp_corners(s.tip_in_time_s, s.regen_torque_N_m, s.drive_torque_N_m, s.torque_rate_N_m_per_s)
    elif isinstance(scenario, TipInOut):
        s = scenario
        ramp_s = (s.high_torque_N_m - s.low_torque_N_m) / s.torque_rate_N_m_per_s
        for j in range(math.ceil(t_end / s.period_s) + 1):
            start = j * s.period_s
            if j >= 1:
                times += [start, start + ramp_s]
            times += [start + s.period_s / 2, start + s.period_s / 2 + ramp_s]
    elif isinstance(scenario, Sine):
        pass
    return tuple(sorted({t for t in times if 0.0 < t < t_end}))


def _ramp_scalar(t: float, t0: float, v0: float, v1: float, rate: float) -> float:
    """Scalar twin of the scenarios' ramp: v0 before t0, then |rate| per second to v1, then v1."""
    if rate <= 0 or v0 == v1:
        return v0 if t < t0 else v1
    frac = min(max((t - t0) / (abs(v1 - v0) / rate), 0.0), 1.0)
    return v0 + (v1 - v0) * frac


def scalar_inputs(scenario: Scenario) -> Callable[[float], tuple[float, float]]:
    """``t -> (T_m_ref, p_MC)`` as plain floats, for the integrator's many single-time calls.

    For the bundled scenarios the input program is evaluated with :mod:`math`, about 20 times cheaper than the
    array code of :meth:`Scenario.inputs` (20 us a call), which it reproduces (a test checks that to 1e-12). Any
    other scenario type goes through :meth:`Scenario.inputs`.
    """
    kind = type(scenario)
    if kind is TipOut:
        so = scenario
        p_rate = so.brake_pressure_Pa / so.brake_rise_time_s if so.brake_rise_time_s > 0 else 0.0

        def tip_out(t: float) -> tuple[float, float]:
            return (_ramp_scalar(t, so.tip_out_time_s, so.drive_torque_N_m, so.regen_torque_N_m,
                                 so.torque_rate_N_m_per_s),
                    _ramp_scalar(t, so.tip_out_time_s, 0.0, so.brake_pressure_Pa, p_rate))

        return tip_out
    if kind is TipIn:
        si = scenario

        def tip_in(t: float) -> tuple[float, float]:
            return (_ramp_scalar(t, si.tip_in_time_s, si.regen_torque_N_m, si.drive_torque_N_m,
                                 si.torque_rate_N_m_per_s), 0.0)

        return tip_in
    if kind is TipInOut:
        sq = scenario
        span = sq.high_torque_N_m - sq.low_torque_N_m
        ramp_s = span / sq.torque_rate_N_m_per_s

        def tip_in_out(t: float) -> tuple[float, float]:
            phase = t % sq.period_s
            if phase < sq.period_s / 2:
                if t < sq.period_s:
                    return sq.high_torque_N_m, 0.0
                return sq.low_torque_N_m + span * min(max(phase / ramp_s, 0.0), 1.0), 0.0
            return sq.high_torque_N_m - span * min(max((phase - sq.period_s / 2) / ramp_s, 0.0), 1.0), 0.0

        return tip_in_out
    if kind is Sine:
        sn = scenario

        def sine(t: float) -> tuple[float, float]:
            return (sn.amplitude_N_m * math.cos(2 * math.pi * (t - sn.crossing_time_s) / sn.period_s + math.pi / 2),
                    0.0)

        return sine

    def generic(t: float) -> tuple[float, float]:
        T_ref, p_MC = scenario.inputs(np.array([t]))
        return float(np.asarray(T_ref).reshape(-1)[0]), float(np.asarray(p_MC).reshape(-1)[0])

    return generic


def _past_the_guard(solution: OdeSolution, t_event: float, t_limit: float, edge: Edge,
                    K: ReferenceConstants) -> tuple[float, np.ndarray]:
    """The first time at or after ``t_event`` (in floating point) where the edge's guard is > 0, and the state.

    ``solve_ivp`` locates a root of the guard to a few ulps of t, on either side. A state a hair before the
    crossing would start the next mode on the wrong side of the surface it has just crossed (leaving positive
    contact with T_hs still > 0 makes theta_b rise above +alpha at once), so the switch is moved forward by ulps,
    doubling the stride, until the guard has fired. The shift is ~1e-15 s.
    """
    t = t_event
    stride = 0.0
    for _ in range(200):
        x = np.asarray(solution(t), dtype=float)
        if _guard_value(edge, x, K) > 0.0 or t >= t_limit:
            return t, x
        stride = max(2.0 * stride, math.ulp(t))
        t = min(t + stride, t_limit)
    raise RuntimeError(f"guard '{edge.describe()}' does not fire after t = {t_event!r} s")  # pragma: no cover


def _absolute_tolerance(rtol: float, atol: float | Sequence[float] | None) -> np.ndarray:
    """The absolute tolerance, one per state: ``atol`` broadcast to the 7 states, or ``rtol * STATE_SCALE``.

    Parameters
    ----------
    rtol
        The relative tolerance (used only when ``atol`` is None).
    atol
        A scalar, one value per state, or None.

    Returns
    -------
    numpy.ndarray
        (7,) absolute tolerances, a fresh array.
    """
    if atol is None:
        return rtol * np.asarray(STATE_SCALE)
    return np.broadcast_to(np.asarray(atol, dtype=float), (len(STATE_SCALE),)).copy()


def _restart_times(scenario: Scenario, t_end: float, breakpoints_s: Sequence[float] | None) -> tuple[float, ...]:
    """The sorted times in ``(0, t_end)`` at which the integration restarts (the input's kinks and steps).

    Parameters
    ----------
    scenario
        The input program; its :func:`input_breakpoints` are used when ``breakpoints_s`` is None.
    t_end
        End of the integration, in seconds.
    breakpoints_s
        Breakpoints given by the caller (any order, those outside ``(0, t_end)`` dropped), or None.

    Returns
    -------
    tuple of float
        The breakpoints in increasing order.
    """
    if breakpoints_s is None:
        return tuple(input_breakpoints(scenario, t_end))
    return tuple(sorted(float(b) for b in breakpoints_s if 0.0 < b < t_end))


def _guard_event(edge: Edge, K: ReferenceConstants) -> Callable[[float, np.ndarray], float]:
    """A terminal ``solve_ivp`` event for ``edge``: its guard value, firing when it rises through zero.

    Parameters
    ----------
    edge
        An outgoing edge of the automaton.
    K
        The plant's constants.

    Returns
    -------
    callable
        ``event(t, y)`` with the attributes ``terminal = True`` and ``direction = 1.0``.
    """
    def event(t: float, y: np.ndarray) -> float:
        return _guard_value(edge, y, K)
    event.terminal = True  # type: ignore[attr-defined]
    event.direction = 1.0  # type: ignore[attr-defined]
    return event


def _mode_functions(
    K: ReferenceConstants, inputs: Callable[[float], tuple[float, float]],
) -> tuple[dict[Mode, Callable[[float, np.ndarray], np.ndarray]],
           dict[Mode, list[Callable[[float, np.ndarray], float]]], list[int]]:
    """The right-hand side and the guard events of every mode, and a counter of right-hand-side calls.

    Parameters
    ----------
    K
        The plant's constants.
    inputs
        ``t -> (T_m_ref, p_MC)`` (see :func:`scalar_inputs`).

    Returns
    -------
    rhs_of : dict
        Per mode, ``rhs(t, y)`` for ``solve_ivp``; each call adds one to the counter.
    events_of : dict
        Per mode, one terminal event per outgoing edge, in the order of :func:`outgoing_edges`.
    n_calls : list of int
        A one-element list: the number of right-hand-side calls so far, shared by all modes.
    """
    n_calls = [0]

    def make_rhs(mode: Mode) -> Callable[[float, np.ndarray], np.ndarray]:
        def rhs(t: float, y: np.ndarray) -> np.ndarray:
            n_calls[0] += 1
            return vector_field(mode, y, inputs(t), K)
        return rhs

    rhs_of = {m: make_rhs(m) for m in Mode}
    events_of = {m: [_guard_event(e, K) for e in outgoing_edges(m)] for m in Mode}
    return rhs_of, events_of, n_calls


@dataclass
class _Trajectory:
    """The reference's output as it grows: pieces of points, the switches and the ``solve_ivp`` segments."""

    t: list[np.ndarray]
    x: list[np.ndarray]
    mode: list[np.ndarray]
    switches: list[ReferenceSwitch] = field(default_factory=list)
    segments: list[ReferenceSegment] = field(default_factory=list)

    @classmethod
    def starting_at(cls, t: float, x: np.ndarray, mode: Mode) -> _Trajectory:
        """A trajectory holding only its initial point.

        Parameters
        ----------
        t
            Initial time, in seconds.
        x
            Initial state (7,); the trajectory keeps a view of it.
        mode
            Initial mode.

        Returns
        -------
        _Trajectory
            The trajectory with one point.
        """
        return cls(t=[np.array([t])], x=[x[None, :]], mode=[np.array([int(mode)])])

    def add_stay_to_stop(self, sol: OptimizeResult, t: float, t_stop: float, mode: Mode) -> np.ndarray:
        """Record a ``solve_ivp`` call that reached ``t_stop`` without an event.

        Parameters
        ----------
        sol
            The ``solve_ivp`` result (status 0), started at ``t``.
        t, t_stop
            The interval integrated, in seconds.
        mode
            The mode of the stay.

        Returns
        -------
        numpy.ndarray
            The state at ``t_stop`` (7,), a copy.
        """
        self.segments.append(ReferenceSegment(t, t_stop, mode, sol.sol))
        self.t.append(sol.t[1:])
        self.x.append(sol.y[:, 1:].T)
        self.mode.append(np.full(sol.t.size - 1, int(mode)))
        return sol.y[:, -1].copy()

    def add_switch(self, sol: OptimizeResult, t: float, t_stop: float, mode: Mode,
                   K: ReferenceConstants) -> tuple[float, np.ndarray, Mode]:
        """Record a ``solve_ivp`` call that ended on a guard event, and the switch it causes.

        The earliest guard that fired decides the edge. The stay ends just past the guard (see
        :func:`_past_the_guard`) with the state reaching it; then the reset state is recorded at the same time
        in the edge's target mode.

        Parameters
        ----------
        sol
            The ``solve_ivp`` result (status 1, a terminal event), started at ``t``.
        t, t_stop
            The interval the call was asked to integrate, in seconds.
        mode
            The mode of the stay.
        K
            The plant's constants.

        Returns
        -------
        t_star : float
            The switching time, in seconds.
        x : numpy.ndarray
            The state after the reset (7,).
        target : Mode
            The mode entered.
        """
        fired = [(float(te[0]), j) for j, te in enumerate(sol.t_events) if te.size]
        t_event, j = min(fired)
        edge = outgoing_edges(mode)[j]
        t_star, x_star = _past_the_guard(sol.sol, t_event, t_stop, edge, K)
        self.segments.append(ReferenceSegment(t, t_star, mode, sol.sol))
        inside = sol.t[1:-1]
        self.t.append(np.concatenate([inside, [t_star]]))
        self.x.append(np.vstack([sol.y[:, 1:-1].T, x_star[None, :]]))
        self.mode.append(np.full(inside.size + 1, int(mode)))
        x = _apply_reset(edge, x_star, K)
        self.switches.append(ReferenceSwitch(time_s=t_star, source=mode, target=edge.target))
        self.t.append(np.array([t_star]))
        self.x.append(x[None, :].copy())
        self.mode.append(np.array([int(edge.target)]))
        return t_star, x, edge.target


def _integrate_mode_by_mode(
    rhs_of: Mapping[Mode, Callable[[float, np.ndarray], np.ndarray]],
    events_of: Mapping[Mode, list[Callable[[float, np.ndarray], float]]],
    x0: Sequence[float] | np.ndarray,
    mode0: Mode,
    stops: Sequence[float],
    solver: Mapping[str, Any],
    K: ReferenceConstants,
    max_switches: int,
) -> tuple[_Trajectory, int]:
    """Call ``solve_ivp`` stay by stay from t = 0 to the last stop, switching mode at every guard event.

    Each call runs in the current mode from the current time to the next stop (an input breakpoint or the end),
    and ends there or at the first guard event; at an event the switch and reset are applied and the next call
    starts in the new mode at the switching time.

    Parameters
    ----------
    rhs_of, events_of
        Per mode, the right-hand side and the terminal guard events (see :func:`_mode_functions`).
    x0, mode0
        Initial state (7,) and mode, at t = 0.
    stops
        Increasing times > 0 at which a call ends; the last is the end of the integration.
    solver
        Keyword arguments of ``solve_ivp``: ``method``, ``rtol``, ``atol`` and ``max_step``.
    K
        The plant's constants.
    max_switches
        Raise ``RuntimeError`` after this many mode switches (Zeno behaviour).

    Returns
    -------
    trajectory : _Trajectory
        The points, switches and segments.
    njev : int
        Jacobian evaluations over all calls.
    """
    t_end = stops[-1]
    t = 0.0
    x = np.asarray(x0, dtype=float).copy()
    mode = Mode(mode0)
    trajectory = _Trajectory.starting_at(t, x, mode)
    njev = 0
    while t < t_end:
        t_stop = next(s for s in stops if s > t)
        sol = solve_ivp(rhs_of[mode], (t, t_stop), x, **solver, events=events_of[mode], dense_output=True)
        njev += int(sol.njev)
        if sol.status < 0:
            raise RuntimeError(f"solve_ivp failed at t = {t:.9f} s in {mode.label}: {sol.message}")
        if sol.status == 0:
            t, x = t_stop, trajectory.add_stay_to_stop(sol, t, t_stop, mode)
            continue
        t, x, mode = trajectory.add_switch(sol, t, t_stop, mode, K)
        if len(trajectory.switches) > max_switches:
            raise RuntimeError(f"more than {max_switches} mode switches by t = {t:.9f} s (Zeno behaviour)")
    return trajectory, njev


def simulate_reference(
    params: PowertrainParams,
    scenario: Scenario,
    x0: Sequence[float] | np.ndarray,
    mode0: Mode,
    *,
    duration_s: float | None = None,
    method: str = "Radau",
    rtol: float = 1e-10,
    atol: float | Sequence[float] | None = None,
    max_step_s: float = math.inf,
    breakpoints_s: Sequence[float] | None = None,
    max_switches: int = 10_000,
) -> ReferenceResult:
    """Integrate the hybrid plant with ``solve_ivp`` and terminal guard events, mode by mode.

    Parameters
    ----------
    params
        The parameter set (its constants are computed by :meth:`ReferenceConstants.from_params`).
    scenario
        The input program; its duration unless ``duration_s`` is given.
    x0, mode0
        Initial state (7,) and mode. For a like-for-like comparison use
        :func:`.simulate.initial_state` (which needs the CasADi plant, so it is not called here).
    method
        Any ``solve_ivp`` method; default ``'Radau'`` (implicit, order 5). The plant is mildly stiff: the
        spectral radius of its Jacobian is 350-630 /s along the tip-out (tyre slip, valve flow, the gap's
        relaxation ``k / c``), so an explicit method is held at its stability boundary (DOP853 takes ~11 ms steps,
        ``h rho ~ 6``) where its error control no longer follows ``rtol``: at ``rtol = 1e-10`` DOP853 is off by
        1e-6 of the states' ranges, Radau by 2e-10. ``'LSODA'`` is the fastest for a given accuracy.
    rtol
        Relative tolerance of ``solve_ivp`` (default 1e-10).
    atol
        Absolute tolerance, a scalar or one per state; default ``rtol * STATE_SCALE``.
    max_step_s
        Step bound for ``solve_ivp`` (default unbounded). Needed only for inputs with unknown breakpoints.
    breakpoints_s
        Times at which to restart the integration because the input has a kink or a step there; default
        :func:`input_breakpoints` of the scenario.
    max_switches
        Raise ``RuntimeError`` after this many mode switches (Zeno behaviour).

    Returns
    -------
    ReferenceResult
        The integrator's points, the switches, the dense output, and the cost: every call of the right-hand
        side (including those of finite-difference Jacobians, which ``solve_ivp``'s ``nfev`` leaves out) and the
        number of Jacobians. Event location evaluates guards on the dense output and costs no RHS evaluation.
    """
    K = ReferenceConstants.from_params(params)
    t_end = float(scenario.duration_s if duration_s is None else duration_s)
    atol_vec = _absolute_tolerance(rtol, atol)
    bps = _restart_times(scenario, t_end, breakpoints_s)
    rhs_of, events_of, n_calls = _mode_functions(K, scalar_inputs(scenario))

    solver = {"method": method, "rtol": rtol, "atol": atol_vec, "max_step": max_step_s}
    trajectory, njev = _integrate_mode_by_mode(rhs_of, events_of, x0, mode0, (*bps, t_end), solver, K, max_switches)

    return ReferenceResult(
        t_s=np.concatenate(trajectory.t),
        x=np.vstack(trajectory.x),
        mode=np.concatenate(trajectory.mode),
        switches=tuple(trajectory.switches),
        n_rhs_evaluations=n_calls[0],
        n_jacobian_evaluations=njev,
        method=method,
        rtol=float(rtol),
        atol=tuple(float(a) for a in atol_vec),
        max_step_s=float(max_step_s),
        breakpoints_s=bps,
        constants=K,
        segments=tuple(trajectory.segments),
    )


def evaluate_reference(result: ReferenceResult, t_s: np.ndarray) -> ReferenceSamples:
    """The reference on an arbitrary time grid, from the segments' dense output.

    A time equal to a switching instant is evaluated in the mode entered there (after the reset), as a
    simulator's grid point after the switch would be. Times outside ``[0, t_end]`` (beyond a rounding slack of
    1e-9 s) are errors.

    Parameters
    ----------
    t_s
        Times (N,), in seconds, in any order.
    """
    t = np.asarray(t_s, dtype=float).reshape(-1)
    seg_end = result.segments[-1].t_end_s
    slack = 1e-9 * max(1.0, seg_end)  # a grid's last point k * h may overshoot the duration by rounding
    if t.size and (t.min() < -slack or t.max() > seg_end + slack):
        raise ValueError(f"times must lie in [0, {seg_end}] s (got [{t.min()}, {t.max()}])")
    starts = np.array([s.t_start_s for s in result.segments])
    which = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(result.segments) - 1)
    x = np.zeros((t.size, len(REFERENCE_STATE_NAMES)))
    mode = np.zeros(t.size, dtype=int)
    for j in np.unique(which):
        seg = result.segments[j]
        rows = np.flatnonzero(which == j)
        x[rows] = np.asarray(seg.solution(t[rows])).T.reshape(rows.size, -1)
        mode[rows] = int(seg.mode)
        if contact_side(seg.mode) != 0:
            # the reset value, exactly (the dense output holds it up to rounding)
            x[rows, _IX["theta_b"]] = contact_side(seg.mode) * result.constants.alpha
    return ReferenceSamples(t_s=t, x=x, mode=mode, T_hs=shaft_torque(result.constants, x, mode))
