"""The integrated nonlinear plant (docs/design.md §2), built once from a parameter set, then frozen.

State ``x = [T_m, omega_m, omega_w, theta_d, theta_b, v, p_FW]`` (SI units), input ``w = [T_m_ref, p_MC]`` (motor
torque command, master-cylinder pressure). The half-shaft torque is not a state of the nonlinear plant: it is the
shaft law of the current mode, ``T_hs = k (theta_d - theta_b) + c (omega_m / i - omega_w)`` in contact and exactly
0 in the gap.

For each mode, :class:`Plant` holds CasADi Functions (:class:`ModeFunctions`): the vector field and its Jacobian, a
classic RK4 step (which also returns the guards at its end and the recorded signals at its start), a ``mapaccum``
chunk of RK4 steps, the guard values of the mode's outgoing edges, the signals (T_hs, T_hb, T_load, slip, F_x,
limited command) a recorder needs, a batched version of them, and a cheap rigorous upper bound of the Jacobian's
spectral radius (the simulator's stiffness check). Consumers call them; nobody rebuilds them.

How they are built
------------------
The expressions are written once with the parameters as a *symbolic* vector ``p`` (the fields of
:class:`.equations.Constants`, in the order of :data:`PARAMETER_NAMES`), so the same functions serve every
parameter set: a plant binds its numeric ``p``. The only structural difference between parameter sets is the gap
law of :func:`.equations.traverse_backlash_rate`, which branches in Python on ``c == 0`` (damped relaxation in
the gap vs the classic dead zone); both variants are built and a plant picks the one of its ``c``.

With ``compiled=True`` (the default) the parameter-generic functions of both variants and all modes, and a small
hand-written C loop that drives the RK4 steps (:data:`DRIVER_SOURCE`), are compiled into one shared library
(:mod:`.compiled`), cached on disk and shared by every parameter set and process: gcc runs once per machine
and code version (about 3 s), a later process loads the library (~0.15 s with the code generation that keys the
cache), and another parameter set in the same process costs ~10 ms. If compiling is not possible (no compiler,
``HYBRIDCERT_COMPILE=0``) the same functions run on CasADi's SX virtual machine: the same operations in the same
order, so the same results (bit for bit on the bundled scenarios), about six times slower.
"""

from __future__ import annotations

import ctypes
import dataclasses
import math
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np
from scipy.linalg.lapack import dgeev as _dgeev

from hybridcert.models import equations as eq
from hybridcert.models.automaton import MODES, Mode, contact_side, outgoing_edges
from hybridcert.models.compiled import NativeBuild, native_functions
from hybridcert.models.parameters import PowertrainParams

STATE_NAMES: tuple[str, ...] = ("T_m", "omega_m", "omega_w", "theta_d", "theta_b", "v", "p_FW")
STATE_UNITS: tuple[str, ...] = ("N_m", "rad_s", "rad_s", "rad", "rad", "m_s", "Pa")
INPUT_NAMES: tuple[str, ...] = ("T_m_ref", "p_MC")
INPUT_UNITS: tuple[str, ...] = ("N_m", "Pa")
SIGNAL_NAMES: tuple[str, ...] = ("T_hs", "T_hb", "T_load", "slip", "F_x", "T_m_ref_limited")
"""Recorded signals. ``T_hb`` is the brake torque as applied to the wheel: Eq. (8) times the direction factor
``tanh(omega_w / BRAKE_DIRECTION_SPEED_RAD_S)`` (signed, it opposes the rotation)."""
N_X = len(STATE_NAMES)
N_W = len(INPUT_NAMES)
IX = {name: j for j, name in enumerate(STATE_NAMES)}

PARAMETER_NAMES: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(eq.Constants))
"""Order of the runtime parameter vector ``p`` of the parameter-generic functions."""
N_P = len(PARAMETER_NAMES)

BRAKE_DIRECTION_SPEED_RAD_S = 0.5
"""Brake friction opposes wheel rotation: T_hb * tanh(omega_w / this). Above a few rad/s it is T_hb."""

DEFAULT_CHUNK_STEPS = 500
"""RK4 steps of a ``mapaccum`` chunk (the virtual machine's inner loop): long enough to amortise the call, short
enough not to waste much past a switch (a chunk computes all its steps)."""
DRIVER_STEPS = 2000
"""Most RK4 steps of one call of the native driver, which stops at a firing guard and checks the stiffness every
few steps itself, so that a long call wastes nothing."""
SIGNALS_BATCH = 32
"""Rows per call of the batched signals (the rows whose signals the chunks did not deliver: a few per run)."""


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


def _symbolic_constants(p: ca.SX) -> eq.Constants:
    return eq.Constants(**{name: p[j] for j, name in enumerate(PARAMETER_NAMES)})


def _gap_constants(K: eq.Constants, damped: bool) -> eq.Constants:
    """Constants for :func:`.equations.traverse_backlash_rate` with symbolic ``k``, ``c``.

    That function branches in Python on ``c == 0``, which a symbol cannot answer. For the damped variant it is
    handed ``k := k / c`` and ``c := 1`` (so it returns ``theta_d' + (k / c) / 1 * (theta_d - theta_b)``, the same
    IEEE value), for the undamped one ``c := 0``.
    """
    if damped:
        return dataclasses.replace(K, k=K.k / K.c, c=1.0)
    return dataclasses.replace(K, c=0.0)


def _shaft_torque(mode: Mode, x, K: eq.Constants):
    side = contact_side(mode)
    if side == 0:
        return ca.SX(0.0)
    return eq.contact_shaft_torque(x[IX["theta_d"]], x[IX["omega_m"]], x[IX["omega_w"]], side, K)


def _brake_torque_applied(x, K: eq.Constants):
    return eq.brake_torque(x[IX["p_FW"]], K) * ca.tanh(x[IX["omega_w"]] / BRAKE_DIRECTION_SPEED_RAD_S)


def _vector_field(mode: Mode, x, w, K: eq.Constants, K_gap: eq.Constants):
    T_m, omega_m, omega_w, theta_d, theta_b, v, p_FW = (x[j] for j in range(N_X))
    T_ref, p_MC = w[0], w[1]
    T_hs = _shaft_torque(mode, x, K)
    T_hb = _brake_torque_applied(x, K)
    F_x = eq.tyre_force(eq.longitudinal_slip(omega_w, v, K), K)
    if contact_side(mode) == 0:
        theta_b_rate = eq.traverse_backlash_rate(theta_d, theta_b, omega_m, omega_w, K_gap)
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
            signal = eq.contact_shaft_torque(x[IX["theta_d"]], x[IX["omega_m"]], x[IX["omega_w"]],
                                             contact_side(mode), K)
        else:
            signal = x[IX[g.signal]]
        values.append(g.direction * (signal - g.threshold_alpha * K.alpha))
    return ca.vertcat(*values)


def _signals(mode: Mode, x, w, K: eq.Constants):
    omega_m, omega_w, v = x[IX["omega_m"]], x[IX["omega_w"]], x[IX["v"]]
    kappa = eq.longitudinal_slip(omega_w, v, K)
    F_x = eq.tyre_force(kappa, K)
    return ca.vertcat(
        _shaft_torque(mode, x, K),
        _brake_torque_applied(x, K),
        K.r * F_x,
        kappa,
        F_x,
        eq.motor_torque_limit(w[0], omega_m, K),
    )


def _generic_name(kind: str, damped: bool, mode: Mode) -> str:
    return f"{kind}_{'damped' if damped else 'undamped'}_{mode.label}"


def _generic_functions(chunk_steps: int) -> list[ca.Function]:
    """The parameter-generic functions of both gap variants and all modes (their last input is ``p``)."""
    x = ca.SX.sym("x", N_X)
    w = ca.SX.sym("w", N_W)
    W = ca.SX.sym("W", N_W, 3)  # inputs at t, t + h/2, t + h
    h = ca.SX.sym("h")
    p = ca.SX.sym("p", N_P)
    K = _symbolic_constants(p)
    out: list[ca.Function] = []  # every output dense: the simulator reads them through zero-copy buffers
    for damped in (True, False):
        K_gap = _gap_constants(K, damped)
        for mode in MODES:
            def nm(kind: str, mode: Mode = mode, damped: bool = damped) -> str:
                return _generic_name(kind, damped, mode)

            f = ca.densify(_vector_field(mode, x, w, K, K_gap))
            rhs = ca.Function(nm("rhs"), [x, w, p], [f], ["x", "w", "p"], ["xdot"])
            jac = ca.Function(nm("jac"), [x, w, p], [ca.densify(ca.jacobian(f, x))], ["x", "w", "p"], ["J"])
            guards = ca.Function(nm("guards"), [x, p], [ca.densify(_guard_values(mode, x, K))], ["x", "p"], ["g"])
            sig = ca.densify(_signals(mode, x, w, K))
            signals = ca.Function(nm("signals"), [x, w, p], [sig], ["x", "w", "p"], ["s"])
            k1 = rhs(x, W[:, 0], p)
            k2 = rhs(x + 0.5 * h * k1, W[:, 1], p)
            k3 = rhs(x + 0.5 * h * k2, W[:, 1], p)
            k4 = rhs(x + h * k3, W[:, 2], p)
            x_next = x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
            # the signals at the step's start share the tyre force, brake torque, ... with k1 (common
            # subexpression elimination merges identical operations only: the values are unchanged)
            step_out = ca.cse([x_next, guards(x_next, p), signals(x, W[:, 0], p)])
            step = ca.Function(nm("step"), [x, W, h, p], step_out, ["x", "W", "h", "p"], ["x_next", "g", "s"])
            # the chunk: chunk_steps RK4 steps of one length h, one parameter vector
            X0 = ca.MX.sym("x0", N_X)
            U = ca.MX.sym("U", N_W, 3 * chunk_steps)
            H = ca.MX.sym("h")
            P = ca.MX.sym("p", N_P)
            acc = step.mapaccum(nm("chunk_acc"), chunk_steps)
            Xs, Gs, Ss = acc(X0, U, ca.repmat(H, 1, chunk_steps), ca.repmat(P, 1, chunk_steps))
            chunk = ca.Function(nm("chunk"), [X0, U, H, P], [Xs, Gs, Ss], ["x0", "U", "h", "p"], ["X", "G", "S"])
            # a rigorous upper bound of the spectral radius: rho(J) <= ||W J V||_inf for V invertible, W = V^-1
            # (complex, as real and imaginary parts); close to rho while J is near the matrix V diagonalises.
            # In MX: the dense products become compact loops in the generated code.
            Xm, Wm, Pm = ca.MX.sym("x", N_X), ca.MX.sym("w", N_W), ca.MX.sym("p", N_P)
            Vr, Vi, Wr, Wi = (ca.MX.sym(name, N_X, N_X) for name in ("Vr", "Vi", "Wr", "Wi"))
            Jm = jac(Xm, Wm, Pm)
            JVr, JVi = ca.mtimes(Jm, Vr), ca.mtimes(Jm, Vi)
            Br = ca.mtimes(Wr, JVr) - ca.mtimes(Wi, JVi)
            Bi = ca.mtimes(Wr, JVi) + ca.mtimes(Wi, JVr)
            bound = ca.mmax(ca.sum2(ca.sqrt(Br * Br + Bi * Bi)))
            stiffness = ca.Function(nm("stiffness"), [Xm, Wm, Vr, Vi, Wr, Wi, Pm], [bound, Jm],
                                    ["x", "w", "Vr", "Vi", "Wr", "Wi", "p"], ["rho_bound", "J"])
            out += [rhs, jac, guards, step, signals, chunk, stiffness,
                    signals.map(nm("signals_batch"), "serial", SIGNALS_BATCH, [2], [])]
    return out


DRIVER_SOURCE = r"""
typedef int (*hybridcert_fn)(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem);

typedef struct {
  hybridcert_fn step;   /* (x, W, h, p) -> (x_next, g(x_next), signals(x, W[:, 0])) */
  hybridcert_fn stiff;  /* (x, w, Vr, Vi, Wr, Wi, p) -> (||W J V||_inf, J) */
  const casadi_real *x0, *U, *h, *p, *g0, *Vr, *Vi, *Wr, *Wi, *bound_limit;
  casadi_real *X, *G, *S, *bound, *J, *w;
  casadi_int* iw;
  casadi_int n_max, n_x, u_stride, n_w, n_g, n_s, check_every;
  casadi_int status;  /* out: 0 done, 1 a guard fired, 2 a stiffness check failed */
} hybridcert_run;

/* RK4 steps of one mode from x0 until a guard fires (g <= 0 at a step's start, > 0 at its end), the stiffness
   bound exceeds *bound_limit or the state is not finite at a check (every check_every steps and at the last one;
   0: no checks), or n_max steps are done. Step k reads its 3 n_w inputs (column-major n_w x 3: at t_k,
   t_k + h/2, t_k+1) at U + u_stride k: with the inputs at every half step in rows, u_stride = 2 n_w. Returns the
   number of steps computed (the last one is the step that fired or failed the check), or -1 if a generated
   function failed. */
CASADI_SYMBOL_EXPORT casadi_int hybridcert_run_steps(hybridcert_run* r) {
  const casadi_real* arg[7];
  casadi_real* res[3];
  const casadi_real* x = r->x0;
  const casadi_real* g_prev = r->g0;
  casadi_real sum;
  casadi_int k, i;
  r->status = 0;
  for (k = 0; k < r->n_max; ++k) {
    arg[0] = x; arg[1] = r->U + r->u_stride * k; arg[2] = r->h; arg[3] = r->p;
    res[0] = r->X + r->n_x * k; res[1] = r->G + r->n_g * k; res[2] = r->S + r->n_s * k;
    if (r->step(arg, res, r->iw, r->w, 0)) return -1;
    for (i = 0; i < r->n_g; ++i) {
      if (g_prev[i] <= 0 && res[1][i] > 0) r->status = 1;
    }
    if (r->status) return k + 1;
    x = res[0];
    g_prev = res[1];
    if (r->check_every > 0 && ((k + 1) % r->check_every == 0 || k + 1 == r->n_max)) {
      arg[0] = x; arg[1] = r->U + r->u_stride * k + 2 * r->n_w; arg[2] = r->Vr; arg[3] = r->Vi;
      arg[4] = r->Wr; arg[5] = r->Wi; arg[6] = r->p;
      res[0] = r->bound; res[1] = r->J;
      if (r->stiff(arg, res, r->iw, r->w, 0)) return -1;
      for (sum = 0, i = 0; i < r->n_x; ++i) sum += x[i];
      if (!(*r->bound <= *r->bound_limit) || !isfinite(sum)) {  /* also a NaN bound, a non-finite state */
        r->status = 2;
        return k + 1;
      }
    }
  }
  return r->n_max;
}
"""
"""The simulator's inner loop in C: no Python between steps, no step computed past a firing guard, and the
stiffness bound checked every few steps."""


class _RunContext(ctypes.Structure):
    """The C struct ``hybridcert_run`` of :data:`DRIVER_SOURCE` (same field order and types)."""

    _fields_ = (
        [(name, ctypes.c_void_p) for name in ("step", "stiff", "x0", "U", "h", "p", "g0", "Vr", "Vi", "Wr", "Wi",
                                               "bound_limit", "X", "G", "S", "bound", "J", "w", "iw")]
        + [(name, ctypes.c_longlong) for name in ("n_max", "n_x", "u_stride", "n_w", "n_g", "n_s", "check_every",
                                                  "status")]
    )


@dataclass(frozen=True)
class NativeDriver:
    """``hybridcert_run_steps`` of the native library (through ``ctypes``) and the functions it drives."""

    run: Any = field(repr=False)  # the ctypes function
    step_pointers: dict[Mode, int] = field(repr=False)  # addresses of this plant's per-mode step functions
    stiffness_pointers: dict[Mode, int] = field(repr=False)  # ... and stiffness bounds
    sz_iw: int = 0
    sz_w: int = 0


def _native_driver(build: NativeBuild, generic: dict[str, ca.Function], damped: bool) -> NativeDriver | None:
    if build.backend != "native" or build.library is None:
        return None
    try:
        lib = ctypes.CDLL(str(build.library))
        run = lib.hybridcert_run_steps
    except (OSError, AttributeError):
        return None
    run.restype = ctypes.c_longlong
    run.argtypes = [ctypes.POINTER(_RunContext)]
    step_pointers, stiffness_pointers, sz_iw, sz_w = {}, {}, 0, 0
    for mode in MODES:
        for kind, pointers in (("step", step_pointers), ("stiffness", stiffness_pointers)):
            name = _generic_name(kind, damped, mode)
            pointers[mode] = ctypes.cast(getattr(lib, name), ctypes.c_void_p).value
            sz_iw, sz_w = max(sz_iw, generic[name].sz_iw()), max(sz_w, generic[name].sz_w())
    return NativeDriver(run=run, step_pointers=step_pointers, stiffness_pointers=stiffness_pointers,
                        sz_iw=sz_iw, sz_w=sz_w)


_GENERIC_CACHE: dict[tuple[int, bool], tuple[dict[str, ca.Function], NativeBuild]] = {}
_GENERIC_LOCK = threading.Lock()


def generic_functions(chunk_steps: int = DEFAULT_CHUNK_STEPS,
                      compiled: bool = True) -> tuple[dict[str, ca.Function], NativeBuild]:
    """The parameter-generic functions by name, native or VM, built once per process (see the module doc)."""
    key = (chunk_steps, compiled)
    with _GENERIC_LOCK:
        if key not in _GENERIC_CACHE:
            functions = _generic_functions(chunk_steps)
            if compiled:
                _GENERIC_CACHE[key] = native_functions(functions, name="hybridcert_plant", extra_source=DRIVER_SOURCE)
            else:
                _GENERIC_CACHE[key] = ({f.name(): f for f in functions},
                                       NativeBuild(backend="vm", reason="compiled=False"))
        return _GENERIC_CACHE[key]


def clear_function_cache() -> None:
    """Forget the process's built functions (the next :func:`build_plant` regenerates or reloads them)."""
    with _GENERIC_LOCK:
        _GENERIC_CACHE.clear()


def _bind(fn: ca.Function, p: np.ndarray, name: str) -> ca.Function:
    """``fn`` with its last input ``p`` fixed: a Function of the other inputs, names kept."""
    n = fn.n_in() - 1
    args = [ca.MX.sym(fn.name_in(j), fn.sparsity_in(j)) for j in range(n)]
    outs = fn(*args, ca.DM(p))
    outs = outs if isinstance(outs, (list, tuple)) else [outs]
    return ca.Function(name, args, list(outs), [fn.name_in(j) for j in range(n)],
                       [fn.name_out(j) for j in range(fn.n_out())])


@dataclass(frozen=True)
class ModeFunctions:
    """The CasADi Functions of one mode, bound to one parameter set (every output dense)."""

    mode: Mode
    rhs: ca.Function  # (x, w) -> xdot
    jacobian: ca.Function  # (x, w) -> d xdot / d x
    step: ca.Function  # (x, W[n_w x 3], h) -> (x_next, guards(x_next), signals(x, W[:, 0]))
    guards: ca.Function  # (x) -> guard values
    signals: ca.Function  # (x, w) -> SIGNAL_NAMES
    chunk: ca.Function  # (x0, U[n_w x 3 chunk_steps], h) -> (X, G, S): chunk_steps steps of length h
    signals_batch: ca.Function  # (X[n_x x SIGNALS_BATCH], W[n_w x SIGNALS_BATCH]) -> signals of each column
    stiffness: ca.Function  # (x, w, Vr, Vi, Wr, Wi) -> (||W J V||_inf >= rho(J), J): see _generic_functions


class DriverBuffers:
    """The arrays and the context struct of the native driver for one mode (see :data:`DRIVER_SOURCE`)."""

    def __init__(self, driver: NativeDriver, mode: Mode, max_steps: int, stiffness: BufferedFunction,
                 parameter_vector: np.ndarray):
        n_guards = len(outgoing_edges(mode))
        self.x0 = np.zeros(N_X)
        self.g0 = np.zeros(n_guards)
        self.h = np.zeros(1)
        self.bound_limit = np.zeros(1)
        self.max_steps = max_steps
        self.X = np.zeros((max_steps, N_X))
        self.G = np.zeros((max_steps, n_guards))
        self.S = np.zeros((max_steps, len(SIGNAL_NAMES)))
        self.bound = np.zeros(1)
        self.J_T = np.zeros((N_X, N_X))  # the Jacobian at the last check (transposed, as buffers hold it)
        self.iw = np.zeros(max(1, driver.sz_iw), dtype=np.int64)
        self.w = np.zeros(max(1, driver.sz_w))
        self._keep = (stiffness, parameter_vector)
        ctx = _RunContext()
        ctx.step, ctx.stiff = driver.step_pointers[mode], driver.stiffness_pointers[mode]
        for name in ("x0", "g0", "h", "bound_limit", "X", "G", "S", "bound", "w", "iw"):
            setattr(ctx, name, getattr(self, name).ctypes.data)
        ctx.J = self.J_T.ctypes.data
        ctx.p = parameter_vector.ctypes.data
        # the basis of the stiffness bound: the arrays the simulator writes into the stiffness buffer's inputs
        ctx.Vr, ctx.Vi, ctx.Wr, ctx.Wi = (stiffness.args[j].ctypes.data for j in range(2, 6))
        ctx.n_x, ctx.n_w, ctx.u_stride = N_X, N_W, 2 * N_W
        ctx.n_g, ctx.n_s = n_guards, len(SIGNAL_NAMES)
        self.ctx = ctx
        self._ref = ctypes.byref(ctx)
        self._run = driver.run

    def run(self) -> int:
        """Call ``hybridcert_run_steps`` on the context (``ctx.U``, ``ctx.n_max``, ``ctx.check_every`` set)."""
        return int(self._run(self._ref))


class Workspace:
    """Zero-copy buffers of one plant's functions, for one simulation at a time (see :meth:`Plant.workspace`)."""

    def __init__(self, modes: dict[Mode, ModeFunctions], driver: NativeDriver | None = None,
                 chunk_steps: int = DEFAULT_CHUNK_STEPS, parameter_vector: np.ndarray | None = None):
        self.chunk = {m: BufferedFunction(f.chunk) for m, f in modes.items()} if driver is None else {}
        self.step = {m: BufferedFunction(f.step) for m, f in modes.items()}
        self.guards = {m: BufferedFunction(f.guards) for m, f in modes.items()}
        self.rhs = {m: BufferedFunction(f.rhs) for m, f in modes.items()}
        self.signals_batch = {m: BufferedFunction(f.signals_batch) for m, f in modes.items()}
        self.stiffness = {m: BufferedFunction(f.stiffness) for m, f in modes.items()}
        self.driver = (None if driver is None else
                       {m: DriverBuffers(driver, m, DRIVER_STEPS, self.stiffness[m], parameter_vector)
                        for m in modes})
        # the virtual machine's chunk results, gathered up to DRIVER_STEPS steps (as the driver returns them)
        self.vm_out = (None if driver is not None else
                       {m: (np.zeros((DRIVER_STEPS, N_X)), np.zeros((DRIVER_STEPS, len(outgoing_edges(m)))),
                            np.zeros((DRIVER_STEPS, len(SIGNAL_NAMES)))) for m in modes})
        self.busy = False


@dataclass(frozen=True)
class Plant:
    """The nonlinear plant of one parameter set: constants and per-mode functions.

    A plant pickles as its recipe (parameters and build options) and is rebuilt on unpickling, which loads the
    cached native library (no compilation).
    """

    params: PowertrainParams
    constants: eq.Constants
    chunk_steps: int
    modes: dict[Mode, ModeFunctions] = field(repr=False)
    build: NativeBuild = field(default_factory=lambda: NativeBuild(backend="vm"))
    parameter_vector: np.ndarray = field(default_factory=lambda: np.zeros(N_P), repr=False, compare=False)
    compiled_requested: bool = True
    driver: NativeDriver | None = field(default=None, repr=False, compare=False)
    _local: threading.local = field(default_factory=threading.local, repr=False, compare=False)

    def __reduce__(self):
        return _rebuild_plant, (self.params, self.chunk_steps, self.compiled_requested)

    @property
    def backend(self) -> str:
        """``"native"`` (compiled shared library) or ``"vm"`` (CasADi SX virtual machine)."""
        return self.build.backend

    @contextmanager
    def workspace(self) -> Iterator[Workspace]:
        """This thread's buffers (a fresh set if they are in use, e.g. by a simulation that called back)."""
        ws = getattr(self._local, "workspace", None)
        if ws is None:
            ws = self._local.workspace = Workspace(self.modes, self.driver, self.chunk_steps, self.parameter_vector)
        elif ws.busy:
            ws = Workspace(self.modes, self.driver, self.chunk_steps, self.parameter_vector)
        ws.busy = True
        try:
            yield ws
        finally:
            ws.busy = False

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

    def spectral_radius(self, x: np.ndarray, w: np.ndarray, mode: Mode | None = None) -> float:
        """Largest |eigenvalue| of the vector field's Jacobian at (x, w), in 1/s: over all modes, or in ``mode``."""
        fns = self.modes.values() if mode is None else [self.modes[mode]]
        return float(max(spectral_radius(np.array(f.jacobian(x, w))) for f in fns))


def spectral_radius(J: np.ndarray) -> float:
    """Largest |eigenvalue| of a square matrix (LAPACK dgeev without eigenvectors; ``inf`` if not finite)."""
    if not math.isfinite(float(np.sum(J))):  # an overflowing sum counts as non-finite: the safe side
        return math.inf
    wr, wi, _, _, info = _dgeev(J, compute_vl=0, compute_vr=0)
    if info != 0:
        return math.inf
    return max(map(math.hypot, wr.tolist(), wi.tolist()))


def _rebuild_plant(params: PowertrainParams, chunk_steps: int, compiled: bool) -> Plant:
    return build_plant(params, chunk_steps, compiled=compiled)


def build_plant(params: PowertrainParams, chunk_steps: int = DEFAULT_CHUNK_STEPS, *, compiled: bool = True) -> Plant:
    """Build and freeze the nonlinear plant for ``params``.

    Parameters
    ----------
    chunk_steps
        RK4 steps per chunk call of the simulator.
    compiled
        Native code (default): the parameter-generic functions are compiled once into a cached shared library
        (:mod:`.compiled`); if that is impossible they run on the SX virtual machine, with one warning.
        ``False``: the SX virtual machine, without trying to compile. ``plant.build`` says what happened.
    """
    K = eq.Constants.from_params(params)
    p = np.array([float(getattr(K, name)) for name in PARAMETER_NAMES])
    generic, build = generic_functions(chunk_steps, compiled)
    damped = K.c != 0.0
    modes: dict[Mode, ModeFunctions] = {}
    for mode in MODES:
        def bound(kind: str, public: str, mode: Mode = mode) -> ca.Function:
            return _bind(generic[_generic_name(kind, damped, mode)], p, f"{public}_{mode.label}")

        modes[mode] = ModeFunctions(
            mode=mode,
            rhs=bound("rhs", "rhs"),
            jacobian=bound("jac", "jac"),
            step=bound("step", "rk4"),
            guards=bound("guards", "guards"),
            signals=bound("signals", "signals"),
            chunk=bound("chunk", "chunk"),
            signals_batch=bound("signals_batch", "signals_batch"),
            stiffness=bound("stiffness", "stiffness"),
        )
    return Plant(params=params, constants=K, chunk_steps=chunk_steps, modes=modes, build=build,
                 parameter_vector=p, compiled_requested=compiled, driver=_native_driver(build, generic, damped))
