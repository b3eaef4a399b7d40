"""The plant simulator: fixed-step RK4 on a grid aligned with the sensor sample time, with exact mode switching.

Inside a mode the plant is smooth, so the simulator runs ``mapaccum`` chunks of RK4 steps in one compiled CasADi
call. When a guard of the current mode changes sign within a step, the switching instant is located by Brent's
method on the RK4 sub-step (to ``event_tolerance_s``), the reset map of the edge is applied (theta_b := +-alpha on
entering contact), and the remainder of the step is integrated in the new mode, so the grid stays aligned.

The step is chosen from the plant's stiffness: ``h * rho(df/dx) <= stiffness_margin`` (RK4 is stable up to
about 2.8), capped at ``max_step_s`` and dividing the sensor sample time exactly.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import brentq, fsolve

from models.automaton import Edge, Mode, contact_side, outgoing_edges
from models.errors import SimulationError
from models.plant import IX, N_W, SIGNAL_NAMES, BufferedFunction, Plant
from models.scenarios import Scenario


@dataclass(frozen=True)
class SimulationOptions:
    """Integrator settings; every tolerance is recorded with the result."""

    max_step_s: float = 1e-4
    stiffness_margin: float = 0.5
    event_tolerance_s: float = 1e-9
    max_switches_per_step: int = 8


@dataclass(frozen=True)
class Switch:
    """A mode switch of the plant at ``time_s`` along ``edge``."""

    time_s: float
    source: Mode
    target: Mode


@dataclass(frozen=True)
class SimulationResult:
    """The truth: states at every grid point and at every switching instant (``on_grid`` tells which)."""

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
    K = plant.constants
    T_ref0, p_MC0 = (float(np.asarray(a).reshape(-1)[0]) for a in scenario.inputs(np.array([0.0])))
    v0 = scenario.initial_speed_m_s
    w0 = np.array([T_ref0, p_MC0])

    def state(theta_d: float, omega_w: float, theta_b: float) -> np.ndarray:
        return np.array([T_ref0, K.i * omega_w, omega_w, theta_d, theta_b, v0, p_MC0])

    for mode in (Mode.POSITIVE_CONTACT, Mode.NEGATIVE_CONTACT):
        side = contact_side(mode)
        rhs = plant.modes[mode].rhs

        def residual(z, side=side, rhs=rhs):
            xdot = np.array(rhs(state(z[0], z[1], side * K.alpha), w0)).ravel()
            return [xdot[IX["omega_m"]] / K.i - xdot[IX["omega_w"]], K.r * xdot[IX["omega_w"]] - xdot[IX["v"]]]

        guess = [side * K.alpha + side * 50.0 / K.k, v0 / K.r]
        z, _, ok, _ = fsolve(residual, guess, full_output=True, xtol=1e-13)
        x0 = state(z[0], z[1], side * K.alpha)
        if ok == 1 and side * plant.contact_shaft_torque(side, x0) >= 0:
            return x0, mode
    return state(0.0, v0 / K.r, 0.0), Mode.TRAVERSE


def choose_step(plant: Plant, x0: np.ndarray, w0: np.ndarray, sample_time_s: float,
                options: SimulationOptions) -> float:
    """Largest step that divides the sample time, is <= max_step_s, and keeps h * rho <= stiffness_margin."""
    rho = plant.spectral_radius(x0, w0)
    h_max = min(options.max_step_s, options.stiffness_margin / rho if rho > 0 else options.max_step_s)
    return sample_time_s / math.ceil(sample_time_s / h_max - 1e-9)


class _Stepper:
    """Single RK4 steps of arbitrary length in one mode, through a zero-copy buffer."""

    def __init__(self, plant: Plant):
        self.fns = {m: BufferedFunction(f.step) for m, f in plant.modes.items()}

    def __call__(self, mode: Mode, x: np.ndarray, W: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
        fn = self.fns[mode]
        fn.args[0][:] = x
        fn.args[1][:] = W  # (3, N_W): rows are the inputs at t, t + h/2, t + h
        fn.args[2][:] = h
        x_next, g = fn()
        return x_next.ravel().copy(), g.ravel().copy()


def simulate(
    plant: Plant,
    scenario: Scenario,
    *,
    duration_s: float | None = None,
    options: SimulationOptions | None = None,
    progress: Callable[[float], None] | None = None,
) -> SimulationResult:
    """Simulate ``scenario`` on ``plant`` from its quasi-steady initial state.

    Parameters
    ----------
    duration_s
        Overrides the scenario's duration.
    progress
        Called with the simulated time after each chunk (for a progress bar).
    """
    options = options or SimulationOptions()
    K = plant.constants
    T_end = float(duration_s if duration_s is not None else scenario.duration_s)
    Ts = plant.params.sensors.sample_time_s
    x, mode = initial_state(plant, scenario)
    w0 = np.array([np.asarray(a).reshape(-1)[0] for a in scenario.inputs(np.array([0.0]))], dtype=float)
    h = choose_step(plant, x, w0, Ts, options)
    n_steps = max(1, round(T_end / h))
    t_grid = np.arange(n_steps + 1) * h
    W_grid = np.column_stack(scenario.inputs(t_grid))
    W_half = np.column_stack(scenario.inputs(t_grid[:-1] + 0.5 * h))

    def inputs_at(t0: float, dt: float) -> np.ndarray:
        ts = np.array([t0, t0 + 0.5 * dt, t0 + dt])
        return np.column_stack(scenario.inputs(ts))

    N = plant.chunk_steps
    chunks = {m: BufferedFunction(f.chunk) for m, f in plant.modes.items()}
    stepper = _Stepper(plant)
    U = np.zeros((3 * N, N_W))  # chunk input, rows (t_k, t_k + h/2, t_k + h) per step

    out_t: list[np.ndarray] = [np.array([0.0])]
    out_x: list[np.ndarray] = [x[None, :]]
    out_m: list[np.ndarray] = [np.array([int(mode)])]
    out_grid: list[np.ndarray] = [np.array([True])]
    switches: list[Switch] = []
    g_now = np.array(plant.modes[mode].guards(x)).ravel()

    k = 0
    while k < n_steps:
        n = min(N, n_steps - k)
        U[:] = 0.0
        U[0 : 3 * n : 3] = W_grid[k : k + n]
        U[1 : 3 * n : 3] = W_half[k : k + n]
        U[2 : 3 * n : 3] = W_grid[k + 1 : k + n + 1]
        fn = chunks[mode]
        fn.args[0][:] = x
        fn.args[1][:] = U.reshape(fn.args[1].shape)
        fn.args[2][:] = h
        X, G = fn()
        X, G = X[:n], G[:n]
        if not np.all(np.isfinite(X)):
            raise SimulationError(f"non-finite state near t = {t_grid[k]:.6f} s in {mode.label}")
        G_prev = np.vstack([g_now[None, :], G[:-1]])
        fired = (G_prev <= 0.0) & (G > 0.0)
        hit = np.flatnonzero(fired.any(axis=1))
        if hit.size == 0:
            out_t.append(t_grid[k + 1 : k + n + 1])
            out_x.append(X.copy())
            out_m.append(np.full(n, int(mode)))
            out_grid.append(np.ones(n, dtype=bool))
            x, g_now = X[-1].copy(), G[-1].copy()
            k += n
            if progress is not None:
                progress(t_grid[k])
            continue
        j = int(hit[0])
        if j > 0:
            out_t.append(t_grid[k + 1 : k + j + 1])
            out_x.append(X[:j].copy())
            out_m.append(np.full(j, int(mode)))
            out_grid.append(np.ones(j, dtype=bool))
            x, g_now = X[j - 1].copy(), G[j - 1].copy()
        k += j
        # integrate the step [t_k, t_k + h] across one or more switches
        t0, t1 = t_grid[k], t_grid[k + 1]
        for _ in range(options.max_switches_per_step):
            dt = t1 - t0
            x1, g1 = stepper(mode, x, inputs_at(t0, dt), dt)
            crossing = np.flatnonzero((g_now <= 0.0) & (g1 > 0.0))
            if crossing.size == 0:
                x, g_now = x1, g1
                break
            best: tuple[float, int] | None = None
            for e in crossing:
                def g_of(s, e=e, x=x, t0=t0, mode=mode):
                    return stepper(mode, x, inputs_at(t0, s), s)[1][e]
                s_star = brentq(g_of, 0.0, dt, xtol=options.event_tolerance_s, rtol=4 * np.finfo(float).eps)
                if best is None or s_star < best[0]:
                    best = (s_star, int(e))
            assert best is not None
            s_star, e = best
            x_star, _ = stepper(mode, x, inputs_at(t0, s_star), s_star)
            edge = outgoing_edges(mode)[e]
            t_star = t0 + s_star
            x = _apply_reset(edge, x_star, K.alpha)
            switches.append(Switch(time_s=float(t_star), source=mode, target=edge.target))
            mode = edge.target
            g_now = np.array(plant.modes[mode].guards(x)).ravel()
            g_now = np.minimum(g_now, 0.0)  # a reset lands exactly on the guard surface of the way back
            out_t.append(np.array([t_star]))
            out_x.append(x[None, :].copy())
            out_m.append(np.array([int(mode)]))
            out_grid.append(np.array([False]))
            t0 = t_star
        else:
            raise SimulationError(
                f"more than {options.max_switches_per_step} mode switches within one step at t = {t0:.6f} s "
                "(Zeno behaviour)"
            )
        k += 1
        out_t.append(np.array([t1]))
        out_x.append(x[None, :].copy())
        out_m.append(np.array([int(mode)]))
        out_grid.append(np.array([True]))

    t_all = np.concatenate(out_t)
    x_all = np.vstack(out_x)
    m_all = np.concatenate(out_m)
    w_all = np.column_stack(scenario.inputs(t_all))
    sig = np.zeros((t_all.size, len(SIGNAL_NAMES)))
    for m, f in plant.modes.items():
        rows = np.flatnonzero(m_all == int(m))
        if rows.size:
            mapped = BufferedFunction(f.signals.map(rows.size))
            mapped.args[0][:] = x_all[rows]
            mapped.args[1][:] = w_all[rows]
            sig[rows] = mapped()[0]
    return SimulationResult(
        t_s=t_all,
        x=x_all,
        w=w_all,
        mode=m_all,
        signals=sig,
        on_grid=np.concatenate(out_grid),
        switches=tuple(switches),
        step_s=h,
        options=options,
        scenario=scenario,
    )
