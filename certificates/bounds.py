"""The bound formulas of the certificates (docs/design.md §5), as pure numpy functions of stored matrices.

Synthesis evaluates them to build certificate records; ``hybridcert check`` evaluates them again from the
matrices stored in the records, with no solver. Norms are Euclidean in the declared scaled coordinates;
``||v||_P = sqrt(v^T P v)``.

Error dynamics of a generator (or of the continuous-state observer) in mode ``i`` while the plant is in mode ``j``:

.. math::

    \\dot e = (A_i - L_i C) e + M_{ij} x + N_{ij} u - L_i n + F_i d

with ``M_ij, N_ij`` the model mismatch (zero when ``i = j``), ``n`` the sensor noise and ``d`` the load rate.

The functions an engineer calls on a pair ``(A, C)`` (:func:`certified_rate_continuous`,
:func:`certified_contraction_discrete`, :func:`detection_delay_bound`, :func:`dwell_time_certificate`, and the
LMI residuals) take the matrices or a ``control.StateSpace`` in their place, python-control style: ``f(A, C, L, P)``
or ``f(sys, L, P)``; :func:`state_space_matrices` reads either form and :func:`as_matrix` validates every matrix
argument, naming the bad one. python-control is never imported here: an object is a state-space system only if
``control`` is already loaded and it is a ``control.StateSpace``.
"""

from __future__ import annotations

import math
import sys as _sys
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from hybridcert.base import HybridcertInputError

# ---------------------------------------------------------------------------------------------- input validation


class MatrixInputError(HybridcertInputError):
    """A matrix argument that cannot be used (missing, not real, wrong shape, non-finite); the message names it."""


def as_matrix(M: Any, name: str, *, rows: int | None = None, cols: int | None = None, square: bool = False,
              error: type[MatrixInputError] = MatrixInputError) -> np.ndarray:
    """The validator of every matrix argument: ``M`` as a new 2-D float array, or one error line naming it.

    Parameters
    ----------
    M : array_like
        The matrix (a nested sequence or an array; 1-D input is refused, not guessed to be a row or a column).
    name : str
        Its name in the message, e.g. ``"A"`` or ``"sys.C"``: the message starts with ``"<name>: "``.
    rows, cols : int, optional
        The required number of rows and columns.
    square : bool, default False
        Require a non-empty square matrix.
    error : type, default MatrixInputError
        The :class:`MatrixInputError` subclass to raise.

    Returns
    -------
    numpy.ndarray
        A float64 copy of ``M``.

    Raises
    ------
    MatrixInputError
        Of type ``error``: ``M`` is None, not real, not 2-D, of the wrong shape, or has a non-finite entry.
    """
    if M is None:
        raise error(f"{name}: missing")
    _refuse_other_systems(M, name, error)
    try:
        X = np.array(M, dtype=float)
    except (TypeError, ValueError):
        raise error(f"{name}: not a real matrix") from None
    if X.ndim != 2:
        raise error(f"{name}: expected a 2-D matrix, got shape {X.shape}")
    if square and (X.shape[0] != X.shape[1] or X.shape[0] == 0):
        raise error(f"{name}: expected a non-empty square matrix, got shape {X.shape}")
    if rows is not None and X.shape[0] != rows:
        raise error(f"{name}: expected {rows} rows, got shape {X.shape}")
    if cols is not None and X.shape[1] != cols:
        raise error(f"{name}: expected {cols} columns, got shape {X.shape}")
    if not np.all(np.isfinite(X)):
        raise error(f"{name}: has non-finite entries")
    return X


def _control_module() -> Any:
    """python-control if it is already imported (a StateSpace cannot exist otherwise), else None."""
    return _sys.modules.get("control")


def is_state_space(obj: Any) -> bool:
    """Whether ``obj`` is a ``control.StateSpace`` (False whenever python-control is not imported).

    Parameters
    ----------
    obj : object
        Anything.

    Returns
    -------
    bool
    """
    control = _control_module()
    return control is not None and isinstance(obj, control.StateSpace)


def _refuse_other_systems(obj: Any, name: str, error: type[MatrixInputError]) -> None:
    control = _control_module()
    if control is not None and isinstance(obj, control.LTI) and not isinstance(obj, control.StateSpace):
        raise error(f"{name}: a {type(obj).__name__}, not a matrix or a control.StateSpace (convert it with "
                    "control.ss)")


def state_space_matrices(A: Any, C: Any = None, *rest: Any, prefix: str = "",
                         error: type[MatrixInputError] = MatrixInputError
                         ) -> tuple[np.ndarray, np.ndarray, tuple[Any, ...], float | bool | None]:
    """Read the python-control calling forms ``f(A, C, *rest)`` and ``f(sys, *rest)`` into validated matrices.

    With a ``control.StateSpace`` in the place of ``A``, its ``A`` and ``C`` are used and the arguments after it
    move up by one place: the slot ``C`` holds the first of ``rest``. Exactly one of ``C, *rest`` must then be
    None (the one the system freed), whichever form (positional or keyword) the caller used; it is dropped.

    Parameters
    ----------
    A : (n, n) array_like or control.StateSpace
        State matrix, or the system.
    C : (p, n) array_like, optional
        Output matrix (with a system: the first further argument).
    *rest : object
        The further arguments of the calling function, in its order; returned unchanged (shifted for a system).
    prefix : str, default ""
        Put before the matrix names in messages (e.g. ``"modes[1]."``).
    error : type, default MatrixInputError
        The :class:`MatrixInputError` subclass to raise.

    Returns
    -------
    A : (n, n) numpy.ndarray
        The state matrix (a validated float copy).
    C : (p, n) numpy.ndarray
        The output matrix.
    rest : tuple
        The further arguments.
    dt : float, bool or None
        The system's sample time as python-control keeps it (0 or None: continuous time; a positive number or
        True: discrete time), or None for plain matrices.

    Raises
    ------
    MatrixInputError
        Of type ``error``, naming the matrix: ``A`` not square, ``C`` missing or with a column count other than n,
        a non-finite entry; or a system given together with ``C``.
    """
    if is_state_space(A):
        given = [C, *rest]
        free = next((k for k, v in enumerate(given) if v is None), None)
        if free is None:
            raise error(f"{prefix}sys: a control.StateSpace holds A and C; pass sys and the further arguments "
                        "(f(sys, L, P)), not sys and C")
        del given[free]
        system = A
        A_m = as_matrix(system.A, f"{prefix}sys.A", square=True, error=error)
        C_m = as_matrix(system.C, f"{prefix}sys.C", cols=A_m.shape[0], error=error)
        return A_m, C_m, tuple(given), system.dt
    A_m = as_matrix(A, f"{prefix}A", square=True, error=error)
    if C is None:
        raise error(f"{prefix}C: missing (pass A and C, or a control.StateSpace)")
    C_m = as_matrix(C, f"{prefix}C", cols=A_m.shape[0], error=error)
    return A_m, C_m, rest, None


def require_time(dt: float | bool | None, time: str, function: str,
                 error: type[MatrixInputError] = MatrixInputError) -> None:
    """Refuse a system of the other time domain (plain matrices, ``dt = None`` here, pass).

    Parameters
    ----------
    dt : float, bool or None
        As returned by :func:`state_space_matrices`.
    time : {"continuous", "discrete"}
        The time domain ``function`` works in.
    function : str
        The caller's name, for the message.
    error : type, default MatrixInputError
        The :class:`MatrixInputError` subclass to raise.

    Raises
    ------
    MatrixInputError
        ``dt`` belongs to the other time domain.
    """
    if dt is None:
        return
    discrete = _is_discrete(dt)
    if time == "continuous" and discrete:
        raise error(f"sys: a discrete-time system (dt = {dt}); {function} works in continuous time")
    if time == "discrete" and not discrete:
        raise error(f"sys: a continuous-time system; {function} works in discrete time")


def _is_discrete(dt: float | bool | None) -> bool:
    return dt is True or (dt is not None and dt is not False and float(dt) > 0)


def _time_and_sample(dt: float | bool | None, sample_time_s: float | None, error: type[MatrixInputError]
                     ) -> tuple[str, float | None]:
    """("continuous", None) or ("discrete", T_s) from a system's dt and/or an explicit sample time."""
    if sample_time_s is not None:
        sample_time_s = _positive("sample_time_s", sample_time_s, error)
    if dt is None or not _is_discrete(dt):
        if dt is not None and sample_time_s is not None:
            raise error("sample_time_s: given for a continuous-time system")
        return ("continuous", None) if sample_time_s is None else ("discrete", sample_time_s)
    if dt is True:
        if sample_time_s is None:
            raise error("sys: a discrete-time system with an unspecified sample time (dt = True): give sample_time_s")
        return "discrete", sample_time_s
    if sample_time_s is not None and abs(sample_time_s - float(dt)) > 1e-12 * float(dt):
        raise error(f"sample_time_s: {sample_time_s:g} s differs from the system's dt = {float(dt):g} s")
    return "discrete", float(dt)


def _positive(name: str, value: Any, error: type[MatrixInputError], *, zero_ok: bool = False) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise error(f"{name}: not a number ({value!r})") from None
    if not (math.isfinite(x) and (x >= 0.0 if zero_ok else x > 0.0)):
        raise error(f"{name}: must be a finite number {'>=' if zero_ok else '>'} 0 (got {value!r})")
    return x


def _gain_and_lyapunov(A: np.ndarray, C: np.ndarray, L: Any, P: Any, error: type[MatrixInputError],
                       prefix: str = "") -> tuple[np.ndarray, np.ndarray]:
    n, p = A.shape[0], C.shape[0]
    return (as_matrix(L, f"{prefix}L", rows=n, cols=p, error=error),
            as_matrix(P, f"{prefix}P", rows=n, cols=n, error=error))


# ---------------------------------------------------------------------------------------------- matrix helpers


def sym(M: np.ndarray) -> np.ndarray:
    """The symmetric part ``(M + M^T) / 2``."""
    return 0.5 * (M + M.T)


def sqrtm_psd(P: np.ndarray) -> np.ndarray:
    """Symmetric square root of a positive-definite matrix (eigendecomposition)."""
    w, V = np.linalg.eigh(sym(P))
    if np.min(w) <= 0:
        raise ValueError("P is not positive definite")
    return (V * np.sqrt(w)) @ V.T


def inv_sqrtm_psd(P: np.ndarray) -> np.ndarray:
    """``P^-1/2`` of a positive-definite matrix (eigendecomposition)."""
    w, V = np.linalg.eigh(sym(P))
    if np.min(w) <= 0:
        raise ValueError("P is not positive definite")
    return (V / np.sqrt(w)) @ V.T


def spectral_norm(M: np.ndarray) -> float:
    """The largest singular value (0 for an empty matrix)."""
    return float(np.linalg.norm(M, 2)) if M.size else 0.0


def spectral_norms(Ms: np.ndarray) -> np.ndarray:
    """:func:`spectral_norm` of each matrix of a stack ``(k, m, n)``, by one batched singular value decomposition
    (each value that of the matrix alone: LAPACK runs on every matrix as it would on it alone)."""
    Ms = np.asarray(Ms, dtype=float)
    if Ms.shape[0] == 0:
        return np.zeros(0)
    if Ms[0].size == 0:
        return np.zeros(Ms.shape[0])
    return np.linalg.svd(Ms, compute_uv=False).max(axis=-1)


_PADE = {
    3: (120.0, 60.0, 12.0, 1.0),
    5: (30240.0, 15120.0, 3360.0, 420.0, 30.0, 1.0),
    7: (17297280.0, 8648640.0, 1995840.0, 277200.0, 25200.0, 1512.0, 56.0, 1.0),
    9: (17643225600.0, 8821612800.0, 2075673600.0, 302702400.0, 30270240.0, 2162160.0, 110880.0, 3960.0, 90.0,
        1.0),
    13: (64764752532480000.0, 32382376266240000.0, 7771770303897600.0, 1187353796428800.0, 129060195264000.0,
         10559470521600.0, 670442572800.0, 33522128640.0, 1323241920.0, 40840800.0, 960960.0, 16380.0, 182.0, 1.0),
}
"""The coefficients of the diagonal Pade approximants of exp of degree 3, 5, 7, 9 and 13."""

_PADE_THETA = ((3, 1.495585217958292e-2), (5, 2.539398330063230e-1), (7, 9.504178996162932e-1),
               (9, 2.097847961257068e0))
_THETA_13 = 5.371920351148152e0
"""The largest 1-norms for which each approximant is accurate to double precision (Higham 2005, Table 2.3)."""


def expm(A: np.ndarray) -> np.ndarray:
    """The matrix exponential, by scaling and squaring with a diagonal Pade approximant (numpy only).

    Higham's algorithm (SIAM J. Matrix Anal. Appl. 26 (2005) 1179-1193, Algorithm 2.3): the lowest degree
    ``m`` in 3, 5, 7, 9 whose bound ``theta_m`` the 1-norm stays within, else degree 13 on ``A / 2^s`` with
    ``||A / 2^s||_1 <= theta_13``, then ``s`` squarings. Backward error at most the unit roundoff in exact
    arithmetic; it agrees with ``scipy.linalg.expm`` to about 1e-15 relative on the models and closed loops here.

    Parameters
    ----------
    A : (n, n) or (k, n, n) array_like
        A real square matrix, or a stack of them (each exponentiated on its own).

    Returns
    -------
    numpy.ndarray
        Of the shape of ``A``.
    """
    A = np.asarray(A, dtype=float)
    if A.ndim > 2:
        return np.stack([expm(M) for M in A.reshape(-1, *A.shape[-2:])]).reshape(A.shape) if A.size else A.copy()
    n = A.shape[0]
    eye = np.eye(n)
    if n == 0:
        return eye
    norm = float(np.linalg.norm(A, 1))
    if not math.isfinite(norm):
        raise ValueError("expm: the matrix has a non-finite entry")
    for m, theta in _PADE_THETA:
        if norm <= theta:
            b = _PADE[m]
            A2 = A @ A
            power = eye
            U = b[1] * eye
            V = b[0] * eye
            for k in range(1, (m + 1) // 2):
                power = power @ A2
                U = U + b[2 * k + 1] * power
                V = V + b[2 * k] * power
            U = A @ U
            return np.linalg.solve(V - U, V + U)
    s = max(0, math.ceil(math.log2(norm / _THETA_13)))
    A = A / 2.0**s
    b = _PADE[13]
    A2 = A @ A
    A4 = A2 @ A2
    A6 = A2 @ A4
    U = A @ (A6 @ (b[13] * A6 + b[11] * A4 + b[9] * A2) + b[7] * A6 + b[5] * A4 + b[3] * A2 + b[1] * eye)
    V = A6 @ (b[12] * A6 + b[10] * A4 + b[8] * A2) + b[6] * A6 + b[4] * A4 + b[2] * A2 + b[0] * eye
    R = np.linalg.solve(V - U, V + U)
    for _ in range(s):
        R = R @ R
    return R


def condition_number(P: np.ndarray) -> float:
    """``lambda_max(P) / lambda_min(P)`` of a symmetric positive-definite matrix."""
    w = np.linalg.eigvalsh(sym(P))
    return float(w[-1] / w[0])


# ---------------------------------------------------------------------------------------------- decay


def continuous_decay_lmi_max_eig(A: Any, C: Any = None, L: Any = None, P: Any = None,
                                 rate_per_s: float | None = None) -> float:
    """The residual of the continuous-time decay LMI: ``lambda_max((A - LC)^T P + P (A - LC) + 2 beta P)``.

    The decay certificate holds at ``beta`` when this is <= 0. Called as ``f(A, C, L, P, rate_per_s)`` or
    ``f(sys, L, P, rate_per_s)``.

    Parameters
    ----------
    A : (n, n) array_like or control.StateSpace
        State matrix of the error dynamics' model, or a continuous-time system holding A and C.
    C : (p, n) array_like
        Output matrix.
    L : (n, p) array_like
        Observer gain.
    P : (n, n) array_like
        Lyapunov matrix (symmetric positive definite).
    rate_per_s : float
        The decay rate beta [1/s] to test.

    Returns
    -------
    float
        The largest eigenvalue, in the units of ``P`` per second.

    Raises
    ------
    MatrixInputError
        A matrix is missing, has the wrong shape or a non-finite entry (the message names it), or the system is
        discrete-time.
    """
    A, C, (L, P, rate_per_s), dt = state_space_matrices(A, C, L, P, rate_per_s)
    require_time(dt, "continuous", "continuous_decay_lmi_max_eig")
    L, P = _gain_and_lyapunov(A, C, L, P, MatrixInputError)
    beta = float(rate_per_s) if rate_per_s is not None else _missing("rate_per_s")
    Acl = A - L @ C
    return float(np.max(np.linalg.eigvalsh(sym(Acl.T @ P + P @ Acl + 2.0 * beta * P))))


def discrete_contraction_lmi_max_eig(A: Any, C: Any = None, L: Any = None, P: Any = None,
                                     contraction: float | None = None) -> float:
    """The residual of the discrete-time contraction LMI: ``lambda_max((A - LC)^T P (A - LC) - r^2 P)``.

    The contraction certificate holds at ``r`` when this is <= 0. Called as ``f(A, C, L, P, contraction)`` or
    ``f(sys, L, P, contraction)``.

    Parameters
    ----------
    A : (n, n) array_like or control.StateSpace
        State matrix (per sample), or a discrete-time system holding A and C.
    C : (p, n) array_like
        Output matrix.
    L : (n, p) array_like
        Observer gain.
    P : (n, n) array_like
        Lyapunov matrix (symmetric positive definite).
    contraction : float
        The contraction factor r per sample (dimensionless) to test.

    Returns
    -------
    float
        The largest eigenvalue, in the units of ``P``.

    Raises
    ------
    MatrixInputError
        A matrix is missing, has the wrong shape or a non-finite entry (the message names it), or the system is
        continuous-time.
    """
    A, C, (L, P, contraction), dt = state_space_matrices(A, C, L, P, contraction)
    require_time(dt, "discrete", "discrete_contraction_lmi_max_eig")
    L, P = _gain_and_lyapunov(A, C, L, P, MatrixInputError)
    r = float(contraction) if contraction is not None else _missing("contraction")
    Acl = A - L @ C
    return float(np.max(np.linalg.eigvalsh(sym(Acl.T @ P @ Acl - r**2 * P))))


def _missing(name: str) -> float:
    raise MatrixInputError(f"{name}: missing")


def certified_rate_continuous(A: Any, C: Any = None, L: Any = None, P: Any = None) -> float:
    """The decay certificate in continuous time: the best rate beta that P certifies for ``A - LC``.

    .. math::

        \\beta = -\\tfrac12 \\lambda_{\\max}\\big(P^{-1/2} ((A - LC)^T P + P (A - LC)) P^{-1/2}\\big),

    the largest beta with :math:`(A - LC)^T P + P (A - LC) \\preceq -2 \\beta P`, so that
    :math:`\\|e(t)\\|_P \\le e^{-\\beta t} \\|e(0)\\|_P` for :math:`\\dot e = (A - LC) e`. Called as
    ``f(A, C, L, P)`` or ``f(sys, L, P)``.

    Parameters
    ----------
    A : (n, n) array_like or control.StateSpace
        State matrix [1/s] in the coordinates P is stated in, or a continuous-time system holding A and C.
    C : (p, n) array_like
        Output matrix.
    L : (n, p) array_like
        Observer gain [1/s].
    P : (n, n) array_like
        Lyapunov matrix (symmetric positive definite).

    Returns
    -------
    float
        beta [1/s]; negative when P certifies no decay.

    Raises
    ------
    MatrixInputError
        A matrix is missing, has the wrong shape or a non-finite entry (the message names it), or the system is
        discrete-time.
    ValueError
        P is not positive definite.
    """
    A, C, (L, P), dt = state_space_matrices(A, C, L, P)
    require_time(dt, "continuous", "certified_rate_continuous")
    L, P = _gain_and_lyapunov(A, C, L, P, MatrixInputError)
    Acl = A - L @ C
    R = inv_sqrtm_psd(P)
    return float(-0.5 * np.max(np.linalg.eigvalsh(sym(R @ (Acl.T @ P + P @ Acl) @ R))))


def certified_contraction_discrete(A: Any, C: Any = None, L: Any = None, P: Any = None) -> float:
    """The decay certificate in discrete time: the contraction factor r that P certifies for ``A - LC``.

    :math:`r = \\|P^{1/2} (A - LC) P^{-1/2}\\|_2`, the smallest r with :math:`(A - LC)^T P (A - LC) \\preceq r^2 P`,
    so that :math:`\\|e_k\\|_P \\le r^k \\|e_0\\|_P` for :math:`e_{k+1} = (A - LC) e_k`. Called as ``f(A, C, L, P)``
    or ``f(sys, L, P)``.

    Parameters
    ----------
    A : (n, n) array_like or control.StateSpace
        State matrix per sample, or a discrete-time system holding A and C.
    C : (p, n) array_like
        Output matrix.
    L : (n, p) array_like
        Observer gain (per sample).
    P : (n, n) array_like
        Lyapunov matrix (symmetric positive definite).

    Returns
    -------
    float
        r, per sample (dimensionless); below 1 when P certifies a contraction.

    Raises
    ------
    MatrixInputError
        A matrix is missing, has the wrong shape or a non-finite entry (the message names it), or the system is
        continuous-time.
    ValueError
        P is not positive definite.
    """
    A, C, (L, P), dt = state_space_matrices(A, C, L, P)
    require_time(dt, "discrete", "certified_contraction_discrete")
    L, P = _gain_and_lyapunov(A, C, L, P, MatrixInputError)
    S, R = sqrtm_psd(P), inv_sqrtm_psd(P)
    return spectral_norm(S @ (A - L @ C) @ R)


def overshoot_constant(C: np.ndarray, P: np.ndarray) -> float:
    """The bound constant M = ||C P^-1/2|| ||P^1/2|| (docs/design.md §5): ||C e(t)|| <= M e^(-beta t) ||e(0)||."""
    return spectral_norm(C @ inv_sqrtm_psd(P)) * spectral_norm(sqrtm_psd(P))


def output_gain(C: np.ndarray, P: np.ndarray) -> float:
    """||C P^-1/2||: ||C e|| <= ||C P^-1/2|| ||e||_P."""
    return spectral_norm(C @ inv_sqrtm_psd(P))


# ---------------------------------------------------------------------------------------------- forcing bounds


def box_forcing_P_norm(P: np.ndarray, M: np.ndarray, box: np.ndarray) -> float:
    """sup of ||M z||_P over |z_k| <= box_k, bounded by the triangle inequality over columns."""
    if M.size == 0:
        return 0.0
    S = sqrtm_psd(P)
    cols = np.linalg.norm(S @ M, axis=0)
    return float(np.sum(cols * np.asarray(box, dtype=float)))


def ball_forcing_P_norm(P: np.ndarray, M: np.ndarray, radius: float) -> float:
    """sup of ||M z||_P over ||z|| <= radius."""
    if M.size == 0:
        return 0.0
    return spectral_norm(sqrtm_psd(P) @ M) * float(radius)


def noise_forcing_P_norm(P, L, noise_radius, F, load_rate_bound) -> float:
    """W_P = ||P^1/2 L|| n_bar + ||P^1/2 F|| d_bar: the persistent forcing of an error by noise and load rate."""
    return ball_forcing_P_norm(P, L, noise_radius) + ball_forcing_P_norm(P, F, load_rate_bound)


def mismatch_forcing_P_norm(P, mismatches: list[dict]) -> float:
    """max over the other modes j of sup ||M_ij x + N_ij u||_P over the envelope boxes of mode j.

    Each item holds ``M`` (n x n_env, already mapped to the envelope coordinates), ``x_box``, ``N``, ``u_box``.
    """
    worst = 0.0
    for m in mismatches:
        v = box_forcing_P_norm(P, np.asarray(m["M"]), np.asarray(m["x_box"])) + box_forcing_P_norm(
            P, np.asarray(m["N"]), np.asarray(m["u_box"])
        )
        worst = max(worst, v)
    return worst


# ---------------------------------------------------------------------------------------------- Prop. 1


def ultimate_factor(time: str, rate_or_contraction: float) -> float:
    """1 / beta (continuous) or 1 / (1 - r) (discrete): ultimate P-norm bound per unit of forcing."""
    if time == "continuous":
        return 1.0 / rate_or_contraction
    return 1.0 / (1.0 - rate_or_contraction)


def decay_factor(time: str, rate_or_contraction: float, delay_s: float, sample_time_s: float | None) -> float:
    """e^(-beta Delta) (continuous) or r^ceil(Delta / T_s) (discrete)."""
    if time == "continuous":
        return math.exp(-rate_or_contraction * delay_s)
    steps = math.ceil(delay_s / sample_time_s - 1e-9)
    return rate_or_contraction**steps


def peak_gain(time: str, A_cl, C, X, P, rate, *, tail_fraction: float = 1e-9, max_terms: int = 100_000) -> float:
    """Bound on sup_t ||C e(t)|| per unit of a forcing X w with ||w(t)|| <= 1, e' = A_cl e + X w (e(0) = 0).

    Discrete time: the l1 norm of the impulse response, sum_m ||C A_cl^m X||, truncated where the Lyapunov tail
    ||C P^-1/2|| ||P^1/2 A_cl^K X|| / (1 - r) falls below ``tail_fraction`` of the sum, and the tail added: an
    exact peak-to-peak bound up to that tail. Continuous time: the Lyapunov form ||C P^-1/2|| ||P^1/2 X|| / beta.
    """
    if X.size == 0 or not np.any(X):
        return 0.0
    g = output_gain(C, P)
    S = sqrtm_psd(P)
    if time == "continuous":
        return g * spectral_norm(S @ X) / rate
    # the terms in batches (one batched SVD each), summed and tested one by one as the series runs
    total, tail, M = 0.0, math.nan, np.array(X, dtype=float)
    done = 0
    batch = 32
    while done < max_terms:
        k = min(batch, max_terms - done)
        powers = [M]
        for _ in range(k):
            powers.append(A_cl @ powers[-1])
        stack = np.stack(powers)
        outputs = spectral_norms(C @ stack[:-1])
        tails = spectral_norms(S @ stack[1:])
        for out, nxt in zip(outputs.tolist(), tails.tolist(), strict=True):
            total += out
            tail = g * nxt / (1.0 - rate)
            if tail <= tail_fraction * total:
                return total + tail
        M = stack[-1]
        done += k
        batch = min(4 * batch, 4096)
    return total + tail


def residual_noise_floor(time, A_cl, C, L, F, P, rate, noise_radius, load_rate_bound) -> float:
    """Bound on ||delta|| = ||C e + n|| in the right mode under noise and load rate alone:

    n_bar (1 + peak(L)) + d_bar peak(F), with :func:`peak_gain`.
    """
    return (noise_radius * (1.0 + peak_gain(time, A_cl, C, L, P, rate))
            + load_rate_bound * peak_gain(time, A_cl, C, F, P, rate))


def detection_delay_lhs(C, P, Z0_P, floor, time, rate, delay_s, sample_time_s) -> float:
    """Bound on ||delta_i(t)|| for t >= t0 + Delta after the plant enters mode i (superposition):

    ||C P^-1/2|| decay(Delta) Z0_P + noise floor, Z0_P bounding ||e(t0)||_P.
    """
    return output_gain(C, P) * decay_factor(time, rate, delay_s, sample_time_s) * Z0_P + floor


def shortest_certified_delay(C, P, Z0_P, floor, time, rate, sigma, sample_time_s) -> float:
    """Smallest Delta for which :func:`detection_delay_lhs` <= sigma (inf if none)."""
    room = (sigma - floor) / output_gain(C, P)
    if room <= 0:
        return math.inf
    if Z0_P <= room:
        return 0.0
    if time == "continuous":
        return math.log(Z0_P / room) / rate
    if rate <= 0:
        return sample_time_s
    return math.ceil(math.log(room / Z0_P) / math.log(rate) - 1e-12) * sample_time_s


def detection_delay_bound(A: Any, C: Any = None, L: Any = None, P: Any = None, *, sigma: float,
                          initial_error: float, noise_radius: float = 0.0, F: Any = None,
                          load_rate_bound: float = 0.0, sample_time_s: float | None = None) -> float:
    """The detection-delay bound (Prop. 1): the shortest delay after which a deviation generator's residual is
    certified to stay below its threshold sigma in its own mode.

    For the generator ``e' = (A - LC) e - L n + F d`` (continuous time) or ``e+ = (A - LC) e - L n + F d``
    (discrete time, sample time ``T_s``) with ``||e(t0)|| <= initial_error``, ``||n|| <= noise_radius`` and
    ``|d| <= load_rate_bound``, the residual ``delta = C e + n`` obeys (:func:`detection_delay_lhs`)

    .. math::

        \\|\\delta(t_0 + \\Delta)\\| \\le \\|C P^{-1/2}\\| \\, d(\\Delta) \\, \\|P^{1/2}\\| e_0 + \\text{floor},

    ``d(Delta) = e^(-beta Delta)`` or ``r^ceil(Delta / T_s)`` with the rate P certifies
    (:func:`certified_rate_continuous`, :func:`certified_contraction_discrete`) and the noise floor of
    :func:`residual_noise_floor`. The function returns the least Delta that brings the bound to sigma. Called as
    ``f(A, C, L, P, ...)`` or ``f(sys, L, P, ...)``; a discrete-time system gives the sample time.

    Parameters
    ----------
    A : (n, n) array_like or control.StateSpace
        State matrix (continuous time [1/s], or per sample), or a system holding A and C (its ``dt`` decides the
        time domain).
    C : (p, n) array_like
        Output matrix.
    L : (n, p) array_like
        The generator's gain.
    P : (n, n) array_like
        Lyapunov matrix (symmetric positive definite) certifying the decay of ``A - LC``.
    sigma : float
        The residual threshold, in the output's units (> 0).
    initial_error : float
        Bound on the Euclidean norm of the error at the entry into the mode, ``||e(t0)||``, in the state's units.
    noise_radius : float, default 0.0
        Bound on the Euclidean norm of the sensor noise, in the output's units.
    F : (n, 1) array_like, optional
        The load rate's input column (per unit of d); default: no load-rate input.
    load_rate_bound : float, default 0.0
        Bound on ``|d|``, the load rate [N m/s in the gain file's coordinates].
    sample_time_s : float, optional
        Sample time [s]: with plain matrices it makes the model discrete-time; with a system it must equal
        ``sys.dt`` (or supply it for ``dt = True``).

    Returns
    -------
    float
        Delta [s]: 0.0 if the bound holds from the entry on; ``inf`` when no delay is certified (P certifies no
        decay, or the noise floor alone reaches sigma). Discrete time: a whole number of samples.

    Raises
    ------
    MatrixInputError
        A matrix is missing, has the wrong shape or a non-finite entry (the message names it), or a number is out
        of range.
    ValueError
        P is not positive definite.
    """
    err = MatrixInputError
    A, C, (L, P), dt = state_space_matrices(A, C, L, P)
    L, P = _gain_and_lyapunov(A, C, L, P, err)
    time, Ts = _time_and_sample(dt, sample_time_s, err)
    sigma = _positive("sigma", sigma, err)
    e0 = _positive("initial_error", initial_error, err, zero_ok=True)
    n_bar = _positive("noise_radius", noise_radius, err, zero_ok=True)
    d_bar = _positive("load_rate_bound", load_rate_bound, err, zero_ok=True)
    n = A.shape[0]
    F = np.zeros((n, 1)) if F is None else as_matrix(F, "F", rows=n, error=err)
    if time == "continuous":
        rate = certified_rate_continuous(A, C, L, P)
        if not rate > 0.0:
            return math.inf
    else:
        rate = certified_contraction_discrete(A, C, L, P)
        if not rate < 1.0:
            return math.inf
    floor = residual_noise_floor(time, A - L @ C, C, L, F, P, rate, n_bar, d_bar)
    Z0_P = spectral_norm(sqrtm_psd(P)) * e0
    return float(shortest_certified_delay(C, P, Z0_P, floor, time, rate, sigma, Ts))


# ---------------------------------------------------------------------------------------------- the paper's form


def paper_bound_constant(A_cl: np.ndarray, *, defective_cond: float = 1e10) -> float | None:
    """n k(A_cl) of Eq. (18), with k the condition number of the eigenvector basis; None if defective."""
    _, V = np.linalg.eig(A_cl)
    k = np.linalg.cond(V)
    if not np.isfinite(k) or k > defective_cond:
        return None
    return float(A_cl.shape[0] * k)


def paper_shortest_delay(A_cl, C, Z0, sigma) -> float | None:
    """Eq. (14) solved for Delta: log(n ||C|| k(A_cl) Z0 / sigma) / (-alpha(A_cl))."""
    nk = paper_bound_constant(A_cl)
    alpha = float(np.max(np.linalg.eigvals(A_cl).real))
    if nk is None or alpha >= 0:
        return None
    return max(0.0, math.log(nk * spectral_norm(C) * Z0 / sigma) / (-alpha))


# ---------------------------------------------------------------------------------------------- dwell time


def switching_gain_mu(Ps: list[np.ndarray], resets: list[tuple[int, int, np.ndarray]]) -> float:
    """mu = max over switches (j -> i, reset R) of lambda_max(P_j^-1/2 R^T P_i R P_j^-1/2); >= 1 for R = I, i = j.

    ``resets`` lists (i, j, R): the observer switches from mode j (Lyapunov matrix P_j) to i with e+ = R e.
    """
    mu = 1.0
    for i, j, R in resets:
        Rj = inv_sqrtm_psd(Ps[j])
        mu = max(mu, float(np.max(np.linalg.eigvalsh(sym(Rj @ R.T @ Ps[i] @ R @ Rj)))))
    return mu


def log_norm_P(A_cl: np.ndarray, P: np.ndarray) -> float:
    """gamma = lambda_max(P^-1/2 (A^T P + P A) P^-1/2) / 2: d/dt ||e||_P <= gamma ||e||_P for e' = A e."""
    R = inv_sqrtm_psd(P)
    return float(0.5 * np.max(np.linalg.eigvalsh(sym(R @ (A_cl.T @ P + P @ A_cl) @ R))))


def window_propagation(time: str, A_cl: np.ndarray, P: np.ndarray, delay_s: float, sample_time_s: float,
                       *, cells: int = 200) -> tuple[float, float]:
    """(growth, forcing): bounds on ||Phi(Delta)||_P and on the integral (sum) of ||Phi(s)||_P over [0, Delta],
    Phi the error propagator of an observer in the wrong mode, ||.||_P the induced P-norm.

    Discrete: exact, sup_{k <= N} ||P^1/2 A^k P^-1/2|| and sum_{k < N} of it. Continuous: ||e^(A s)||_P on a grid
    of ``cells`` cells, each cell's sup bounded by its left end times e^(gamma+ h), gamma the P-log-norm (which
    bounds the growth within a cell), so both numbers are upper bounds.
    """
    S, R = sqrtm_psd(P), inv_sqrtm_psd(P)
    if time == "discrete":
        n_delay = math.ceil(delay_s / sample_time_s - 1e-9)
        M = np.eye(A_cl.shape[0])
        powers = []
        for _ in range(n_delay + 1):
            powers.append(M)
            M = A_cl @ M
        norms = spectral_norms(S @ np.stack(powers) @ R).tolist()
        return max(norms), float(sum(norms[:n_delay]))
    h = delay_s / cells
    step = S @ expm(A_cl * h) @ R  # the propagator over one cell, in the P-frame
    within = math.exp(max(log_norm_P(A_cl, P), 0.0) * h)
    M = np.eye(A_cl.shape[0])
    steps = [M]
    for _ in range(cells):
        M = step @ M
        steps.append(M)
    norms = spectral_norms(np.stack(steps)).tolist()  # ||Phi(k h)||_P, k = 0..cells
    total, peak = 0.0, 0.0
    for left in norms[:cells]:
        peak = max(peak, left * within)
        total += left * within * h
    return max(peak, norms[cells]), total


def worst_window(time: str, closed_loops: list[np.ndarray], P: np.ndarray, delay_s: float, sample_time_s: float,
                 scheduled_contraction: float | None = None) -> tuple[float, float]:
    """(growth, forcing) of :func:`window_propagation`, the worst over ``closed_loops``.

    ``scheduled_contraction``: the closed loops are the vertices of a scheduled gain (discrete time; any blend
    may run in the window, sample by sample), all contractions by r in the P-norm. A product of k blends is then
    bounded by r^k, so the forcing is at most ``sum_{k < N} r^k`` (the growth is at most 1 = the k = 0 term, which
    every vertex's exact growth already contains); the larger of that and the vertices' exact sums is returned.
    """
    windows = [window_propagation(time, A, P, delay_s, sample_time_s) for A in closed_loops]
    growth, forcing = max(w[0] for w in windows), max(w[1] for w in windows)
    if scheduled_contraction is not None:
        if time != "discrete" or not 0.0 <= scheduled_contraction < 1.0:
            raise ValueError("a scheduled gain needs discrete time and a contraction r < 1")
        n_delay = math.ceil(delay_s / sample_time_s - 1e-9)
        forcing = max(forcing, sum(scheduled_contraction**k for k in range(n_delay)))
    return growth, forcing


def right_mode_samples(dwell_s: float, delay_s: float, sample_time_s: float) -> int:
    """Samples of a stay that the discrete dwell-time certificate counts after the identification:
    ``floor(D / T_s) - ceil(Delta / T_s)`` (at least 0)."""
    return max(math.floor(dwell_s / sample_time_s + 1e-9) - math.ceil(delay_s / sample_time_s - 1e-9), 0)


def worst_entry_schedule_terms(P: np.ndarray, schedules: list[tuple[list[np.ndarray], list[np.ndarray]]],
                               steady_closed: list[np.ndarray], noise_radius: float, F: np.ndarray,
                               load_rate_bound: float, steady_noise: float, steady_contraction: float,
                               n_right: int, steady_varies: bool = False) -> tuple[float, float]:
    """The worst over modes of :func:`entry_schedule_terms`; ``schedules[i]`` is mode i's (closed loops, gains on
    the whole space) of its entry schedule, each gain's noise forcing by :func:`noise_forcing_P_norm`."""
    terms = []
    for (closed, gains), steady in zip(schedules, steady_closed, strict=True):
        noise = [noise_forcing_P_norm(P, G, noise_radius, F, load_rate_bound) for G in gains]
        terms.append(entry_schedule_terms(P, closed, steady, noise, steady_noise, steady_contraction, n_right,
                                          steady_varies))
    return max(t[0] for t in terms), max(t[1] for t in terms)


def entry_schedule_terms(P: np.ndarray, entry_closed: list[np.ndarray], steady_closed: np.ndarray,
                         entry_noise: list[float], steady_noise: float, steady_contraction: float,
                         n_right: int, steady_varies: bool = False) -> tuple[float, float]:
    r"""(contract, accumulation) of a stay that starts with a gain schedule (discrete time).

    After an identified switch the observer runs the closed loops ``F_0 .. F_{N-1}`` (``entry_closed``), then
    ``F`` (``steady_closed``, a contraction by ``steady_contraction`` in the P-norm). Over the ``n_right`` samples
    of a stay that the dwell-time certificate counts (``N <= n_right``), the error is multiplied by
    ``Phi = F^(n_right - N) F_{N-1} ... F_0``: ``contract = ||P^1/2 Phi P^-1/2||``. The noise forcing of sample k
    (``entry_noise[k]``, ``steady_noise`` after the schedule, P-norms) reaches the end of the schedule through
    ``F_{N-1} ... F_{k+1}``; then the steady part adds at most ``steady_noise / (1 - r)``:

    .. math::

        a = \sum_{k<N} W_k \|F_{N-1} \cdots F_{k+1}\|_P + W / (1 - r)

    ``steady_varies``: the steady gain is scheduled (any blend of gains sharing the contraction r), so the steady
    part is bounded by ``r^(n_right - N)`` instead of multiplied out: ``contract = r^(n_right - N) ||Phi_N||_P``.
    """
    N = len(entry_closed)
    if N > n_right:
        raise ValueError(f"the entry schedule ({N} samples) is longer than the stay counted ({n_right})")
    if not 0.0 <= steady_contraction < 1.0:
        raise ValueError(f"the steady gain must be a contraction (r = {steady_contraction})")
    Ph, Pih = sqrtm_psd(P), inv_sqrtm_psd(P)
    n = P.shape[0]
    Phi = np.eye(n)
    for F in entry_closed:
        Phi = F @ Phi
    if steady_varies:
        contract = steady_contraction ** (n_right - N) * spectral_norm(Ph @ Phi @ Pih)
    else:
        for _ in range(n_right - N):
            Phi = steady_closed @ Phi
        contract = spectral_norm(Ph @ Phi @ Pih)
    acc = steady_noise / (1.0 - steady_contraction)
    Psi = np.eye(n)
    for k in reversed(range(N)):
        acc += entry_noise[k] * spectral_norm(Ph @ Psi @ Pih)
        Psi = Psi @ entry_closed[k]
    return contract, acc


EXACT_STEADY_SAMPLES_MAX = 6
"""A scheduled steady part of at most this many samples is bounded exactly, by the worst product of vertex closed
loops (2^k products); a longer one by ``r^k`` (:func:`reset_stay_terms`)."""


def impact_reset_map(n: int, i_T_hs: int, i_omega_m: int, i_omega_w: int, *, damping_N_m_s_per_rad: float,
                     gear_ratio: float, S_T_hs: float, S_omega_m: float, S_omega_w: float,
                     shaft_torque: bool) -> np.ndarray:
    r"""The runtime's impact reset as a linear map of the scaled estimate: ``x^+ = R x^`` (discrete family).

    On an entry into contact confirmed by the impact, the runtime sets
    ``T_hs^ := c (omega_m^ / i - omega_w^)`` (twist 0), in scaled coordinates

    .. math::

        \tilde T_{hs}^+ = h \tilde x, \quad h = \frac{c}{S_{T_{hs}}}\Big(\frac{S_{\omega_m}}{i} e_{\omega_m}
        - S_{\omega_w} e_{\omega_w}\Big)^T, \qquad R = I - e_{T_{hs}} e_{T_{hs}}^T + e_{T_{hs}} h

    (``h = 0`` with ``impact_shaft_torque`` off: ``T_hs^ := 0``). On the error ``e = x - x^`` it acts as
    ``e^+ = R e + e_{T_hs} (T_hs - h x)``: the reset map plus a forcing by the true shaft torque less ``c`` times the
    true relative speed, bounded by :func:`impact_forcing_magnitude`.

    Parameters
    ----------
    n : int
        State dimension.
    i_T_hs, i_omega_m, i_omega_w : int
        Indices of T_hs, omega_m and omega_w in the state.
    damping_N_m_s_per_rad, gear_ratio : float
        The runtime constants ``c`` and ``i``.
    S_T_hs, S_omega_m, S_omega_w : float
        The state scales.
    shaft_torque : bool
        The runtime option ``impact_shaft_torque``.

    Returns
    -------
    (n, n) numpy.ndarray
        R.
    """
    R = np.eye(n)
    R[i_T_hs, i_T_hs] = 0.0
    if shaft_torque:
        c_s = float(damping_N_m_s_per_rad) / float(S_T_hs)
        R[i_T_hs, i_omega_m] = c_s * (float(S_omega_m) / float(gear_ratio))
        R[i_T_hs, i_omega_w] = -c_s * float(S_omega_w)
    return R


def impact_forcing_magnitude(*, entry_torque_N_m: float, twist_rate_rad_s: float, damping_N_m_s_per_rad: float,
                             S_T_hs: float, shaft_torque: bool, T_hs_max_N_m: float) -> float:
    """Bound on the scaled forcing ``|T_hs - h x|`` of :func:`impact_reset_map` at the reset (or re-run) sample.

    The reset comes when the impact is identified, at any time, while the plant's ``|T_hs|`` stays within
    ``entry_torque_N_m`` (the window into contact's assumption; the back-dated re-run moves it earlier, at most to
    the sample before the impact, where ``T_hs = 0``): ``|T_hs - c omega_rel| <= entry_torque + c twist_rate``,
    never more than ``T_hs_max + c twist_rate`` (the envelope). With ``impact_shaft_torque`` off (``T_hs^ := 0``)
    the forcing is ``|T_hs| <= min(entry_torque, T_hs_max)``. Scaled by ``S_T_hs``.
    """
    c, w = float(damping_N_m_s_per_rad), float(twist_rate_rad_s)
    torque = min(float(entry_torque_N_m), float(T_hs_max_N_m))
    value = torque + c * w if shaft_torque else torque
    return value / float(S_T_hs)


def reset_stay_terms(P: np.ndarray, R: np.ndarray, direction: np.ndarray, entry_closed: list[np.ndarray],
                     steady_vertices: list[np.ndarray], steady_contraction: float, n_after: int,
                     steady_varies: bool) -> tuple[float, float]:
    r"""(contract, forcing gain) of a stay that starts with a reset ``R`` and lasts ``n_after`` samples.

    The stay's propagator is ``Phi = S_{k} \cdots S_1 F_{N-1} \cdots F_0`` (``entry_closed``, then
    ``k = n_after - N`` steady closed loops ``S_j``), and

    .. math::

        \text{contract} = \sup \|P^{1/2} \Phi R P^{-1/2}\|, \qquad
        \text{forcing} = \sup \|P^{1/2} \Phi\, d\|

    (``d = direction``, the reset's forcing column). Without ``steady_varies`` every ``S_j`` is
    ``steady_vertices[0]`` (exact). With it any blend of the vertices may run on each sample; the P-norm of a
    product is convex in each blended factor, so its supremum is at the vertices: exact over the ``2^k`` vertex
    sequences for ``k <= EXACT_STEADY_SAMPLES_MAX``, else bounded by ``r^k`` times the schedule's part.
    """
    N = len(entry_closed)
    k = n_after - N
    if k < 0:
        raise ValueError(f"the entry schedule ({N} samples) is longer than the stay counted ({n_after})")
    Ph, Pih = sqrtm_psd(P), inv_sqrtm_psd(P)
    Phi = np.eye(P.shape[0])
    for F in entry_closed:
        Phi = F @ Phi
    heads = [Phi]
    if not steady_varies:
        for _ in range(k):
            heads = [steady_vertices[0] @ heads[0]]
        factor = 1.0
    elif k <= EXACT_STEADY_SAMPLES_MAX:
        for _ in range(k):
            heads = [S @ H for H in heads for S in steady_vertices]
        factor = 1.0
    else:
        factor = steady_contraction**k
    contract = factor * max(spectral_norm(Ph @ H @ R @ Pih) for H in heads)
    forcing = factor * max(spectral_norm(Ph @ H @ direction) for H in heads)
    return contract, forcing


def impact_stay_terms(P: np.ndarray, R: np.ndarray, direction: np.ndarray, entry_closed: list[np.ndarray],
                      steady_vertices: list[np.ndarray], steady_contraction: float, n_right: int, backdate: int,
                      steady_varies: bool) -> tuple[float, float]:
    """(contract, forcing gain) of the stay after an impact reset, the worst over the re-run's length.

    The runtime re-runs ``min(b, age)`` samples (``b = impact_backdate_samples``, ``age`` the samples since the
    last identified switch): the reset is applied ``beta`` samples before the confirmation and the stay after it
    lasts ``n_right + beta`` samples, starting with the entry schedule's ``F_0``. Every ``beta`` in ``0..b`` is
    covered: the maximum of :func:`reset_stay_terms` over ``n_after = n_right + beta``.
    """
    terms = [reset_stay_terms(P, R, direction, entry_closed, steady_vertices, steady_contraction, n_right + beta,
                              steady_varies) for beta in range(int(backdate) + 1)]
    return max(t[0] for t in terms), max(t[1] for t in terms)


@dataclass(frozen=True)
class ImpactCycle:
    """The cycle of an entry into contact confirmed by the impact (discrete family), for :func:`dwell_time_bound`.

    Attributes
    ----------
    contract : float
        ``sup ||P^1/2 Phi R_imp P^-1/2||`` over the contact modes (:func:`reset_stay_terms`): the reset, the
        back-dated re-run and the stay after it, as one product.
    noise_sum : float
        The stay's noise sum (:func:`entry_schedule_terms`' accumulation for the same stay).
    forcing_gain : float
        ``sup ||P^1/2 Phi e_T_hs||``: the reset's forcing column carried through the stay, per unit of forcing.
    forcing_magnitude : float
        :func:`impact_forcing_magnitude`.
    reset_gain : float
        ``||P^1/2 e_T_hs||``: the forcing at the reset itself (the bound after the reset).
    mu : float
        :func:`switching_gain_mu` of ``R_imp``.
    """

    contract: float
    noise_sum: float
    forcing_gain: float
    forcing_magnitude: float
    reset_gain: float
    mu: float


def window_forcing_P_norm(P: np.ndarray, directions: np.ndarray, box: np.ndarray, torque: float) -> float:
    """``sup ||w||_P`` of a window's forcing per sample, ``w = D s + b`` with ``|s_j| <= torque`` and ``|b| <= box
    torque`` entrywise (:func:`~hybridcert.certificates.band.window_forcing`): ``torque (sum_j ||P^1/2 d_j|| +
    sum_i box_i ||P^1/2 e_i||)``."""
    Ph = sqrtm_psd(P)
    return float(torque) * (float(np.sum(np.linalg.norm(Ph @ directions, axis=0)))
                            + float(np.asarray(box) @ np.linalg.norm(Ph, axis=0)))


def any_time_windows(P: np.ndarray, vertices: Sequence[np.ndarray], i_T_hs: int,
                     loss: tuple[Sequence[tuple[np.ndarray, np.ndarray]], float],
                     entry: tuple[Sequence[tuple[np.ndarray, np.ndarray]], float]) -> tuple[float, float, float, float]:
    """:func:`dwell_time_bound`'s ``windows = (V_S, V_W, J_W, g1)`` from the per-mode ``(directions, box)`` forcings
    and the torque bound of the window out of contact (``loss``) and into it (``entry``), all scaled."""
    (loss_f, loss_t), (entry_f, entry_t) = loss, entry
    V_S = max(window_forcing_P_norm(P, d, b, loss_t) for d, b in loss_f)
    V_W = max(window_forcing_P_norm(P, d, b, entry_t) for d, b in entry_f)
    J_W = ball_forcing_P_norm(P, np.eye(P.shape[0])[:, [i_T_hs]], entry_t)
    return V_S, V_W, J_W, one_step_growth(P, vertices)


def one_step_growth(P: np.ndarray, vertices: Sequence[np.ndarray]) -> float:
    """``g1 = max_v ||P^1/2 M_v P^-1/2||``: the largest one-step P-norm of the steady closed loops on the whole
    space (:func:`dwell_time_bound`'s windows of any length)."""
    S, R = sqrtm_psd(P), inv_sqrtm_psd(P)
    return float(max(spectral_norms(S @ np.stack(list(vertices)) @ R)))


def dwell_time_bound(*, time: str, rate: float, window_growth: float, window_forcing: float, mu: float,
                     dwell_s: float, delay_s: float, sample_time_s: float, V_P: float, W_P: float, J_P: float,
                     P_inv_sqrt_norm: float, entry: tuple[float, float] | None = None,
                     impact: ImpactCycle | None = None, windows: tuple[float, float, float, float] | None = None
                     ) -> tuple[float, float]:
    r"""(rho, Z) of the dwell-time ultimate bound (docs/design.md §5, the rigorous form of Eqs. 30-35).

    Over one cycle between identified switches the P-norm of the error contracts by ``decay(D - Delta)`` while the
    mode is right, is propagated by the wrong observer for at most Delta (``window_growth`` bounds that
    propagator, ``window_forcing`` its integral: :func:`window_propagation`), jumps by ``J_P`` at the plant's
    switch (the impact), is forced by the mismatch ``V_P`` in the window and by noise ``W_P`` always, and is
    multiplied by sqrt(mu) at the observer's switch. With ``a`` the P-norm of the error just before an observer's
    switch, one cycle (the reset, the stay, the next window) gives

    .. math::

        a_{k+1} \le \rho_c a_k + g (J_P + \sigma_c + K_c) + (V_P + W_P) f, \qquad
        \rho_s = \sqrt\mu\, d(D - \Delta)\, g

    for every kind of switch c: ``sigma_c`` the stay's noise (``W_P u``), and for an entry confirmed by the impact
    (``impact``, discrete family) ``rho_i = g contract_i`` (the reset, the re-run and the stay as one product) and
    ``K_i`` = forcing gain x forcing magnitude (0 otherwise). With ``rho = max_c rho_c < 1``

    .. math::

        Z = \|P^{-1/2}\| \big(\sqrt{\mu^*} \max_c [g (J_P + \sigma_c + K_c) + (V_P + W_P) f] / (1 - \rho)
        + K_0\big)

    bounds the error just after each observer's switch, ``mu* = max(mu, mu_i)`` and ``K_0 = ||P^1/2 e_T_hs||``
    x the forcing magnitude (the impact reset's own forcing; 0 without ``impact``). The window growth g multiplies
    the stay's noise too: it reaches the next switch through the window.

    ``entry``: the ``(contract, accumulation)`` of a gain schedule at the start of each stay
    (:func:`entry_schedule_terms`), replacing ``d(D - Delta)`` and ``W_P u``.

    ``windows`` (discrete family): ``(V_S, V_W, J_W, g1)``, every switch identified at any time (each window
    bounded by a torque instead of Delta; each stay lasting D - Delta after its identification). A stay then ends
    in a window of any length in which the observer's stay goes on. Its steady loops ``M = W M_o W^T`` contract by
    r on their mode's subspace, where they map everything, so ``||M_k ... M_1||_P <= r^(k-1) g1`` with ``g1`` the
    largest one-step P-norm of a steady vertex on the whole space: the window's growth is at most ``G = max(1,
    g1)`` and a forcing ``w`` adds at most ``||w||_P (1 + g1 / (1 - r))`` over any length. The forcing per sample is
    the contact law's torque at the plant's motion out of contact, ``V_S``, or the plant's T_hs into contact,
    ``V_W`` (:func:`window_forcing_P_norm`); the error differs from the window's by the torque on T_hs: the reset
    into the traverse removes it, into contact it adds ``J_W`` (the impact reset replaces T_hs^ instead: its forcing
    ``K_i``). So ``rho = G max(sqrt(mu) d(D - Delta), contract_i)``, and the per-cycle forcing is the largest of a
    contact stay's ``G sigma + V_S (1 + g1 / (1 - r))`` (impact: ``G (sigma_i + K_i)``), and a traverse's ``G sigma +
    V_W (1 + g1 / (1 - r)) + J_W``; g, f, J_P and V_P are not used.
    """
    if time == "continuous":
        contract = math.exp(-rate * (dwell_s - delay_s))
        ultimate = 1.0 / rate
    else:
        contract = rate ** right_mode_samples(dwell_s, delay_s, sample_time_s)
        ultimate = 1.0 / (1.0 - rate)
    stay_noise = W_P * ultimate
    if entry is not None:
        contract, stay_noise = entry
    if windows is not None:
        if time != "discrete" or not 0.0 <= rate < 1.0:
            raise ValueError("windows of any length need discrete time and a contraction r < 1")
        V_S, V_W, J_W, g1 = windows
        G, summed = max(1.0, g1), 1.0 + g1 / (1.0 - rate)
        rho = math.sqrt(mu) * contract * G
        per_cycle = max(G * stay_noise + V_S * summed, G * stay_noise + V_W * summed + J_W)
        mu_star, after_reset = mu, 0.0
        if impact is not None:
            rho = max(rho, G * impact.contract)
            per_cycle = max(per_cycle, G * (impact.noise_sum + impact.forcing_gain * impact.forcing_magnitude)
                            + V_S * summed)
            mu_star = max(mu, impact.mu)
            after_reset = impact.reset_gain * impact.forcing_magnitude
        if rho >= 1.0:
            return rho, math.inf
        return rho, P_inv_sqrt_norm * (math.sqrt(mu_star) * per_cycle / (1.0 - rho) + after_reset)
    rho = math.sqrt(mu) * contract * window_growth
    window = (V_P + W_P) * window_forcing
    per_cycle = window_growth * (J_P + stay_noise) + window
    mu_star, after_reset = mu, 0.0
    if impact is not None:
        rho = max(rho, window_growth * impact.contract)
        per_cycle = max(per_cycle, window_growth * (J_P + impact.noise_sum
                                                    + impact.forcing_gain * impact.forcing_magnitude) + window)
        mu_star = max(mu, impact.mu)
        after_reset = impact.reset_gain * impact.forcing_magnitude
    if rho >= 1.0:
        return rho, math.inf
    return rho, P_inv_sqrt_norm * (math.sqrt(mu_star) * per_cycle / (1.0 - rho) + after_reset)


@dataclass(frozen=True)
class DwellTimeCertificate:
    """What :func:`dwell_time_certificate` certifies for a switched observer with one Lyapunov matrix.

    Attributes
    ----------
    time : {"continuous", "discrete"}
        The time domain.
    rate : float
        The slowest decay that P certifies over the modes: beta [1/s] (continuous time) or the contraction r per
        sample (discrete time, dimensionless).
    mu : float
        The switching gain (>= 1): the largest growth of ``||e||_P^2`` at an observer switch.
    window_growth : float
        Bound on the P-norm growth while the observer runs the wrong mode, for at most the detection delay.
    rho : float
        ``sqrt(mu) d(D - Delta) growth``: the factor by which ``||e||_P`` is certified to shrink over one stay of
        at least the dwell time D (``inf`` when P certifies no decay); the certificate holds when ``rho < 1``.
    dwell_s : float
        The minimum dwell time D [s] it was computed for.
    """

    time: str
    rate: float
    mu: float
    window_growth: float
    rho: float
    dwell_s: float

    @property
    def convergence_rate_per_s(self) -> float:
        """The certified convergence rate ``-ln(rho) / D`` [1/s] (negative or ``-inf`` when ``rho >= 1``)."""
        if self.rho == 0.0:
            return math.inf
        return -math.log(self.rho) / self.dwell_s if math.isfinite(self.rho) else -math.inf

    def certifies(self, convergence_rate_per_s: float) -> bool:
        """Whether the error is certified to converge at least at ``convergence_rate_per_s``.

        Parameters
        ----------
        convergence_rate_per_s : float
            The required rate lambda [1/s] (the design spec's ``convergence_rate_per_s``).

        Returns
        -------
        bool
            ``rho <= exp(-lambda D)``.
        """
        return bool(self.rho <= math.exp(-float(convergence_rate_per_s) * self.dwell_s))


def dwell_time_certificate(modes: Sequence[Sequence[Any]], P: Any, *, dwell_s: float, delay_s: float,
                           resets: Sequence[Any] = (), sample_time_s: float | None = None) -> DwellTimeCertificate:
    """The dwell-time bound of a switched observer: per-mode gains sharing one Lyapunov matrix P.

    The observer runs the gain of the identified mode, ``e' = (A_i - G_i C_i) e`` (or ``e+ = ...``); every plant
    transition is at least ``dwell_s`` after the previous one and identified within ``delay_s``. Over one stay
    ``||e||_P`` decays by ``d(D - Delta)`` while the mode is right (the slowest certified rate over the modes), may
    grow by the window growth of :func:`worst_window` while the observer still runs the previous mode, and jumps by
    ``sqrt(mu)`` at the observer's switch (:func:`switching_gain_mu` of the resets), so (:func:`dwell_time_bound`)

    .. math::

        \\rho = \\sqrt{\\mu}\\, d(D - \\Delta)\\, g(\\Delta) < 1

    certifies convergence at ``-ln(rho) / D``. The forcing terms (mismatch, noise, impact jumps) set the ultimate
    bound, not rho; the gain file's ``dwell_time`` records carry them.

    Parameters
    ----------
    modes : sequence of (sys, G) or (A, C, G)
        Each mode's model and gain: a ``control.StateSpace`` and its gain, or the matrices A (n, n), C (p_i, n) and
        the gain G (n, p_i). All modes share the state dimension n and the time domain.
    P : (n, n) array_like
        The common Lyapunov matrix (symmetric positive definite).
    dwell_s : float
        The minimum dwell time D [s].
    delay_s : float
        The detection delay Delta [s], below D.
    resets : sequence of (n, n) array_like, default ()
        The observer's reset maps at a switch (``e+ = R e``); none: the error is continuous at switches (mu = 1).
    sample_time_s : float, optional
        Sample time [s]: with matrices it makes the modes discrete-time; with systems it must equal their ``dt``.

    Returns
    -------
    DwellTimeCertificate
        rho, its factors, and the convergence rate it certifies.

    Raises
    ------
    MatrixInputError
        A matrix is missing, has the wrong shape or a non-finite entry (the message names the mode and the
        matrix), the modes mix time domains or sizes, or a number is out of range.
    ValueError
        P is not positive definite.
    """
    err = MatrixInputError
    if len(modes) == 0:
        raise err("modes: at least one (A, C, G) or (sys, G) is needed")
    dwell_s = _positive("dwell_s", dwell_s, err)
    delay_s = _positive("delay_s", delay_s, err)
    if not delay_s < dwell_s:
        raise err(f"delay_s: must be below dwell_s ({delay_s:g} s >= {dwell_s:g} s)")
    blocks, times = [], set()
    for k, item in enumerate(modes):
        if isinstance(item, str | bytes) or not isinstance(item, Sequence) or len(item) not in (2, 3):
            raise err(f"modes[{k}]: expected (sys, G) or (A, C, G)")
        A, C, (G,), dt = state_space_matrices(*item, *(() if len(item) == 3 else (None,)), prefix=f"modes[{k}].")
        G = as_matrix(G, f"modes[{k}].G", rows=A.shape[0], cols=C.shape[0], error=err)
        times.add(_time_and_sample(dt, sample_time_s, err))
        blocks.append((A, C, G))
    if len(times) > 1:
        raise err(f"modes: mixed time domains or sample times {sorted(times, key=str)}")
    (time, Ts), = times
    n = blocks[0][0].shape[0]
    if any(A.shape[0] != n for A, _, _ in blocks):
        raise err(f"modes: every mode needs the same state dimension ({[A.shape[0] for A, _, _ in blocks]})")
    P = as_matrix(P, "P", rows=n, cols=n, error=err)
    Rs = [as_matrix(R, f"resets[{k}]", rows=n, cols=n, error=err) for k, R in enumerate(resets)]
    if time == "continuous":
        rate = min(certified_rate_continuous(A, C, G, P) for A, C, G in blocks)
        decaying = rate > 0.0
    else:
        rate = max(certified_contraction_discrete(A, C, G, P) for A, C, G in blocks)
        decaying = rate < 1.0
    closed = [A - G @ C for A, C, G in blocks]
    growth, forcing = worst_window(time, closed, P, delay_s, Ts or 0.0)
    mu = switching_gain_mu([P], [(0, 0, R) for R in Rs])
    rho = math.inf
    if decaying:
        rho, _ = dwell_time_bound(time=time, rate=rate, window_growth=growth, window_forcing=forcing, mu=mu,
                                  dwell_s=dwell_s, delay_s=delay_s, sample_time_s=Ts or 0.0, V_P=0.0, W_P=0.0,
                                  J_P=0.0, P_inv_sqrt_norm=spectral_norm(inv_sqrtm_psd(P)))
    return DwellTimeCertificate(time=time, rate=float(rate), mu=float(mu), window_growth=float(growth),
                                rho=float(rho), dwell_s=dwell_s)
