"""The plant simulator: fixed-step RK4 on a grid aligned with the sensor sample time, with exact mode switching.

Inside a mode the plant is smooth, so the simulator integrates it in chunks of RK4 steps, each one call of
compiled code: the native driver loop (``hybridcert_run_steps``, see :mod:`models.plant`), which stops at the first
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
(``on_grid``) plus one at every switching instant, so ``models.sensors.sample_indices`` keeps working unchanged.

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

import numpy as np
from scipy.linalg.lapack import dgeev as _dgeev
from scipy.linalg.lapack import zgetrf as _zgetrf
from scipy.linalg.lapack import zgetri as _zgetri
from scipy.optimize import brentq, fsolve

from hybridcert.models.automaton import Edge, Mode, contact_side, outgoing_edges
from hybridcert.models.errors import SimulationError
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


def initial_state(plant: Plant, scenario: Scenario) -> tuple[np.ndarray, Mode]:
    """Quasi-steady initial state at the scenario's speed and t = 0 command.

    T_m equals the command, p_FW the master-cylinder pressure; the twist and the wheel speed are trimmed so that
    the twist rate and the slip are stationary, d/dt(omega_m / i - omega_w) = 0 and d/dt(r omega_w - v) = 0.
    The contact side is the one whose trimmed shaft torque has its sign; if neither, the gear sits mid-gap.
    """
    with plant.workspace() as ws:
        return _initial_state(plant, ws, scenario)


def _initial_state(plant: Plant, ws: Workspace, scenario: Scenario) -> tuple[np.ndarray, Mode]:
    K = plant.constants
    T_ref0, p_MC0 = (float(np.asarray(a).reshape(-1)[0]) for a in scenario.inputs(np.array([0.0])))
    v0 = scenario.initial_speed_m_s
    w0 = np.array([T_ref0, p_MC0])

    def state(theta_d: float, omega_w: float, theta_b: float) -> np.ndarray:
        return np.array([T_ref0, K.i * omega_w, omega_w, theta_d, theta_b, v0, p_MC0])

    for mode in (Mode.POSITIVE_CONTACT, Mode.NEGATIVE_CONTACT):
        side = contact_side(mode)
        rhs = ws.rhs[mode]
        rhs.args[1][:] = w0

        def residual(z, side=side, rhs=rhs):
            rhs.args[0][:] = state(z[0], z[1], side * K.alpha)
            xdot = rhs()[0].ravel()
            return [xdot[IX["omega_m"]] / K.i - xdot[IX["omega_w"]], K.r * xdot[IX["omega_w"]] - xdot[IX["v"]]]

        guess = [side * K.alpha + side * 50.0 / K.k, v0 / K.r]
        z, _, ok, _ = fsolve(residual, guess, full_output=True, xtol=1e-13)
        x0 = state(z[0], z[1], side * K.alpha)
        if ok == 1 and side * plant.contact_shaft_torque(side, x0) >= 0:
            return x0, mode
    return state(0.0, v0 / K.r, 0.0), Mode.TRAVERSE


def grid_step(sample_time_s: float, options: SimulationOptions) -> float:
    """The grid step: the largest ``Ts / n`` (n integer) that is <= ``max_step_s``."""
    return sample_time_s / math.ceil(sample_time_s / options.max_step_s - 1e-9)


def substeps_for(rho: float, grid_step_s: float, options: SimulationOptions) -> int:
    """The smallest ``m`` with ``(grid_step_s / m) * rho <= stiffness_margin / step_growth_allowance``."""
    if not math.isfinite(rho):
        return options.max_substeps + 1
    target = options.stiffness_margin / options.step_growth_allowance
    return max(1, math.ceil(grid_step_s * rho / target - 1e-12))


def choose_step(plant: Plant, x0: np.ndarray, w0: np.ndarray, sample_time_s: float,
                options: SimulationOptions, mode: Mode | None = None) -> float:
    """The RK4 step at ``(x0, w0)``: the grid step over :func:`substeps_for` of the spectral radius there (over
    all modes, or in ``mode``)."""
    h_grid = grid_step(sample_time_s, options)
    return h_grid / substeps_for(plant.spectral_radius(x0, w0, mode), h_grid, options)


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
        Initial state and mode; default the quasi-steady :func:`initial_state` of the scenario.
    """
    options = options or SimulationOptions()
    T_end = float(duration_s if duration_s is not None else scenario.duration_s)
    with plant.workspace() as ws:
        if initial is None:
            x0, mode0 = _initial_state(plant, ws, scenario)
        else:
            x0, mode0 = np.array(initial[0], dtype=float).reshape(N_X), Mode(initial[1])
        return _simulate(plant, ws, scenario, x0, mode0, T_end, options, progress)


def _simulate(plant: Plant, ws: Workspace, scenario: Scenario, x: np.ndarray, mode: Mode, T_end: float,
              options: SimulationOptions, progress: Callable[[float], None] | None) -> SimulationResult:
    if not np.all(np.isfinite(x)):
        raise SimulationError(f"non-finite initial state {x.tolist()}")
    K = plant.constants
    Ts = plant.params.sensors.sample_time_s
    N = DRIVER_STEPS  # most steps of one chunk (both backends: they take the same decisions)
    n_sig = len(SIGNAL_NAMES)
    h_grid = grid_step(Ts, options)
    n_grid = max(1, round(T_end / h_grid))
    margin = options.stiffness_margin
    stiffness = _Stiffness(ws)

    # the inputs at every half grid step (those of the chunks that run at the grid step, m = 1) and the grid
    W_half = np.empty((2 * n_grid + 1, N_W))
    for c, values in enumerate(scenario.inputs(np.arange(2 * n_grid + 1) * (0.5 * h_grid))):
        W_half[:, c] = values
    t_grid = np.arange(n_grid + 1) * h_grid

    # the result's rows, preallocated: grid point g goes to row g + (switching instants before it)
    cap = n_grid + 1 + 16
    out_t, out_x, out_w = np.empty(cap), np.empty((cap, N_X)), np.empty((cap, N_W))
    out_m, out_h, out_s = np.empty(cap, dtype=int), np.empty(cap), np.empty((cap, n_sig))
    out_grid = np.ones(cap, dtype=bool)
    pending: list[int] = []  # rows whose signals the chunks did not deliver (computed at the end)
    inputs_unknown: list[int] = []  # rows at switching instants whose inputs are not known yet
    n_inserted = 0
    switches: list[Switch] = []

    def grow() -> None:
        nonlocal cap, out_t, out_x, out_w, out_m, out_h, out_s, out_grid
        extra = max(16, cap // 8)
        out_t, out_x, out_w, out_m, out_h, out_s = (
            np.concatenate([a, np.empty((extra, *a.shape[1:]), dtype=a.dtype)])
            for a in (out_t, out_x, out_w, out_m, out_h, out_s)
        )
        out_grid = np.concatenate([out_grid, np.ones(extra, dtype=bool)])
        cap += extra

    def put_grid_row(g: int, x: np.ndarray, mode: Mode, h: float) -> None:
        r = g + n_inserted
        out_t[r], out_x[r], out_w[r], out_m[r], out_h[r] = t_grid[g], x, W_half[2 * g], int(mode), h
        pending.append(r)

    def guards(mode: Mode, x: np.ndarray) -> np.ndarray:
        fn = ws.guards[mode]
        fn.args[0][:] = x
        return fn()[0].ravel().copy()

    times3 = np.empty(3)

    def step_with(mode: Mode, x: np.ndarray, w0: np.ndarray, w_mid: np.ndarray, w1: np.ndarray, dt: float
                  ) -> tuple[np.ndarray, np.ndarray]:
        """One RK4 step of length ``dt`` from ``x`` with the inputs ``w0``, ``w_mid``, ``w1`` at its start, middle
        and end: (x_next, guards(x_next)), copies."""
        fn = ws.step[mode]
        a = fn.args
        a[0][:] = x
        W = a[1]
        W[0], W[1], W[2] = w0, w_mid, w1
        a[2][:] = dt
        x1, g1, _ = fn()
        return x1.ravel().copy(), g1.ravel().copy()

    def step_once(mode: Mode, x: np.ndarray, t0: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """One RK4 step of length ``dt`` from ``(t0, x)``: (x_next, guards(x_next)), copies."""
        fn = ws.step[mode]
        fn.args[0][:] = x
        W = fn.args[1]  # (3, N_W): rows are the inputs at t0, t0 + dt/2, t0 + dt
        times3[0], times3[1], times3[2] = t0, t0 + 0.5 * dt, t0 + dt
        for c, values in enumerate(scenario.inputs(times3)):
            W[:, c] = values
        fn.args[2][:] = dt
        x1, g1, _ = fn()
        return x1.ravel().copy(), g1.ravel().copy()

    tol = options.event_tolerance_s

    def locate(mode: Mode, x: np.ndarray, t0: float, t1: float, g_start: np.ndarray, x_end: np.ndarray,
               g_end: np.ndarray, crossing: list[int]
               ) -> tuple[float, int, np.ndarray, np.ndarray | None, np.ndarray | None]:
        """The first switching instant in the RK4 step from ``(t0, x)`` to ``t1`` (whose end state and guards
        are ``x_end``, ``g_end``): (sub-step s*, edge index, x after s*, the input at t0 + s*, the inputs (3, N_W)
        of the rest of the step [t0 + s*, t1]; these two None when not known).

        One guard crossing (the usual case): a secant step, inverse quadratic interpolation through the three
        guard values, then the two sub-steps ``tol / 2`` either side of that estimate, evaluated with one call of
        the input program (which also yields the inputs of the rest of the step). If they bracket the root, ``s*``
        is the one past the guard (where it has fired); if not, the secant through those two close points gives
        the next estimate (three tries). Then, and for several crossings, Brent's method on the sub-step length
        in the bracket found so far (to ``tol``).
        """
        dt = t1 - t0
        tried = {dt: (x_end, g_end)}

        def evaluate(sub: float) -> tuple[np.ndarray, np.ndarray]:
            if sub not in tried:
                tried[sub] = step_once(mode, x, t0, sub)
            return tried[sub]

        lo, hi = 0.0, dt  # a bracket of the first root (single crossing)
        if len(crossing) == 1 and dt > 4.0 * tol:
            e = crossing[0]
            g_lo, g_hi = float(g_start[e]), float(g_end[e])
            g0, gd = g_lo, g_hi
            s1 = min(max(dt * g0 / (g0 - gd), tol), dt - tol)  # secant
            g1 = float(evaluate(s1)[1][e])
            u0 = ws.step[mode].args[1][0].copy()  # the input at t0 (that step's first row)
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
                times = np.array([t0 + 0.5 * sa, t0 + sa, t0 + 0.5 * sb, t0 + sb, t0 + sb + 0.5 * (dt - sb), t1])
                U = np.empty((6, N_W))
                for c, values in enumerate(scenario.inputs(times)):
                    U[:, c] = values
                xa, ga = step_with(mode, x, u0, U[0], U[1], sa)
                xb, gb = step_with(mode, x, u0, U[2], U[3], sb)
                tried[sa], tried[sb] = (xa, ga), (xb, gb)
                va, vb = float(ga[e]), float(gb[e])
                if va <= 0.0 < vb:  # bracketed to within tol: the state past the guard
                    return sb, e, xb, U[3].copy(), U[3:6].copy()
                for sub, v in ((sa, va), (sb, vb)):
                    if v <= 0.0 and sub > lo:
                        lo, g_lo = sub, v
                    elif v > 0.0 and sub < hi:
                        hi, g_hi = sub, v
                # both on one side, close to the root: the secant through them is very accurate
                estimate = sb - vb * (sb - sa) / (vb - va) if vb != va else math.nan
            e_single = e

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

    target = options.stiffness_margin / options.step_growth_allowance

    def run_chunk(mode: Mode, x: np.ndarray, g_now: np.ndarray, Wh: np.ndarray, r0: int, h: float, n: int,
                  check_every: int, row: int | None) -> tuple[int, int, np.ndarray, np.ndarray, np.ndarray, int,
                                                              np.ndarray | None, float, bool]:
        """Up to ``n`` RK4 steps of length ``h`` from ``x`` (``Wh[r0 + j]`` is the input at ``t + j h / 2``).

        Stops at the first step at whose end a guard fires, or at which the stiffness bound, evaluated every
        ``check_every`` steps and at the last (0: never), exceeds ``target / h``. Returns (steps done, status,
        X, G, S, steps computed, the Jacobian's transpose at the last check or None, the bound there, whether X
        and S were written in place). With ``row`` (the result's row of ``x``; native code only), the states and
        signals are written straight into the result's rows: X into ``row + 1 ..``, S (signals at each step's
        start) into ``row ..``.
        """
        limit = target / h
        if ws.driver is not None:  # native: the loop in C
            d = ws.driver[mode]
            c = d.ctx
            d.x0[:] = x
            d.g0[:] = g_now
            d.h[0] = h
            d.bound_limit[0] = limit
            c.U = Wh.ctypes.data + r0 * N_W * 8
            c.n_max = n
            c.check_every = check_every
            if row is None:
                c.X, c.S = d.X.ctypes.data, d.S.ctypes.data
                X, S = d.X, d.S
            else:
                c.X, c.S = out_x[row + 1 :].ctypes.data, out_s[row:].ctypes.data
                X, S = out_x[row + 1 : row + 1 + n], out_s[row : row + n]
            n_done = d.run()
            if n_done <= 0:
                raise SimulationError(f"a native plant function failed in {mode.label}")
            status = int(c.status)
            checked = check_every > 0 and status != _FIRED
            return (n_done, status, X, d.G, S, n_done, d.J_T if checked else None, float(d.bound[0]),
                    row is not None)
        # the virtual machine: mapaccum chunks, scanned step by step as the native driver scans its steps (so
        # both backends take the same decisions at the same steps and give the same results)
        fn = ws.chunk[mode]
        n_vm = plant.chunk_steps
        U = fn.args[1]  # (3 n_vm, N_W): rows t_k, t_k + h/2, t_k+1 per step; held beyond k (computed, discarded)
        Xo, Go, So = ws.vm_out[mode]
        fn.args[2][:] = h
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
                rows = list(range((done // check_every + 1) * check_every - 1, done + f, check_every))
                if n - 1 < done + f and (not rows or rows[-1] != n - 1):
                    rows.append(n - 1)
                for idx in rows:
                    bound, J_T = stiffness.evaluate(mode, Xo[idx], Wh[r0 + 2 * (idx + 1)])
                    if not bound <= limit:
                        return idx + 1, _STIFF, Xo, Go, So, idx + 1, J_T, bound, False
            if f < k:
                return done + f + 1, _FIRED, Xo, Go, So, done + f + 1, None, math.inf, False
            done += k
            x_cur, g_cur = X[k - 1].copy(), G[k - 1].copy()
        return n, _DONE, Xo, Go, So, n, J_T, bound, False

    def time_of(g: int, s: int, m: int) -> float:
        return t_grid[g] if s == 0 else (g + s / m) * h_grid

    def stiffness_at(mode: Mode, x: np.ndarray, w: np.ndarray, m: int, at_grid_point: bool) -> float:
        """rho, or the cheap bound when it shows that the step can stay as it is (``m`` sub-steps)."""
        bound, J_T = stiffness.evaluate(mode, x, w)
        if substeps_for(bound, h_grid, options) > m or (at_grid_point and m > 1):
            return stiffness.exact(mode, J_T)
        return bound

    # position: grid index g and sub-step s of m per grid step, t = (g + s / m) * h_grid
    g, s = 0, 0
    rho = stiffness.exact(mode, stiffness.evaluate(mode, x, W_half[0])[1])
    m = substeps_for(rho, h_grid, options)
    put_grid_row(0, x, mode, h_grid / m)
    g_now = guards(mode, x)
    n_steps_taken = 0
    n_rejected = 0

    def accept(X: np.ndarray, S: np.ndarray, n: int, n_valid: int, in_place: bool) -> None:
        """Record the grid points among the first ``n`` step ends of the chunk that started at (g, s) in ``mode``
        with ``m`` sub-steps; the chunk computed ``n_valid`` steps (its X and S already in place, or not)."""
        first = m - 1 - s  # index of the first step that ends on a grid point
        count = (s + n) // m
        if count == 0:
            return
        r = g + 1 + n_inserted
        rows = slice(r, r + count)
        if not in_place:
            out_x[rows] = X[first:n:m]
        out_t[rows] = t_grid[g + 1 : g + 1 + count]
        out_w[rows] = W_half[2 * (g + 1) : 2 * (g + count) + 1 : 2]
        out_m[rows] = int(mode)
        out_h[rows] = h_grid / m
        # the signals at a step's end state are those the chunk computed at the next step's start
        with_next = min(count, (n_valid - 2 - first) // m + 1) if first <= n_valid - 2 else 0
        if with_next and not in_place:
            out_s[r : r + with_next] = S[first + 1 : first + 2 + (with_next - 1) * m : m]
        pending.extend(range(r + with_next, r + count))

    while g < n_grid:
        if m > options.max_substeps:
            if not math.isfinite(rho):
                raise SimulationError(f"non-finite state near t = {time_of(g, s, m):.6f} s in {mode.label}, even with "
                                      f"the step refined to {h_grid / options.max_substeps:.3g} s")
            raise SimulationError(
                f"the step would have to shrink below {h_grid / options.max_substeps:.3g} s near t = "
                f"{time_of(g, s, m):.6f} s in {mode.label} (spectral radius {rho:.3g} /s)"
            )
        h = h_grid / m
        n = min(N, (n_grid - g) * m - s)
        if m == 1:
            Wh, r0 = W_half, 2 * g
        else:
            Wh, r0 = np.column_stack(scenario.inputs(g * h_grid + (s + 0.5 * np.arange(2 * n + 1)) * h)), 0
        check_every = options.stiffness_check_steps if stiffness.has_basis[mode] else 0
        direct = g + n_inserted if (m == 1 and ws.driver is not None) else None
        n_done, status, X, G, S, n_valid, J_T, bound, in_place = run_chunk(mode, x, g_now, Wh, r0, h, n,
                                                                           check_every, direct)
        if s == 0 and pending and pending[-1] == g + n_inserted:
            popped = pending.pop()  # the chunk's signals at its start are those of the row of its start state
            if not in_place:
                out_s[popped] = S[0]
        if status != _FIRED or (check_every == 0 and n_done > 1):
            # the stiffness at the last state reached (checked by the chunk, or now; a non-finite state
            # propagates to the last one, whose bound is then inf): exact when the bound does not settle it
            k_end = n_done - 1 if status != _FIRED else n_done - 2
            if J_T is None:
                bound, J_T = stiffness.evaluate(mode, X[k_end], Wh[r0 + 2 * (k_end + 1)])
            at_grid_point = (s + k_end + 1) % m == 0
            if status == _STIFF or substeps_for(bound, h_grid, options) > m or (at_grid_point and m > 1):
                rho_end = stiffness.exact(mode, J_T)
            else:
                rho_end = bound
            if h * rho_end > margin:  # reject the chunk: integrate it again with a smaller step
                rho = rho_end
                if m <= options.max_substeps:
                    factor = max(2, math.ceil(substeps_for(rho_end, h_grid, options) / m))
                    m, s = m * factor, s * factor
                    n_rejected += 1
                continue
        if status != _FIRED:
            accept(X, S, n_done, n_valid, in_place)
            n_steps_taken += n_done
            x, g_now = X[n_done - 1].copy(), G[n_done - 1].copy()
            g, s = g + (s + n_done) // m, (s + n_done) % m
            rho = rho_end
            need = substeps_for(rho, h_grid, options)
            if s == 0:
                m = need
            elif need > m:
                factor = math.ceil(need / m)
                m, s = m * factor, s * factor
            if progress is not None:
                progress(time_of(g, s, m))
            continue
        j = n_done - 1  # the step at whose end a guard fires
        if j > 0:
            accept(X, S, j, n_valid, in_place)
            n_steps_taken += j
            x, g_now = X[j - 1].copy(), G[j - 1].copy()
            g, s = g + (s + j) // m, (s + j) % m
        # integrate the step [t0, t1] across one or more switches; the chunk's own step is the first try
        t0 = time_of(g, s, m)
        g1, s1 = g + (s + 1) // m, (s + 1) % m
        t1 = time_of(g1, s1, m)
        x1, g1_values = X[j].copy(), G[j].copy()
        for _ in range(options.max_switches_per_step):
            crossing = [e for e in range(g_now.size) if g_now[e] <= 0.0 and g1_values[e] > 0.0]
            if not crossing:
                x, g_now = x1, g1_values
                break
            s_star, e, x_star, w_star, W_rest = locate(mode, x, t0, t1, g_now, x1, g1_values, crossing)
            edge = outgoing_edges(mode)[e]
            t_star = t0 + s_star
            x = _apply_reset(edge, x_star, K.alpha)
            switches.append(Switch(time_s=float(t_star), source=mode, target=edge.target))
            stiffness.borrow(edge.target, mode)
            mode = edge.target
            g_now = np.minimum(guards(mode, x), 0.0)  # a reset lands exactly on the guard surface of the way back
            # the row at the switching instant, after the grid point g
            if g + 1 + n_inserted + (n_grid - g) >= cap:
                grow()
            r = g + 1 + n_inserted
            out_t[r], out_x[r], out_m[r], out_h[r], out_grid[r] = t_star, x, int(mode), h, False
            if w_star is not None:
                out_w[r] = w_star
            else:
                inputs_unknown.append(r)
            pending.append(r)
            n_inserted += 1
            t0 = t_star
            if W_rest is not None:  # the rest of the step, in the new mode
                x1, g1_values = step_with(mode, x, W_rest[0], W_rest[1], W_rest[2], t1 - t0)
            else:
                x1, g1_values = step_once(mode, x, t0, t1 - t0)
        else:
            raise SimulationError(
                f"more than {options.max_switches_per_step} mode switches within one step at t = {t0:.6f} s "
                "(Zeno behaviour)"
            )
        n_steps_taken += 1
        g, s = g1, s1
        if s == 0:
            put_grid_row(g, x, mode, h)
        # the new mode's stiffness at the new state (the inputs at t1 are the last step's third row)
        rho = stiffness_at(mode, x, ws.step[mode].args[1][2].copy(), m, s == 0)
        need = substeps_for(rho, h_grid, options)
        if s == 0:
            m = need
        elif need > m:
            factor = math.ceil(need / m)
            m, s = m * factor, s * factor

    n_rows = n_grid + 1 + n_inserted
    t_all, x_all, w_all = out_t[:n_rows], out_x[:n_rows], out_w[:n_rows]
    m_all, h_all, sig, on_grid = out_m[:n_rows], out_h[:n_rows], out_s[:n_rows], out_grid[:n_rows]
    if inputs_unknown:
        w_all[inputs_unknown] = np.column_stack(scenario.inputs(t_all[inputs_unknown]))
    rows_left = np.array(pending, dtype=int)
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
        switches=tuple(switches),
        step_s=h_grid,
        options=options,
        scenario=scenario,
        integration_step_s=h_all,
        n_steps=n_steps_taken,
        n_rejected_chunks=n_rejected,
        n_exact_stiffness_checks=stiffness.n_exact,
    )
