"""Observer-gain LMIs (cvxpy + Clarabel): the largest certified decay rate under bounds on cond(P) and the gain.

Continuous time, with ``Y = P L`` (the LMI is linear in ``P, Y`` for fixed ``beta``):

.. math::

    A^T P + P A - C^T Y^T - Y C + 2 \\beta P \\preceq -\\epsilon I, \\quad I / \\kappa \\preceq P \\preceq I,
    \\quad \\|Y\\|_2 \\le \\ell / \\kappa

which certifies :math:`(A - LC)^T P + P (A - LC) \\preceq -2\\beta P`. Discrete time (Schur complement):

.. math::

    \\begin{bmatrix} r^2 P & (PA - YC)^T \\\\ PA - YC & P \\end{bmatrix} \\succeq \\epsilon I

which certifies :math:`(A - LC)^T P (A - LC) \\preceq r^2 P`. ``beta`` (or ``r^2``) is a cvxpy Parameter, so each
problem compiles once and the bisection only re-solves it. Building the problem is separate from recovering the
answer (``L = P^{-1} Y``), and the answer is re-checked in numpy with an explicit margin before it is returned:
a solver status other than ``optimal`` is never taken as feasible.
"""

from __future__ import annotations

import contextlib
import os
import time
import warnings
from dataclasses import dataclass, field
from typing import Any

import cvxpy as cp
import numpy as np

from hybridcert.certificates import bounds
from hybridcert.synthesis.errors import SynthesisError


@dataclass(frozen=True)
class LmiOptions:
    """Bounds and tolerances of the decay-rate LMIs (all recorded with the result).

    Parameters
    ----------
    cond_max
        Bound on the condition number of P (``I / cond_max <= P <= I``); it bounds the overshoot constant M.
    gain_norm_max
        Bound on the gain, ``||L|| <= gain_norm_max`` (imposed as ``||Y|| <= gain_norm_max / cond_max``, which
        with ``P >= I / cond_max`` implies it). ``None``: no bound.
    strictness
        The LMIs are imposed with this margin (``<= -strictness I``), so that a solution is strictly feasible.
    bisection_rel_tol
        Bisection stops when the bracket is this fraction of the best feasible rate (continuous: beta; discrete:
        the per-step log rate -ln r).
    backoff
        The gain is solved at half the backoff and certified at the full backoff from the bisection's best value:
        rate ``beta (1 - backoff)`` (continuous) or contraction ``r^(1 - backoff)`` (discrete), which leaves a
        margin of about ``backoff * beta`` in the LMI for the numpy re-check. Must exceed twice
        ``bisection_rel_tol``.
    check_margin
        The numpy re-check requires the certified inequality to hold with this margin (relative to ||P||).
    max_iterations
        Most bisection steps.
    solver
        The cvxpy solver name (default Clarabel).
    solver_options
        Keyword arguments passed to the solver (default: none, the solver's defaults).
    """

    cond_max: float = 1.0e3
    gain_norm_max: float | None = None
    strictness: float = 1.0e-7
    bisection_rel_tol: float = 2.0e-3
    max_iterations: int = 60
    backoff: float = 0.01
    check_margin: float = 1.0e-9
    solver: str = "CLARABEL"
    solver_options: dict = field(default_factory=dict)

    def record(self) -> dict:
        """The options as plain data (the gain file's ``provenance.lmi_options``).

        Returns
        -------
        dict
            Every field but ``max_iterations``, ``solver_options`` copied.
        """
        return {
            "cond_max": self.cond_max, "gain_norm_max": self.gain_norm_max, "strictness": self.strictness,
            "bisection_rel_tol": self.bisection_rel_tol, "backoff": self.backoff,
            "check_margin": self.check_margin, "solver": self.solver, "solver_options": dict(self.solver_options),
        }


@dataclass(frozen=True)
class DecayDesign:
    """A gain with its Lyapunov matrix and the rate they certify (:func:`max_decay_rate`, :func:`min_contraction`).

    Attributes
    ----------
    time : {"continuous", "discrete"}
        The time domain of the design.
    gain : (n, p) numpy.ndarray
        The observer gain L (continuous time [1/s]; discrete time per sample).
    P : (n, n) numpy.ndarray
        The Lyapunov matrix, ``I / cond_max <= P <= I``.
    rate_per_s : float or None
        Continuous time: the certified decay rate beta [1/s], ``(A - LC)^T P + P (A - LC) <= -2 beta P``
        (re-checked in numpy); None in discrete time.
    contraction : float or None
        Discrete time: the certified contraction r per sample, ``(A - LC)^T P (A - LC) <= r^2 P``; None in
        continuous time.
    best_feasible : float
        The bisection's best value before the backoff (beta [1/s] or r).
    solves : int
        Number of SDP solves.
    non_optimal_statuses : tuple of str
        Solver statuses other than optimal or infeasible met on the way (never taken as feasible).
    solve_time_s : float
        Wall time [s].
    options : LmiOptions
        The bounds and tolerances used.
    """

    time: str
    gain: np.ndarray
    P: np.ndarray
    rate_per_s: float | None
    contraction: float | None
    best_feasible: float
    solves: int
    non_optimal_statuses: tuple[str, ...]
    solve_time_s: float
    options: LmiOptions


def _sym(M):
    return 0.5 * (M + M.T)


@dataclass(frozen=True)
class ModeBlock:
    """One mode's error dynamics on a subspace: e = W e_o with e_o' = (A_o - G C_o) e_o (W = I: the whole space)."""

    A: np.ndarray
    C: np.ndarray
    W: np.ndarray | None = None
    gain: np.ndarray | None = None  # a fixed gain to certify (analysis LMI in P only) instead of designing one


@contextlib.contextmanager
def _rust_panics_silenced():
    """Send the process's stderr (file descriptor 2) to /dev/null while a solver runs.

    A Clarabel panic on a bad interior-point step is caught below as an exception and counted as a failed solve,
    but Rust's panic hook has already printed its message and backtrace on fd 2, past Python's ``sys.stderr``.
    Nothing else writes there during a solve (warnings are filtered, the solver is not verbose).
    """
    try:
        saved = os.dup(2)
    except OSError:
        yield
        return
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


class _DecayProblem:
    """One parametrised SDP over one or more mode blocks sharing P; :meth:`feasible` re-solves it.

    For a block with subspace basis W the Lyapunov matrix is the compression W^T P W, so that ``e^T P e`` is one
    Lyapunov function for all blocks (a common P, mu = 1 between them).
    """

    def __init__(self, blocks: list[ModeBlock], time_kind: str, opts: LmiOptions, objective: bool = False,
                 decoupled: tuple[int, ...] = ()):
        n = blocks[0].A.shape[0] if blocks[0].W is None else blocks[0].W.shape[0]
        self.P = cp.Variable((n, n), symmetric=True)
        self.param = cp.Parameter(nonneg=True)
        self.blocks = blocks
        self.Ys = []
        eps = opts.strictness
        P = self.P
        # normalised I / cond_max <= P <= I keeps the LMI entries of order beta, whatever cond_max is
        cons = [P >> np.eye(n) / opts.cond_max, P << np.eye(n)]
        others = [j for j in range(n) if j not in decoupled]
        cons += [P[i, j] == 0 for i in decoupled for j in others]
        for block in blocks:
            A, C = block.A, block.C
            n_o, p = A.shape[0], C.shape[0]
            Po = P if block.W is None else block.W.T @ P @ block.W
            Y = cp.Variable((n_o, p)) if block.gain is None else Po @ block.gain
            self.Ys.append(Y)
            if time_kind == "continuous":
                M = A.T @ Po + Po @ A - C.T @ Y.T - Y @ C + 2 * self.param * Po
                cons.append(_sym(M) << -eps * np.eye(n_o))
            else:
                PAcl = Po @ A - Y @ C
                M = cp.bmat([[self.param * Po, PAcl.T], [PAcl, Po]])
                cons.append(_sym(M) >> eps * np.eye(2 * n_o))
            if opts.gain_norm_max is not None and block.gain is None:
                # ||Y|| <= g / cond_max and P >= I / cond_max give ||L|| = ||P^-1 Y|| <= g
                g = opts.gain_norm_max / opts.cond_max
                cons.append(cp.bmat([[g * np.eye(n_o), Y], [Y.T, g * np.eye(p)]]) >> 0)
        free = [Y for Y, b in zip(self.Ys, blocks, strict=True) if b.gain is None]
        goal = cp.Minimize(sum(cp.sum_squares(Y) for Y in free)) if objective and free else cp.Minimize(0)
        self.problem = cp.Problem(goal, cons)
        self.opts = opts
        self.statuses: list[str] = []

    def feasible(self, value: float) -> bool:
        self.param.value = value
        try:
            with warnings.catch_warnings(), _rust_panics_silenced():
                warnings.simplefilter("ignore")  # "solution may be inaccurate": the status says it, and counts
                self.problem.solve(solver=self.opts.solver, **self.opts.solver_options)
            status = self.problem.status
        except (cp.error.SolverError, BaseException) as err:  # Clarabel may panic (a BaseException) on bad steps
            if isinstance(err, KeyboardInterrupt | SystemExit):
                raise
            status = "solver_error"
        self.statuses.append(status)
        return status == cp.OPTIMAL

    def solution(self) -> tuple[np.ndarray, list[np.ndarray]]:
        """P and the gain of each block (``G_o = (W^T P W)^-1 Y``)."""
        P = _sym(np.array(self.P.value))
        gains = []
        for block, Y in zip(self.blocks, self.Ys, strict=True):
            if block.gain is not None:
                gains.append(np.array(block.gain, dtype=float))
                continue
            Po = P if block.W is None else block.W.T @ P @ block.W
            gains.append(np.linalg.solve(Po, np.array(Y.value)))
        return P, gains


def _bisect(problem: _DecayProblem, lo: float, hi: float, increasing_feasible: bool, rel_tol: float,
            max_iter: int) -> float | None:
    """Best feasible parameter in [lo, hi]: the largest (continuous) or smallest (discrete) one."""
    best = None
    for _ in range(max_iter):
        mid = 0.5 * (lo + hi)
        if problem.feasible(mid):
            best = mid
            lo, hi = (mid, hi) if increasing_feasible else (lo, mid)
        else:
            lo, hi = (lo, mid) if increasing_feasible else (mid, hi)
        if best is not None and hi - lo <= rel_tol * max(best, 1e-12):
            break
    return best


def max_decay_rate(A: Any, C: Any = None, options: LmiOptions | None = None) -> DecayDesign:
    """The largest decay rate an observer gain can certify: beta with ``(A-LC)^T P + P(A-LC) <= -2 beta P``.

    Bisection on beta over the LMI of the module docstring, within the bounds of ``options`` on cond(P) and on
    the gain; the answer is backed off, re-solved as optimal and re-checked in numpy before it is returned.
    Called as ``max_decay_rate(A, C)`` or, python-control style, ``max_decay_rate(sys)`` with a continuous-time
    ``control.StateSpace`` (discrete time: :func:`min_contraction`).

    Parameters
    ----------
    A : (n, n) array_like or control.StateSpace
        State matrix [1/s], or the system (its ``A`` and ``C``; the arguments after it move up by one place).
    C : (p, n) array_like
        Output matrix (omitted with a system).
    options : LmiOptions, optional
        Bounds and tolerances (default :class:`LmiOptions`: cond(P) <= 1e3, no gain bound, Clarabel).

    Returns
    -------
    DecayDesign
        The gain L, P and the certified rate ``rate_per_s`` [1/s].

    Raises
    ------
    MatrixInputError
        A matrix is missing, has the wrong shape or a non-finite entry (the message names it), or the system is
        discrete-time.
    SynthesisError
        No gain makes ``A - LC`` stable within the bounds (``(A, C)`` not detectable), the rate is unbounded
        without a gain bound, or the backed-off rate was not re-solved as optimal.
    """
    A, C, (options,), dt = bounds.state_space_matrices(A, C, options)
    bounds.require_time(dt, "continuous", "max_decay_rate")
    design = common_decay_design([ModeBlock(A, C)], "continuous", options)
    return design.single()


def min_contraction(A: Any, C: Any = None, options: LmiOptions | None = None) -> DecayDesign:
    """The smallest contraction an observer gain can certify (discrete time): r with
    ``(A-LC)^T P (A-LC) <= r^2 P``.

    Bisection on the per-step log rate ``-ln r`` (so tolerance and backoff are relative to the decay rate), as
    :func:`max_decay_rate`. Called as ``min_contraction(A, C)`` or ``min_contraction(sys)`` with a discrete-time
    ``control.StateSpace``.

    Parameters
    ----------
    A : (n, n) array_like or control.StateSpace
        State matrix per sample, or the system (its ``A`` and ``C``; the arguments after it move up by one place).
    C : (p, n) array_like
        Output matrix (omitted with a system).
    options : LmiOptions, optional
        Bounds and tolerances (default :class:`LmiOptions`).

    Returns
    -------
    DecayDesign
        The gain L, P and the certified contraction ``contraction`` per sample.

    Raises
    ------
    MatrixInputError
        A matrix is missing, has the wrong shape or a non-finite entry (the message names it), or the system is
        continuous-time.
    SynthesisError
        No gain makes ``A - LC`` a contraction within the bounds, or the backed-off rate was not re-solved as
        optimal.
    """
    A, C, (options,), dt = bounds.state_space_matrices(A, C, options)
    bounds.require_time(dt, "discrete", "min_contraction")
    design = common_decay_design([ModeBlock(A, C)], "discrete", options)
    return design.single()


@dataclass(frozen=True)
class CommonDecayDesign:
    """Gains of several mode blocks sharing one Lyapunov matrix P (compressed to each block's subspace)."""

    time: str
    P: np.ndarray
    gains: tuple[np.ndarray, ...]
    rate_per_s: float | None
    contraction: float | None
    best_feasible: float
    solves: int
    non_optimal_statuses: tuple[str, ...]
    solve_time_s: float
    options: LmiOptions

    def single(self) -> DecayDesign:
        return DecayDesign(self.time, self.gains[0], self.P, self.rate_per_s, self.contraction,
                           self.best_feasible, self.solves, self.non_optimal_statuses, self.solve_time_s,
                           self.options)


def _blocks_text(opts: LmiOptions) -> str:
    return f"cond(P) <= {opts.cond_max:g}" + (
        f", ||L|| <= {opts.gain_norm_max:g}" if opts.gain_norm_max is not None else "")


def common_decay_design(blocks: list[ModeBlock], time_kind: str, options: LmiOptions | None = None,
                        decoupled: tuple[int, ...] = ()) -> CommonDecayDesign:
    """The fastest rate that one P certifies for every block, with each block's gain.

    Continuous: the largest beta. Discrete: the smallest contraction r, found by bisection on the per-step log
    rate q = -ln r, so that tolerance and backoff are relative to the decay rate. The best value is backed off
    (:class:`LmiOptions`), re-solved as optimal, and re-checked in numpy for every block. ``decoupled``
    coordinates get no cross terms in P (``P[i, j] = 0`` for i decoupled, j not): a reset that zeroes them is
    then non-expansive in the P-norm.
    """
    opts = options or LmiOptions()
    t0 = time.perf_counter()
    prob = _DecayProblem(blocks, time_kind, opts, decoupled=decoupled)
    as_param = (lambda q: q) if time_kind == "continuous" else (lambda q: float(np.exp(-2.0 * q)))
    if not prob.feasible(as_param(0.0)):
        raise SynthesisError(
            f"no gain makes the error dynamics {'stable' if time_kind == 'continuous' else 'a contraction'} "
            f"within {_blocks_text(opts)} (solver status: {prob.statuses[-1]}); is every block detectable?"
        )
    hi = max(1.0, max(float(np.linalg.norm(b.A, 2)) for b in blocks)) if time_kind == "continuous" else 1.0
    limit = 1e9 if time_kind == "continuous" else 30.0
    while hi < limit and prob.feasible(as_param(hi)):
        hi *= 4.0
    if hi >= limit:
        raise SynthesisError(f"decay rate unbounded within {_blocks_text(opts)}: add a gain bound")
    view = _Reparametrised(prob, as_param)
    best = _bisect(view, 0.0, hi, True, opts.bisection_rel_tol, opts.max_iterations) or 0.0
    # re-solve at the backed-off rate for the least gain; when that is not reported optimal, retry as a pure
    # feasibility problem, then with a larger backoff (never taking a non-optimal status)
    smallest_gain = _DecayProblem(blocks, time_kind, opts, objective=True, decoupled=decoupled)
    final = None
    for backoff in (opts.backoff, 2 * opts.backoff, 5 * opts.backoff, 10 * opts.backoff):
        target = as_param(best * (1.0 - 0.5 * backoff))
        for candidate in (smallest_gain, prob):
            if candidate.feasible(target):
                final = candidate
                break
        if final is not None:
            break
    if final is None:
        raise SynthesisError(
            f"the backed-off rate was not re-solved as optimal (statuses {', '.join(smallest_gain.statuses)})")
    q_cert = best * (1.0 - backoff)
    P, gains = final.solution()
    _recheck_blocks(blocks, P, gains, time_kind, q_cert, opts)
    rate = q_cert if time_kind == "continuous" else None
    contraction = None if time_kind == "continuous" else float(np.exp(-q_cert))
    best_value = best if time_kind == "continuous" else float(np.exp(-best))
    return CommonDecayDesign(time_kind, P, tuple(gains), rate, contraction, best_value,
                             len(prob.statuses) + len(smallest_gain.statuses), _non_optimal(prob, smallest_gain),
                             time.perf_counter() - t0, opts)


def decay_design_at(blocks: list[ModeBlock], time_kind: str, rate: float, options: LmiOptions | None = None,
                    decoupled: tuple[int, ...] = ()) -> CommonDecayDesign:
    """The least-gain solution that certifies a given rate (continuous beta, or discrete per-step log rate
    -ln r = beta T_s passed as ``rate``): one solve, no bisection, then the numpy re-check."""
    opts = options or LmiOptions()
    t0 = time.perf_counter()
    as_param = (lambda q: q) if time_kind == "continuous" else (lambda q: float(np.exp(-2.0 * q)))
    prob = _DecayProblem(blocks, time_kind, opts, objective=True, decoupled=decoupled)
    solve_at = rate * (1.0 + 0.5 * opts.backoff)  # solve a little faster than certified: room for the re-check
    if not (prob.feasible(as_param(solve_at)) or prob.feasible(as_param(rate * (1.0 + 0.1 * opts.backoff)))):
        raise SynthesisError(
            f"rate {rate:g} not achievable within {_blocks_text(opts)} (solver status: {prob.statuses[-1]})")
    P, gains = prob.solution()
    _recheck_blocks(blocks, P, gains, time_kind, rate, opts)
    return CommonDecayDesign(time_kind, P, tuple(gains), rate if time_kind == "continuous" else None,
                             None if time_kind == "continuous" else float(np.exp(-rate)),
                             rate if time_kind == "continuous" else float(np.exp(-rate)), len(prob.statuses),
                             _non_optimal(prob), time.perf_counter() - t0, opts)


class _Reparametrised:
    """The problem seen as a function of the rate q (feasible for small q)."""

    def __init__(self, problem: _DecayProblem, as_param):
        self.problem = problem
        self.as_param = as_param
        self.statuses = problem.statuses

    def feasible(self, q: float) -> bool:
        return self.problem.feasible(self.as_param(q))


def _recheck_blocks(blocks: list[ModeBlock], P: np.ndarray, gains: list[np.ndarray], time_kind: str, q: float,
                    opts: LmiOptions) -> None:
    """The numpy re-check of every block at the certified rate q (continuous beta, discrete -ln r)."""
    for block, G in zip(blocks, gains, strict=True):
        Po = P if block.W is None else block.W.T @ P @ block.W
        if time_kind == "continuous":
            _check_decay(block.A, block.C, G, Po, q, opts)
        else:
            _check_contraction(block.A, block.C, G, Po, float(np.exp(-q)), opts)


def _non_optimal(*problems: _DecayProblem) -> tuple[str, ...]:
    return tuple(s for p in problems for s in p.statuses if s not in (cp.OPTIMAL, cp.INFEASIBLE))


def _check_decay(A, C, L, P, rate, opts: LmiOptions) -> None:
    res = bounds.continuous_decay_lmi_max_eig(A, C, L, P, rate)
    if res > -opts.check_margin * np.linalg.norm(P, 2):
        raise SynthesisError(f"numpy re-check of the decay LMI failed: lambda_max = {res:.3e} at beta = {rate:g}")
    if np.min(np.linalg.eigvalsh(P)) <= 0:
        raise SynthesisError("numpy re-check: P is not positive definite")


def _check_contraction(A, C, L, P, r, opts: LmiOptions) -> None:
    res = bounds.discrete_contraction_lmi_max_eig(A, C, L, P, r)
    if res > -opts.check_margin * np.linalg.norm(P, 2):
        raise SynthesisError(f"numpy re-check of the contraction LMI failed: lambda_max = {res:.3e} at r = {r:g}")
    if np.min(np.linalg.eigvalsh(P)) <= 0:
        raise SynthesisError("numpy re-check: P is not positive definite")
