"""The plant simulator: fixed-step RK4 on a grid aligned with the sensor sample time, with exact mode switching.

Inside a mode the plant is smooth, so the simulator integrates it in chunks of RK4 steps, each one call of
compiled code: the native driver loop (``hybridcert_run_steps``, see :mod:`.plant`), which stops at the first
step at whose end a guard fires, or ``mapaccum`` chunks on the SX virtual machine, scanned the same way (both
backends take the same decisions and give the same results). When a guard of the current mode changes sign within
a step, the switching instant is located on the length of the RK4 sub-step from the step's start (to
``event_tolerance_s``: a secant step and inverse quadratic interpolation, then a bracket of that width around the
estimate, Brent's method if that fails; the state taken is the one past the guard), the reset map of the edge is
applied (theta_b := +-alpha on entering contact), and the remainder of the step is integrated in the new mode, so
the grid stays aligned.

Grid and step
-------------
The *grid* is fixed for a run: ``step_s = Ts / ceil(Ts / max_step_s)`` divides the sensor sample time ``Ts`` (the
default ``max_step_s = Ts = 1 ms`` gives one grid point per sample); the result holds a row at every grid point
(``on_grid``) plus one at every switching instant, so :func:`.sensors.sample_indices` keeps working unchanged.

The RK4 *integration step* is ``h = step_s / m`` for an integer ``m >= 1`` chosen from the stiffness and kept
safe during the run: the spectral radius ``rho`` of the current mode's Jacobian grows to ~1e4 /s near standstill
(the tyre's slip stiffness goes as ``1 / sqrt(v^2 + v_floor^2)``), beyond RK4's stability limit ``h rho <= 2.785``
at the grid step. ``m`` is chosen so that ``h * rho <= stiffness_margin / step_growth_allowance`` (the target);
inside a chunk a cheap rigorous upper bound of ``rho`` is checked every ``stiffness_check_steps`` steps and at the
chunk's end, and the chunk stops where it exceeds the target. There ``rho`` is computed exactly (eigenvalues): if
``h * rho > stiffness_margin`` the chunk is rejected and integrated again with a smaller step, otherwise it is kept
and the step shrinks from there on. Refinement multiplies ``m`` by an integer, so the integration points stay on
``k * step_s / m`` and every grid point is an integration point; ``m`` shrinks again (the step grows) only at grid
points. The step used for each row is ``SimulationResult.integration_step_s``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from scipy.linalg.lapack import dgeev as _dgeev
from scipy.linalg.lapack import zgetrf as _zgetrf
from scipy.linalg.lapack import zgetri as _zgetri
from scipy.optimize import brentq

from hybridcert.models.automaton import Edge, Mode, contact_side, outgoing_edges
from hybridcert.models.errors import ScenarioError, SimulationError
from hybridcert.models.plant import DRIVER_STEPS, IX, N_W, N_X, SIGNAL_NAMES, Plant, Workspace, spectral_radius
from hybridcert.models.scenarios import Scenario

_DONE, _FIRED, _STIFF = 0, 1, 2  # how a chunk ended (see hybridcert_run_steps in models.plant)

RK4_STABILITY_LIMIT = 2.785
"""RK4's stability interval on the negative real axis is [-2.785, 0] (2.828 on the imaginary axis)."""


@dataclass(frozen=True)
class SimulationOptions:
    """Integrator settings; every tolerance is recorded with the result.

    Attributes
    ----------
    max_step_s
        Largest grid step; the grid step is the largest divisor ``Ts / n`` of the sensor sample time below it.
        The default, 1 ms (one RK4 step per sensor sample), keeps the states within ~5e-7 of their ranges and the
        switching instants within ~1e-8 s of a tight reference on the bundled scenarios (the requirement of the
        reference-agreement tests is 0.5 % and 10 us).
    stiffness_margin
        Bound on ``h * rho`` (RK4 step times the spectral radius of the Jacobian) wherever the stiffness is
        checked; a chunk that breaks it is integrated again with a smaller step. Must lie below
        :data:`RK4_STABILITY_LIMIT` (2.785); the default 2.0 leaves a factor 1.4.
    step_growth_allowance
        The step is chosen for ``h * rho <= stiffness_margin / step_growth_allowance`` (1.25 by default, where
        RK4's per-step decay of the fastest mode, 0.31, is within 7 % of the exact 0.29). On the 40 km/h
        tip-out ``rho`` is 400-640 /s until the vehicle slows down, so the step is the grid step, 1 ms; it
        halves below about 20 km/h (``rho`` grows as the speed falls) and shrinks further towards standstill.
    stiffness_check_steps
        Steps between two checks of the cheap stiffness bound inside a chunk (also checked at its last step).
    event_tolerance_s
        Width of the bracket of a located switching instant (the state recorded is the one at its far end, where
        the guard has fired).
    max_switches_per_step
        More switches within one step are reported as Zeno behaviour.
    max_substeps
        Largest ``m``, the number of RK4 steps per grid step; needing more is an error.
    """

    max_step_s: float = 1e-3
    stiffness_margin: float = 2.0
    step_growth_allowance: float = 1.6
    stiffness_check_steps: int = 100
    event_tolerance_s: float = 1e-9
    max_switches_per_step: int = 8
    max_substeps: int = 100_000

    def __post_init__(self) -> None:
        if not 0.0 < self.stiffness_margin < RK4_STABILITY_LIMIT:
            raise ValueError(f"stiffness_margin must lie in (0, {RK4_STABILITY_LIMIT}) (got {self.stiffness_margin})")
        if not self.step_growth_allowance >= 1.0:
            raise ValueError(f"step_growth_allowance must be >= 1 (got {self.step_growth_allowance})")
        if not self.max_step_s > 0.0:
            raise ValueError(f"max_step_s must be > 0 (got {self.max_step_s})")
        if self.stiffness_check_steps < 1:
            raise ValueError(f"stiffness_check_steps must be >= 1 (got {self.stiffness_check_steps})")
        if not self.event_tolerance_s > 0.0:
            raise ValueError(f"event_tolerance_s must be > 0 (got {self.event_tolerance_s})")


@dataclass(frozen=True)
class Switch:
    """A mode switch of the plant at ``time_s`` along ``edge``."""

    time_s: float
    source: Mode
    target: Mode


@dataclass(frozen=True)
class SimulationResult:
    """The truth: states at every grid point and at every switching instant (``on_grid`` tells which).

    ``step_s`` is the grid step (it divides the sensor sample time); ``integration_step_s[j]`` the RK4 step that
    led to row ``j`` (``step_s / m``; row 0 carries the first step).
    """

    t_s: np.ndarray  # (N,)
    x: np.ndarray  # (N, N_X)
    w: np.ndarray  # (N, N_W) inputs
    mode: np.ndarray  # (N,) Mode values
    signals: np.ndarray  # (N, len(SIGNAL_NAMES))
    on_grid: np.ndarray  # (N,) bool: a point of the fixed grid (not an inserted switching instant)
    switches: tuple[Switch, ...]
    step_s: float
    options: SimulationOptions
    scenario: Scenario = field(repr=False)
    integration_step_s: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)  # (N,)
    n_steps: int = 0  # RK4 steps taken (accepted chunks and event steps, not counting rejected work)
    n_rejected_chunks: int = 0  # chunks integrated again with a smaller step
    n_exact_stiffness_checks: int = 0  # eigenvalue computations (the other checks used the cheap bound)

    @property
    def min_integration_step_s(self) -> float:
        return float(np.min(self.integration_step_s)) if self.integration_step_s.size else self.step_s

    def state(self, name: str) -> np.ndarray:
        return self.x[:, IX[name]]

    def signal(self, name: str) -> np.ndarray:
        return self.signals[:, SIGNAL_NAMES.index(name)]

    def mode_timeline(self) -> list[tuple[float, float, Mode]]:
        """(start_s, end_s, mode) of each stay, in order."""
        starts = [(0.0, Mode(int(self.mode[0])))] + [(s.time_s, s.target) for s in self.switches]
        end = float(self.t_s[-1])
        return [(t0, starts[j + 1][0] if j + 1 < len(starts) else end, m) for j, (t0, m) in enumerate(starts)]


def _apply_reset(edge: Edge, x: np.ndarray, alpha: float) -> np.ndarray:
    x = x.copy()
    side = contact_side(edge.target)
    if side != 0:
        x[IX["theta_b"]] = side * alpha
    return x


TRIM_TOLERANCE = 1e-6
"""What :func:`trim` guarantees of its start state (else it refuses): every entry of :func:`trim_residual` is at
most this, in its unit (N m/s for the torque rates; N m for the twist and slip accelerations, times ``J_w`` and
``J_w / r``). The bracketed solve reaches ~1e-10; the tolerance leaves room for a stiff or heavy car's rounding."""

PEAK_SLIP_CAP = 1.0
"""The trim looks for the steady slip on the tyre's stable branch, ``|slip| <= min(slip at the peak force, this)``:
a tyre whose force never peaks (``C <= 1``) is searched up to a slip of 100 % (the wheel at twice the road speed,
or locked)."""


@dataclass(frozen=True)
class Trim:
    """A trimmed start state (:func:`trim`).

    Attributes
    ----------
    x, mode
        The state and its contact mode.
    shaft_torque_N_m
        T_hs there.
    slip
        The tyre's longitudinal slip there.
    vehicle_acceleration_m_s2
        dv/dt there; the speeds drift with it (omega_w at a / r, omega_m at i a / r) and nothing else moves.
    residual
        :func:`trim_residual` of ``x``.
    """

    x: np.ndarray
    mode: Mode
    shaft_torque_N_m: float
    slip: float
    vehicle_acceleration_m_s2: float
    residual: dict[str, float]


def initial_state(plant: Plant, scenario: Scenario) -> tuple[np.ndarray, Mode]:
    """The steady start state of ``scenario`` on ``plant`` (:func:`trim`) as ``(x, mode)``."""
    result = trim(plant, scenario)
    return result.x, result.mode


def trim(plant: Plant, scenario: Scenario) -> Trim:
    """The contact equilibrium at the scenario's initial speed and t = 0 command, or a one-line refusal.

    The start state is a *relative equilibrium* of a contact mode: the car may accelerate (a = dv/dt), but the
    wheel rolls with the car and the motor with the wheel, so that, with ``omega_m = i omega_w``,

    ``dT_m/dt = 0``, ``d(omega_m / i - omega_w)/dt = 0``, ``d(r omega_w - v)/dt = 0``, ``dT_hs/dt = 0``,
    ``dtheta_b/dt = 0``, ``dp_FW/dt = 0``:

    T_m the inverter's limited command, p_FW the master-cylinder pressure, theta_b at the flank of the sign of
    T_hs (T_hs = 0: the positive one). The vector field is the plant's own (its contact mode). The slip acceleration
    is affine in T_hs, so for each slip the shaft torque is solved exactly, and the twist acceleration, which falls
    as the slip (and with it the tyre force and T_hs) rises, is bracketed on the tyre's stable branch and solved by
    Brent's method. There is no root when the tyre cannot carry the start torque (the wheel would spin up or lock):
    then, and if the residual exceeds :data:`TRIM_TOLERANCE`, a :class:`~.errors.ScenarioError` says why.
    """
    with plant.workspace() as ws:
        return _trim(plant, ws, scenario)


def trim_residual(plant: Plant, x: np.ndarray, mode: Mode, w: np.ndarray) -> dict[str, float]:
    """How far ``x`` is from a relative equilibrium of ``mode`` under the inputs ``w`` (every entry >= 0).

    With ``a`` the vehicle's acceleration at ``x``: ``T_m_rate_N_m_per_s`` and ``T_hs_rate_N_m_per_s`` (the shaft
    law's rate, k dtheta_d/dt + c d(omega_m/i - omega_w)/dt), ``twist_acceleration_N_m`` (J_w times
    d(omega_m/i - omega_w)/dt), ``slip_acceleration_N_m`` (J_w / r times d(r omega_w - v)/dt), ``theta_b_rate_rad_s``,
    ``p_FW_rate_Pa_s``; and ``theta_b_off_flank_rad``, the distance of theta_b from the mode's flank.
    """
    K = plant.constants
    xdot = np.asarray(plant.modes[mode].rhs(x, w), dtype=float).ravel()
    twist_acc = xdot[IX["omega_m"]] / K.i - xdot[IX["omega_w"]]
    side = contact_side(mode)
    return {
        "T_m_rate_N_m_per_s": abs(float(xdot[IX["T_m"]])),
        "T_hs_rate_N_m_per_s": abs(float(K.k * xdot[IX["theta_d"]] + K.c * twist_acc)),
        "twist_acceleration_N_m": abs(float(K.J_w * twist_acc)),
        "slip_acceleration_N_m": abs(float(K.J_w / K.r * (K.r * xdot[IX["omega_w"]] - xdot[IX["v"]]))),
        "theta_b_rate_rad_s": abs(float(xdot[IX["theta_b"]])),
        "p_FW_rate_Pa_s": abs(float(xdot[IX["p_FW"]])),
        "theta_b_off_flank_rad": abs(float(x[IX["theta_b"]] - side * K.alpha)),
    }


def peak_slip(B: float, C: float, E: float) -> float:
    """The slip of the magic formula's peak force, ``B k - E (B k - atan(B k)) = tan(pi / (2 C))``, capped at
    :data:`PEAK_SLIP_CAP` (also for a tyre without a peak, ``C <= 1``). The left side rises with k for E <= 1."""
    if C <= 1.0:
        return PEAK_SLIP_CAP
    target = math.tan(math.pi / (2.0 * C))

    def arg(kappa: float) -> float:
        return B * kappa - E * (B * kappa - math.atan(B * kappa)) - target

    if arg(PEAK_SLIP_CAP) <= 0.0:
        return PEAK_SLIP_CAP
    return float(brentq(arg, 0.0, PEAK_SLIP_CAP, xtol=1e-15, rtol=4 * np.finfo(float).eps))


def _trim(plant: Plant, ws: Workspace, scenario: Scenario) -> Trim:
    K = plant.constants
    T_ref0, p_MC0 = (float(np.asarray(a).reshape(-1)[0]) for a in scenario.inputs(np.array([0.0])))
    v0 = float(scenario.initial_speed_m_s)
    w0 = np.array([T_ref0, p_MC0])
    pos = Mode.POSITIVE_CONTACT
    rhs, sig = ws.rhs[pos], ws.signals_batch[pos]
    rhs.args[1][:] = w0
    sig.args[1][0] = w0
    limited = SIGNAL_NAMES.index("T_m_ref_limited")
    slip_speed_scale = math.sqrt(v0 * v0 + K.v_floor * K.v_floor)
    T_probe = max(1.0, abs(T_ref0) * K.i * K.eta / K.n)  # the shaft torque of the command: a scale

    def xdot(x: np.ndarray) -> np.ndarray:
        rhs.args[0][:] = x
        return rhs()[0].ravel()

    def at(kappa: float) -> tuple[np.ndarray, float, float]:
        """(state, T_hs, twist acceleration) at slip ``kappa`` with the slip acceleration zero."""
        omega_w = (v0 + kappa * slip_speed_scale) / K.r
        x = np.array([0.0, K.i * omega_w, omega_w, K.alpha, K.alpha, v0, p_MC0])
        sig.args[0][0] = x
        x[IX["T_m"]] = sig()[0][0, limited]  # T_m at the limited command: dT_m/dt = 0 exactly
        d0 = xdot(x)
        s0 = K.r * d0[IX["omega_w"]] - d0[IX["v"]]
        x[IX["theta_d"]] = K.alpha + T_probe / K.k
        d1 = xdot(x)
        s1 = K.r * d1[IX["omega_w"]] - d1[IX["v"]]
        T_hs = -s0 * T_probe / (s1 - s0)  # the slip acceleration is affine in T_hs
        x[IX["theta_d"]] = K.alpha + T_hs / K.k
        d = xdot(x)
        return x, T_hs, float(d[IX["omega_m"]] / K.i - d[IX["omega_w"]])

    kappa_max = peak_slip(K.B, K.C, K.E)
    r_lo, r_hi = at(-kappa_max)[2], at(kappa_max)[2]
    if not (math.isfinite(r_lo) and math.isfinite(r_hi)):
        raise ScenarioError(f"scenario '{scenario.name}': the start state cannot be trimmed on this car (the "
                            f"vector field is not finite at v = {v0:g} m/s)")
    if r_lo * r_hi > 0.0:
        force = K.F_z * K.D
        raise ScenarioError(
            f"scenario '{scenario.name}': no steady start on this car: at {v0:g} m/s the t = 0 command "
            f"T_m_ref = {T_ref0:g} N m (with p_MC = {p_MC0:g} Pa) needs more than the tyre's peak force "
            f"(F_z D = {force:.4g} N per driven wheel, slip within +-{kappa_max:.3g}): the wheel would "
            f"{'spin up' if r_lo > 0.0 else 'lock'} from the start; lower the start torque or brake pressure"
        )
    if r_lo == 0.0 or r_hi == 0.0:
        kappa = -kappa_max if r_lo == 0.0 else kappa_max
    else:
        kappa = float(brentq(lambda z: at(z)[2], -kappa_max, kappa_max, xtol=1e-16, rtol=4 * np.finfo(float).eps,
                             maxiter=400))
    x, T_hs, _ = at(kappa)
    mode = pos if T_hs >= 0.0 else Mode.NEGATIVE_CONTACT
    side = contact_side(mode)
    x[IX["theta_b"]] = side * K.alpha
    x[IX["theta_d"]] = side * K.alpha + T_hs / K.k
    residual = trim_residual(plant, x, mode, w0)
    worst = max(residual[key] for key in ("T_m_rate_N_m_per_s", "T_hs_rate_N_m_per_s", "twist_acceleration_N_m",
                                          "slip_acceleration_N_m"))
    if not worst <= TRIM_TOLERANCE or residual["theta_b_rate_rad_s"] != 0.0:
        raise ScenarioError(f"scenario '{scenario.name}': the start state of this car could not be trimmed to "
                            f"{TRIM_TOLERANCE:g} (residual {worst:.3g}); the car is outside what the simulator "
                            "can start")
    accel = float(np.asarray(plant.modes[mode].rhs(x, w0), dtype=float).ravel()[IX["v"]])
    return Trim(x=x, mode=mode, shaft_torque_N_m=float(T_hs), slip=kappa, vehicle_acceleration_m_s2=accel,
                residual=residual)


def grid_step(sample_time_s: float, options: SimulationOptions) -> float:
    """The grid step: the largest ``Ts / n`` (n integer) that is <= ``max_step_s``."""
    return sample_time_s / math.ceil(sample_time_s / options.max_step_s - 1e-9)


def substeps_for(rho: float, grid_step_s: float, options: SimulationOptions) -> int:
    """The smallest ``m`` with ``(grid_step_s / m) * rho <= stiffness_margin / step_growth_allowance``."""
    if not math.isfinite(rho):
        return options.max_substeps + 1
    target = options.stiffness_margin / options.step_growth_allowance
    return max(1, math.ceil(grid_step_s * rho / target - 1e-12))


class _Stiffness:
    """The spectral radius of the current mode's Jacobian: exact (eigenvalues), or a cheap rigorous upper bound.

    The bound is ``||V^-1 J V||_inf``, evaluated in compiled code together with ``J``, with ``V`` the eigenvectors
    of the last exact computation in the same mode: ``rho(J) = rho(V^-1 J V) <= ||V^-1 J V||`` for any invertible
    ``V``, and it stays close to ``rho`` while ``J`` is near the matrix ``V`` diagonalised.
    """

    MAX_BASIS_CONDITION = 1e8

    def __init__(self, ws: Workspace):
        self.fns = ws.stiffness
        self.has_basis = dict.fromkeys(self.fns, False)
        self.n_exact = 0

    def borrow(self, mode: Mode, source: Mode) -> None:
        """Give ``mode`` the basis of ``source`` (the bound stays rigorous with any basis; it is tight if the two
        Jacobians are alike, e.g. the two contact modes, whose Jacobians are equal)."""
        if self.has_basis[source] and not self.has_basis[mode]:
            for dst, src in zip(self.fns[mode].args[2:6], self.fns[source].args[2:6], strict=True):
                dst[:] = src
            self.has_basis[mode] = True

    def evaluate(self, mode: Mode, x: np.ndarray, w: np.ndarray) -> tuple[float, np.ndarray]:
        """(the bound, inf without a basis or for a non-finite state; the Jacobian's transpose, a view)."""
        fn = self.fns[mode]
        fn.args[0][:] = x
        fn.args[1][:] = w
        bound, J_T = fn()
        value = float(bound[0, 0])
        if not (self.has_basis[mode] and math.isfinite(value) and math.isfinite(float(x.sum()))):
            value = math.inf
        return value, J_T

    def exact(self, mode: Mode, J_T: np.ndarray) -> float:
        """rho of the Jacobian (given as its transpose), and a new basis for the bound."""
        self.n_exact += 1
        self.has_basis[mode] = False
        if not math.isfinite(float(J_T.sum())):
            return math.inf
        wr, wi, _, vr, info = _dgeev(J_T.T, compute_vl=0, compute_vr=1)  # J_T.T is J, Fortran-ordered
        if info != 0:
            return spectral_radius(J_T)
        rho = max(map(math.hypot, wr.tolist(), wi.tolist()))
        V = vr.astype(complex)
        for j in np.flatnonzero(wi > 0.0).tolist():  # LAPACK stores a complex pair as (Re v, Im v) in 2 columns
            V.imag[:, j] = vr[:, j + 1]
            V.real[:, j + 1] = vr[:, j]
            V.imag[:, j + 1] = -vr[:, j + 1]
        lu, piv, info = _zgetrf(V)
        if info != 0:
            return rho
        W, info = _zgetri(lu, piv)
        if info != 0:
            return rho
        # LAPACK normalises the eigenvectors (unit 2-norm), so ||V||_inf <= n: the condition is <= n ||W||_inf
        condition = N_X * float(abs(W).sum(1).max())
        if math.isfinite(condition) and condition < self.MAX_BASIS_CONDITION:
            fn = self.fns[mode]
            for arg, part in zip(fn.args[2:6], (V.real, V.imag, W.real, W.imag), strict=True):
                arg[:] = part.T  # buffers hold the transposes of CasADi's column-major matrices
            self.has_basis[mode] = True
        return rho


def simulate(
    plant: Plant,
    scenario: Scenario,
    *,
    duration_s: float | None = None,
    options: SimulationOptions | None = None,
    progress: Callable[[float], None] | None = None,
    initial: tuple[np.ndarray, Mode] | None = None,
) -> SimulationResult:
    """Simulate ``scenario`` on ``plant``.

    Parameters
    ----------
    duration_s
        Overrides the scenario's duration.
    options
        Integrator settings (:class:`SimulationOptions`).
    progress
        Called with the simulated time after each chunk (for a progress bar).
    initial
        Initial state and mode; default the steady start state of the scenario (:func:`trim`).
    """
    options = options or SimulationOptions()
    T_end = float(duration_s if duration_s is not None else scenario.duration_s)
    with plant.workspace() as ws:
        if initial is None:
            start = _trim(plant, ws, scenario)
            x0, mode0 = start.x, start.mode
        else:
            x0, mode0 = np.array(initial[0], dtype=float).reshape(N_X), Mode(initial[1])
        return _simulate(plant, ws, scenario, x0, mode0, T_end, options, progress)


def _simulate(plant: Plant, ws: Workspace, scenario: Scenario, x: np.ndarray, mode: Mode, T_end: float,
              options: SimulationOptions, progress: Callable[[float], None] | None) -> SimulationResult:
    """The main loop: chunks of RK4 steps in one mode, each ended by the grid's end, a guard or the stiffness.

    A chunk that breaks the stiffness margin is integrated again with a smaller step (:class:`_StepControl`); the
    step at whose end a guard fires is integrated across the switches by :meth:`_EventLocator.cross`, and the
    result's rows are gathered in :class:`_Rows`.
    """
    if not np.all(np.isfinite(x)):
        raise SimulationError(f"non-finite initial state {x.tolist()}")
    h_grid = grid_step(plant.params.sensors.sample_time_s, options)
    n_grid = max(1, round(T_end / h_grid))
    # the inputs at every half grid step (those of the chunks that run at the grid step, m = 1)
    W_half = _inputs_at(scenario, np.arange(2 * n_grid + 1) * (0.5 * h_grid))
    rows = _Rows(n_grid, h_grid, W_half)
    events = _EventLocator(ws, scenario, options.event_tolerance_s)
    control = _StepControl(_Stiffness(ws), h_grid, options)
    chunks = _ChunkRunner(plant, ws, control)

    # position: grid index g and sub-step s of m per grid step, t = (g + s / m) * h_grid
    g, s = 0, 0
    rho = control.exact_at(mode, x, W_half[0])
    m = control.substeps(rho)
    rows.grid_row(0, x, mode, h_grid / m)
    g_now = events.guards(mode, x)
    n_steps_taken = n_rejected = 0
    while g < n_grid:
        if m > options.max_substeps:
            raise control.too_stiff(rho, rows.time_of(g, s, m), mode)
        h = h_grid / m
        n = min(DRIVER_STEPS, (n_grid - g) * m - s)
        if m == 1:
            Wh, r0 = W_half, 2 * g
        else:
            Wh, r0 = np.column_stack(scenario.inputs(g * h_grid + (s + 0.5 * np.arange(2 * n + 1)) * h)), 0
        check_every = control.check_every(mode)
        direct = g + rows.n_inserted if (m == 1 and ws.driver is not None) else None
        chunk = chunks.run(mode, x, g_now, Wh, r0, h, n, check_every, rows, direct)
        n_done = chunk.n_done
        rows.start_signals(g, s, chunk)
        if chunk.status != _FIRED or (check_every == 0 and n_done > 1):
            rho_end = control.rho_at_chunk_end(mode, chunk, Wh, r0, s, m)
            if h * rho_end > options.stiffness_margin:  # reject the chunk: integrate it again with a smaller step
                rho = rho_end
                m, s = control.refined(m, s, rho_end)  # m <= max_substeps here (checked above)
                n_rejected += 1
                continue
        if chunk.status != _FIRED:
            rows.record(chunk, n_done, g, s, m, mode)
            n_steps_taken += n_done
            x, g_now = chunk.X[n_done - 1].copy(), chunk.G[n_done - 1].copy()
            g, s = _advance(g, s, m, n_done)
            rho = rho_end
            m, s = control.adapted(m, s, rho)
            if progress is not None:
                progress(rows.time_of(g, s, m))
            continue
        j = n_done - 1  # the step at whose end a guard fires
        if j > 0:
            rows.record(chunk, j, g, s, m, mode)
            n_steps_taken += j
            x, g_now = chunk.X[j - 1].copy(), chunk.G[j - 1].copy()
            g, s = _advance(g, s, m, j)
        # integrate the step [t0, t1] across one or more switches; the chunk's own step is the first try
        g1, s1 = _advance(g, s, m, 1)
        mode, x, g_now, switched = events.cross(mode, x, g_now, chunk.X[j].copy(), chunk.G[j].copy(),
                                                rows.time_of(g, s, m), rows.time_of(g1, s1, m),
                                                plant.constants.alpha, options.max_switches_per_step)
        for t_star, switch, x_star, w_star in switched:
            rows.switch_row(g, t_star, switch, x_star, h, w_star)
            control.stiffness.borrow(switch.target, switch.source)
        n_steps_taken += 1
        g, s = g1, s1
        if s == 0:
            rows.grid_row(g, x, mode, h)
        # the new mode's stiffness at the new state (the inputs at t1 are the last step's third row)
        rho = control.rho_at(mode, x, ws.step[mode].args[1][2].copy(), m, s == 0)
        m, s = control.adapted(m, s, rho)
    return rows.result(plant, ws, scenario, options, n_steps_taken, n_rejected, control.stiffness.n_exact)


def _inputs_at(scenario: Scenario, times_s: np.ndarray) -> np.ndarray:
    """The scenario's inputs at ``times_s``, one row per time: shape ``(len(times_s), N_W)``."""
    W = np.empty((times_s.size, N_W))
    for c, values in enumerate(scenario.inputs(times_s)):
        W[:, c] = values
    return W


def _advance(g: int, s: int, m: int, n: int) -> tuple[int, int]:
    """The position ``(g, s)`` (grid index, sub-step of ``m``) ``n`` RK4 steps after ``(g, s)``."""
    return g + (s + n) // m, (s + n) % m


class _Rows:
    """The result's rows, preallocated and grown as switching instants are inserted.

    Grid point ``g`` goes to row ``g + (switching instants before it)``. Rows whose signals no chunk delivered
    are ``pending``, and rows at switching instants whose inputs are not known yet ``inputs_unknown``: both are
    computed in batches by :meth:`result`.

    Parameters
    ----------
    n_grid
        Number of grid steps of the run.
    grid_step_s
        The grid step.
    W_half
        The inputs at every half grid step, ``(2 n_grid + 1, N_W)``.
    """

    def __init__(self, n_grid: int, grid_step_s: float, W_half: np.ndarray):
        self.n_grid = n_grid
        self.grid_step_s = grid_step_s
        self.W_half = W_half
        self.t_grid_s = np.arange(n_grid + 1) * grid_step_s
        self.cap = n_grid + 1 + 16
        cap = self.cap
        self.t_s, self.x, self.w = np.empty(cap), np.empty((cap, N_X)), np.empty((cap, N_W))
        self.mode, self.h_s = np.empty(cap, dtype=int), np.empty(cap)
        self.signals = np.empty((cap, len(SIGNAL_NAMES)))
        self.on_grid = np.ones(cap, dtype=bool)
        self.pending: list[int] = []  # rows whose signals the chunks did not deliver (computed at the end)
        self.inputs_unknown: list[int] = []  # rows at switching instants whose inputs are not known yet
        self.n_inserted = 0
        self.switches: list[Switch] = []

    def time_of(self, g: int, s: int, m: int) -> float:
        """The time of sub-step ``s`` of ``m`` after grid point ``g``."""
        return self.t_grid_s[g] if s == 0 else (g + s / m) * self.grid_step_s

    def _grow(self) -> None:
        extra = max(16, self.cap // 8)
        self.t_s, self.x, self.w, self.mode, self.h_s, self.signals = (
            np.concatenate([a, np.empty((extra, *a.shape[1:]), dtype=a.dtype)])
            for a in (self.t_s, self.x, self.w, self.mode, self.h_s, self.signals)
        )
        self.on_grid = np.concatenate([self.on_grid, np.ones(extra, dtype=bool)])
        self.cap += extra

    def grid_row(self, g: int, x: np.ndarray, mode: Mode, h_s: float) -> None:
        """The row of grid point ``g``: state ``x`` in ``mode``, reached with RK4 steps of ``h_s``."""
        r = g + self.n_inserted
        self.t_s[r], self.x[r], self.w[r], self.mode[r], self.h_s[r] = (self.t_grid_s[g], x, self.W_half[2 * g],
                                                                        int(mode), h_s)
        self.pending.append(r)

    def start_signals(self, g: int, s: int, chunk: _Chunk) -> None:
        """The signals of the row of the chunk's start state (at ``(g, s)``) are the chunk's at its start."""
        if s == 0 and self.pending and self.pending[-1] == g + self.n_inserted:
            popped = self.pending.pop()
            if not chunk.in_place:
                self.signals[popped] = chunk.S[0]

    def record(self, chunk: _Chunk, n: int, g: int, s: int, m: int, mode: Mode) -> None:
        """Record the grid points among the first ``n`` step ends of ``chunk``, which started at ``(g, s)`` in
        ``mode`` with ``m`` sub-steps (its X and S already in place, or not)."""
        first = m - 1 - s  # index of the first step that ends on a grid point
        count = (s + n) // m
        if count == 0:
            return
        r = g + 1 + self.n_inserted
        rows = slice(r, r + count)
        if not chunk.in_place:
            self.x[rows] = chunk.X[first:n:m]
        self.t_s[rows] = self.t_grid_s[g + 1 : g + 1 + count]
        self.w[rows] = self.W_half[2 * (g + 1) : 2 * (g + count) + 1 : 2]
        self.mode[rows] = int(mode)
        self.h_s[rows] = self.grid_step_s / m
        # the signals at a step's end state are those the chunk computed at the next step's start
        n_valid = chunk.n_done
        with_next = min(count, (n_valid - 2 - first) // m + 1) if first <= n_valid - 2 else 0
        if with_next and not chunk.in_place:
            self.signals[r : r + with_next] = chunk.S[first + 1 : first + 2 + (with_next - 1) * m : m]
        self.pending.extend(range(r + with_next, r + count))

    def switch_row(self, g: int, t_star_s: float, switch: Switch, x: np.ndarray, h_s: float,
                   w_star: np.ndarray | None) -> None:
        """The row of a switching instant ``t_star_s`` after grid point ``g``: state ``x`` (past the reset) in the
        switch's target mode, inputs ``w_star`` (None: not known yet)."""
        self.switches.append(switch)
        if g + 1 + self.n_inserted + (self.n_grid - g) >= self.cap:
            self._grow()
        r = g + 1 + self.n_inserted
        self.t_s[r], self.x[r], self.mode[r], self.h_s[r], self.on_grid[r] = (t_star_s, x, int(switch.target), h_s,
                                                                              False)
        if w_star is not None:
            self.w[r] = w_star
        else:
            self.inputs_unknown.append(r)
        self.pending.append(r)
        self.n_inserted += 1

    def result(self, plant: Plant, ws: Workspace, scenario: Scenario, options: SimulationOptions, n_steps: int,
               n_rejected: int, n_exact: int) -> SimulationResult:
        """The rows filled so far, with the missing inputs and signals computed, as a :class:`SimulationResult`."""
        n_rows = self.n_grid + 1 + self.n_inserted
        t_all, x_all, w_all = self.t_s[:n_rows], self.x[:n_rows], self.w[:n_rows]
        m_all, h_all, sig, on_grid = self.mode[:n_rows], self.h_s[:n_rows], self.signals[:n_rows], self.on_grid[:n_rows]
        if self.inputs_unknown:
            w_all[self.inputs_unknown] = np.column_stack(scenario.inputs(t_all[self.inputs_unknown]))
        rows_left = np.array(self.pending, dtype=int)
        modes_left = m_all[rows_left]
        for md in plant.modes:
            rows = rows_left[modes_left == int(md)]
            batch = ws.signals_batch[md]
            width = batch.args[0].shape[0]
            for start in range(0, rows.size, width):
                part = rows[start : start + width]
                batch.args[0][: part.size] = x_all[part]
                batch.args[1][: part.size] = w_all[part]
                sig[part] = batch()[0][: part.size]
        return SimulationResult(
            t_s=t_all,
            x=x_all,
            w=w_all,
            mode=m_all,
            signals=sig,
            on_grid=on_grid,
            switches=tuple(self.switches),
            step_s=self.grid_step_s,
            options=options,
            scenario=scenario,
            integration_step_s=h_all,
            n_steps=n_steps,
            n_rejected_chunks=n_rejected,
            n_exact_stiffness_checks=n_exact,
        )


class _StepControl:
    """The RK4 step ``h = grid_step_s / m``: ``m`` from the stiffness, refined when a chunk breaks the margin.

    Parameters
    ----------
    stiffness
        The current mode's spectral radius, exact or bounded.
    grid_step_s
        The grid step.
    options
        The integrator settings (margin, growth allowance, check interval, largest ``m``).
    """

    def __init__(self, stiffness: _Stiffness, grid_step_s: float, options: SimulationOptions):
        self.stiffness = stiffness
        self.grid_step_s = grid_step_s
        self.options = options
        self.target = options.stiffness_margin / options.step_growth_allowance

    def substeps(self, rho: float) -> int:
        """:func:`substeps_for` on this grid."""
        return substeps_for(rho, self.grid_step_s, self.options)

    def check_every(self, mode: Mode) -> int:
        """Steps between two stiffness checks inside a chunk in ``mode`` (0: never, without a basis)."""
        return self.options.stiffness_check_steps if self.stiffness.has_basis[mode] else 0

    def exact_at(self, mode: Mode, x: np.ndarray, w: np.ndarray) -> float:
        """rho at ``(x, w)`` in ``mode``, computed exactly."""
        return self.stiffness.exact(mode, self.stiffness.evaluate(mode, x, w)[1])

    def rho_at(self, mode: Mode, x: np.ndarray, w: np.ndarray, m: int, at_grid_point: bool) -> float:
        """rho, or the cheap bound when it shows that the step can stay as it is (``m`` sub-steps)."""
        bound, J_T = self.stiffness.evaluate(mode, x, w)
        if self.substeps(bound) > m or (at_grid_point and m > 1):
            return self.stiffness.exact(mode, J_T)
        return bound

    def rho_at_chunk_end(self, mode: Mode, chunk: _Chunk, Wh: np.ndarray, r0: int, s: int, m: int) -> float:
        """The stiffness at the last state ``chunk`` reached before any firing step (checked by the chunk, or now;
        a non-finite state propagates to the last one, whose bound is then inf): exact when the bound does not
        settle it. ``Wh[r0 + j]`` is the chunk's input at half step ``j``; it started at sub-step ``s`` of ``m``."""
        k_end = chunk.n_done - 1 if chunk.status != _FIRED else chunk.n_done - 2
        bound, J_T = chunk.bound, chunk.J_T
        if J_T is None:
            bound, J_T = self.stiffness.evaluate(mode, chunk.X[k_end], Wh[r0 + 2 * (k_end + 1)])
        at_grid_point = (s + k_end + 1) % m == 0
        if chunk.status == _STIFF or self.substeps(bound) > m or (at_grid_point and m > 1):
            return self.stiffness.exact(mode, J_T)
        return bound

    def refined(self, m: int, s: int, rho: float) -> tuple[int, int]:
        """``(m, s)`` after a rejected chunk: ``m`` times an integer >= 2, enough for ``rho``."""
        factor = max(2, math.ceil(self.substeps(rho) / m))
        return m * factor, s * factor

    def adapted(self, m: int, s: int, rho: float) -> tuple[int, int]:
        """``(m, s)`` for ``rho``: any ``m`` at a grid point (``s == 0``), else only a refinement."""
        need = self.substeps(rho)
        if s == 0:
            return need, s
        if need > m:
            factor = math.ceil(need / m)
            return m * factor, s * factor
        return m, s

    def too_stiff(self, rho: float, t_s: float, mode: Mode) -> SimulationError:
        """The error for a step that would have to shrink below ``grid_step_s / max_substeps`` at ``t_s``."""
        h_min_s = self.grid_step_s / self.options.max_substeps
        if not math.isfinite(rho):
            return SimulationError(f"non-finite state near t = {t_s:.6f} s in {mode.label}, even with the step "
                                   f"refined to {h_min_s:.3g} s")
        return SimulationError(f"the step would have to shrink below {h_min_s:.3g} s near t = {t_s:.6f} s in "
                               f"{mode.label} (spectral radius {rho:.3g} /s)")


class _Chunk(NamedTuple):
    """What one chunk of RK4 steps computed (see :meth:`_ChunkRunner.run`)."""

    n_done: int  # steps done (and computed)
    status: int  # _DONE, _FIRED or _STIFF
    X: np.ndarray  # states at the steps' ends
    G: np.ndarray  # guards there
    S: np.ndarray  # signals at the steps' starts
    J_T: np.ndarray | None  # the Jacobian's transpose at the last stiffness check (None: not checked)
    bound: float  # the stiffness bound there
    in_place: bool  # X and S were written straight into the result's rows


class _ChunkRunner:
    """Chunks of RK4 steps in one mode, on the native driver or on the SX virtual machine (same decisions).

    Parameters
    ----------
    plant
        The plant (its chunk length on the virtual machine).
    ws
        Its workspace (the native driver's buffers, or the virtual machine's chunk functions).
    control
        The step control (the stiffness target and bound).
    """

    def __init__(self, plant: Plant, ws: Workspace, control: _StepControl):
        self.plant = plant
        self.ws = ws
        self.control = control

    def run(self, mode: Mode, x: np.ndarray, g_now: np.ndarray, Wh: np.ndarray, r0: int, h_s: float, n: int,
            check_every: int, rows: _Rows, row: int | None) -> _Chunk:
        """Up to ``n`` RK4 steps of length ``h_s`` from ``x`` (``Wh[r0 + j]`` is the input at ``t + j h_s / 2``).

        Stops at the first step at whose end a guard fires, or at which the stiffness bound, evaluated every
        ``check_every`` steps and at the last (0: never), exceeds ``target / h_s``. With ``row`` (the row of ``x``
        in ``rows``; native code only), the states and signals are written straight into the result's rows: X
        into ``row + 1 ..``, S (signals at each step's start) into ``row ..``.
        """
        limit = self.control.target / h_s
        if self.ws.driver is not None:  # native: the loop in C
            return self._native(mode, x, g_now, Wh, r0, h_s, n, check_every, limit, rows, row)
        return self._virtual_machine(mode, x, g_now, Wh, r0, h_s, n, check_every, limit)

    def _native(self, mode: Mode, x: np.ndarray, g_now: np.ndarray, Wh: np.ndarray, r0: int, h_s: float, n: int,
                check_every: int, limit: float, rows: _Rows, row: int | None) -> _Chunk:
        d = self.ws.driver[mode]
        c = d.ctx
        d.x0[:] = x
        d.g0[:] = g_now
        d.h[0] = h_s
        d.bound_limit[0] = limit
        c.U = Wh.ctypes.data + r0 * N_W * 8
        c.n_max = n
        c.check_every = check_every
        if row is None:
            c.X, c.S = d.X.ctypes.data, d.S.ctypes.data
            X, S = d.X, d.S
        else:
            c.X, c.S = rows.x[row + 1 :].ctypes.data, rows.signals[row:].ctypes.data
            X, S = rows.x[row + 1 : row + 1 + n], rows.signals[row : row + n]
        n_done = d.run()
        if n_done <= 0:
            raise SimulationError(f"a native plant function failed in {mode.label}")
        status = int(c.status)
        checked = check_every > 0 and status != _FIRED
        return _Chunk(n_done, status, X, d.G, S, d.J_T if checked else None, float(d.bound[0]), row is not None)

    def _virtual_machine(self, mode: Mode, x: np.ndarray, g_now: np.ndarray, Wh: np.ndarray, r0: int, h_s: float,
                         n: int, check_every: int, limit: float) -> _Chunk:
        """mapaccum chunks, scanned step by step as the native driver scans its steps (so both backends take the
        same decisions at the same steps and give the same results)."""
        fn = self.ws.chunk[mode]
        n_vm = self.plant.chunk_steps
        U = fn.args[1]  # (3 n_vm, N_W): rows t_k, t_k + h/2, t_k+1 per step; held beyond k (computed, discarded)
        Xo, Go, So = self.ws.vm_out[mode]
        fn.args[2][:] = h_s
        x_cur, g_cur = x, g_now
        J_T, bound = None, math.inf
        done = 0
        while done < n:
            k = min(n_vm, n - done)
            base = r0 + 2 * done
            U[0 : 3 * k : 3] = Wh[base : base + 2 * k : 2]
            U[1 : 3 * k : 3] = Wh[base + 1 : base + 2 * k : 2]
            U[2 : 3 * k : 3] = Wh[base + 2 : base + 2 * k + 1 : 2]
            U[3 * k :] = Wh[base + 2 * k]
            fn.args[0][:] = x_cur
            X, G, S = fn()
            Xo[done : done + k], Go[done : done + k], So[done : done + k] = X[:k], G[:k], S[:k]
            f = k  # the first step of this chunk at whose end a guard fires (k: none)
            if G[:k].max() > 0.0:
                G_prev = np.vstack([g_cur[None, :], G[: k - 1]])
                hit = np.flatnonzero(((G_prev <= 0.0) & (G[:k] > 0.0)).any(axis=1))
                if hit.size:
                    f = int(hit[0])
            if check_every > 0:  # the checks at the steps before the firing one, in order
                checks = list(range((done // check_every + 1) * check_every - 1, done + f, check_every))
                if n - 1 < done + f and (not checks or checks[-1] != n - 1):
                    checks.append(n - 1)
                for idx in checks:
                    bound, J_T = self.control.stiffness.evaluate(mode, Xo[idx], Wh[r0 + 2 * (idx + 1)])
                    if not bound <= limit:
                        return _Chunk(idx + 1, _STIFF, Xo, Go, So, J_T, bound, False)
            if f < k:
                return _Chunk(done + f + 1, _FIRED, Xo, Go, So, None, math.inf, False)
            done += k
            x_cur, g_cur = X[k - 1].copy(), G[k - 1].copy()
        return _Chunk(n, _DONE, Xo, Go, So, J_T, bound, False)


class _EventLocator:
    """Guards, single RK4 steps and the location of a switching instant within a step.

    Parameters
    ----------
    ws
        The plant's workspace (its step and guard functions).
    scenario
        The inputs.
    tolerance_s
        Width of the bracket of a located switching instant.
    """

    def __init__(self, ws: Workspace, scenario: Scenario, tolerance_s: float):
        self.ws = ws
        self.scenario = scenario
        self.tol = tolerance_s
        self.times3 = np.empty(3)

    def guards(self, mode: Mode, x: np.ndarray) -> np.ndarray:
        """The guards of ``mode``'s outgoing edges at ``x`` (a copy)."""
        fn = self.ws.guards[mode]
        fn.args[0][:] = x
        return fn()[0].ravel().copy()

    def step_with(self, mode: Mode, x: np.ndarray, w0: np.ndarray, w_mid: np.ndarray, w1: np.ndarray, dt_s: float
                  ) -> tuple[np.ndarray, np.ndarray]:
        """One RK4 step of length ``dt_s`` from ``x`` with the inputs ``w0``, ``w_mid``, ``w1`` at its start,
        middle and end: (x_next, guards(x_next)), copies."""
        fn = self.ws.step[mode]
        a = fn.args
        a[0][:] = x
        W = a[1]
        W[0], W[1], W[2] = w0, w_mid, w1
        a[2][:] = dt_s
        x1, g1, _ = fn()
        return x1.ravel().copy(), g1.ravel().copy()

    def step_once(self, mode: Mode, x: np.ndarray, t0_s: float, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
        """One RK4 step of length ``dt_s`` from ``(t0_s, x)``: (x_next, guards(x_next)), copies."""
        fn = self.ws.step[mode]
        fn.args[0][:] = x
        W = fn.args[1]  # (3, N_W): rows are the inputs at t0, t0 + dt/2, t0 + dt
        times3 = self.times3
        times3[0], times3[1], times3[2] = t0_s, t0_s + 0.5 * dt_s, t0_s + dt_s
        for c, values in enumerate(self.scenario.inputs(times3)):
            W[:, c] = values
        fn.args[2][:] = dt_s
        x1, g1, _ = fn()
        return x1.ravel().copy(), g1.ravel().copy()

    def cross(self, mode: Mode, x: np.ndarray, g_start: np.ndarray, x_end: np.ndarray, g_end: np.ndarray,
              t0_s: float, t1_s: float, alpha: float, max_switches: int
              ) -> tuple[Mode, np.ndarray, np.ndarray, list[tuple[float, Switch, np.ndarray, np.ndarray | None]]]:
        """Integrate the RK4 step from ``(t0_s, x)`` to ``t1_s`` across the switches within it.

        Parameters
        ----------
        mode, x, g_start
            Mode, state and guards at the step's start.
        x_end, g_end
            State and guards at its end, integrated in ``mode`` (the first try).
        t0_s, t1_s
            The step's ends.
        alpha
            Half the backlash gap (the reset of ``theta_b`` on entering contact).
        max_switches
            More switches within the step are an error (Zeno behaviour).

        Returns
        -------
        mode, x, g
            Mode, state and guards at ``t1_s``.
        switched
            Per switch, in order: (instant, the switch, the state past its reset, the inputs there or None).
        """
        switched: list[tuple[float, Switch, np.ndarray, np.ndarray | None]] = []
        t0 = t0_s
        for _ in range(max_switches):
            crossing = [e for e in range(g_start.size) if g_start[e] <= 0.0 and g_end[e] > 0.0]
            if not crossing:
                return mode, x_end, g_end, switched
            s_star, e, x_star, w_star, W_rest = self.locate(mode, x, t0, t1_s, g_start, x_end, g_end, crossing)
            edge = outgoing_edges(mode)[e]
            t_star = t0 + s_star
            x = _apply_reset(edge, x_star, alpha)
            switched.append((t_star, Switch(time_s=float(t_star), source=mode, target=edge.target), x, w_star))
            mode = edge.target
            # a reset lands exactly on the guard surface of the way back
            g_start = np.minimum(self.guards(mode, x), 0.0)
            t0 = t_star
            if W_rest is not None:  # the rest of the step, in the new mode
                x_end, g_end = self.step_with(mode, x, W_rest[0], W_rest[1], W_rest[2], t1_s - t0)
            else:
                x_end, g_end = self.step_once(mode, x, t0, t1_s - t0)
        raise SimulationError(
            f"more than {max_switches} mode switches within one step at t = {t0:.6f} s (Zeno behaviour)"
        )

    def locate(self, mode: Mode, x: np.ndarray, t0_s: float, t1_s: float, g_start: np.ndarray, x_end: np.ndarray,
               g_end: np.ndarray, crossing: list[int]
               ) -> tuple[float, int, np.ndarray, np.ndarray | None, np.ndarray | None]:
        """The first switching instant in the RK4 step from ``(t0_s, x)`` to ``t1_s`` (whose end state and guards
        are ``x_end``, ``g_end``): (sub-step s*, edge index, x after s*, the input at t0 + s*, the inputs (3, N_W)
        of the rest of the step [t0 + s*, t1]; these two None when not known).

        One guard crossing (the usual case): :meth:`_bracket_single` first; then, and for several crossings,
        Brent's method on the sub-step length in the bracket found so far (to ``tol``).
        """
        tol = self.tol
        dt = t1_s - t0_s
        tried = {dt: (x_end, g_end)}

        def evaluate(sub: float) -> tuple[np.ndarray, np.ndarray]:
            if sub not in tried:
                tried[sub] = self.step_once(mode, x, t0_s, sub)
            return tried[sub]

        if len(crossing) == 1 and dt > 4.0 * tol:
            e_single = crossing[0]
            found, (lo, hi, g_lo, g_hi) = self._bracket_single(mode, x, t0_s, t1_s, e_single, float(g_start[e_single]),
                                                               float(g_end[e_single]), evaluate, tried)
            if found is not None:
                return found

            def g_single(sub, e=e_single, a=lo, b=hi, g_a=g_lo, g_b=g_hi):
                return g_a if sub == a else g_b if sub == b else float(evaluate(sub)[1][e])

            s_star = brentq(g_single, lo, hi, xtol=tol, rtol=4 * np.finfo(float).eps)
            return s_star, e_single, (evaluate(s_star)[0] if s_star > 0.0 else x.copy()), None, None

        best: tuple[float, int] | None = None
        for e in crossing:
            def g_of(sub, e=e, g_e=float(g_start[e])):
                return g_e if sub == 0.0 else float(evaluate(sub)[1][e])

            s_star = brentq(g_of, 0.0, dt, xtol=tol, rtol=4 * np.finfo(float).eps)
            if best is None or s_star < best[0]:
                best = (s_star, e)
        assert best is not None
        s_star, e = best
        return s_star, e, (evaluate(s_star)[0] if s_star > 0.0 else x.copy()), None, None

    def _bracket_single(self, mode: Mode, x: np.ndarray, t0_s: float, t1_s: float, e: int, g0: float, gd: float,
                        evaluate: Callable[[float], tuple[np.ndarray, np.ndarray]],
                        tried: dict[float, tuple[np.ndarray, np.ndarray]]
                        ) -> tuple[tuple[float, int, np.ndarray, np.ndarray, np.ndarray] | None,
                                   tuple[float, float, float, float]]:
        """Bracket the root of guard ``e`` (``g0`` at the step's start, ``gd`` at its end) to within ``tol``.

        A secant step, inverse quadratic interpolation through the three guard values, then the two sub-steps
        ``tol / 2`` either side of that estimate, evaluated with one call of the input program (which also yields
        the inputs of the rest of the step). If they bracket the root, ``s*`` is the one past the guard (where it
        has fired); if not, the secant through those two close points gives the next estimate (three tries).

        Returns
        -------
        found
            The result of :meth:`locate` when bracketed, else None.
        bracket
            (lo, hi, g(lo), g(hi)): the bracket of the root found so far (for Brent's method).
        """
        tol = self.tol
        dt = t1_s - t0_s
        lo, hi = 0.0, dt
        g_lo, g_hi = g0, gd
        s1 = min(max(dt * g0 / (g0 - gd), tol), dt - tol)  # secant
        g1 = float(evaluate(s1)[1][e])
        u0 = self.ws.step[mode].args[1][0].copy()  # the input at t0 (that step's first row)
        if g1 <= 0.0:
            lo, g_lo = s1, g1
        else:
            hi, g_hi = s1, g1
        estimate = math.nan
        if g0 != g1 and g1 != gd and g0 != gd:  # inverse quadratic interpolation of s(g) at g = 0
            estimate = s1 * g0 * gd / ((g1 - g0) * (g1 - gd)) + dt * g0 * g1 / ((gd - g0) * (gd - g1))
        for _ in range(3):
            if not lo < estimate < hi:
                estimate = lo + (hi - lo) * g_lo / (g_lo - g_hi)
            sa, sb = max(lo, estimate - 0.5 * tol), min(hi, estimate + 0.5 * tol)
            if not 0.0 < sa < sb < dt:
                break
            times = np.array([t0_s + 0.5 * sa, t0_s + sa, t0_s + 0.5 * sb, t0_s + sb, t0_s + sb + 0.5 * (dt - sb),
                              t1_s])
            U = _inputs_at(self.scenario, times)
            xa, ga = self.step_with(mode, x, u0, U[0], U[1], sa)
            xb, gb = self.step_with(mode, x, u0, U[2], U[3], sb)
            tried[sa], tried[sb] = (xa, ga), (xb, gb)
            va, vb = float(ga[e]), float(gb[e])
            if va <= 0.0 < vb:  # bracketed to within tol: the state past the guard
                return (sb, e, xb, U[3].copy(), U[3:6].copy()), (lo, hi, g_lo, g_hi)
            for sub, v in ((sa, va), (sb, vb)):
                if v <= 0.0 and sub > lo:
                    lo, g_lo = sub, v
                elif v > 0.0 and sub < hi:
                    hi, g_hi = sub, v
            # both on one side, close to the root: the secant through them is very accurate
            estimate = sb - vb * (sb - sa) / (vb - va) if vb != va else math.nan
        return None, (lo, hi, g_lo, g_hi)
