"""Structural analysis of the per-mode models (docs/design.md §3-§5): observability, detectability, distinguishability,
scaling.

Before any gain is designed, every mode model ``(A_i, C_i)`` is asked four questions:

1. **Which eigenvalues are unobservable, on which states, and are they stable?** The Popov-Belevitch-Hautus test

   .. math::

       \\operatorname{rank} \\begin{bmatrix} \\lambda I - A \\\\ C \\end{bmatrix} = n
       \\quad \\text{for every eigenvalue } \\lambda \\text{ of } A

   holds for every eigenvalue iff ``(A, C)`` is observable; the pair is detectable iff it holds for every eigenvalue
   with :math:`\\operatorname{Re}\\lambda \\ge 0`. In the paper's coordinates it fails at :math:`\\lambda = 0` in every
   mode (docs/design.md §4.1), so no gain can make :math:`A_i - L_i C_i` Hurwitz.
2. **What is the observable subsystem?** The Kalman observable decomposition gives an orthonormal basis
   :math:`W_o` of the observable subspace :math:`\\operatorname{range} \\mathcal{O}^T` and :math:`W_u` of its
   orthogonal complement :math:`\\ker \\mathcal{O}`; Proposition 1 is stated and certified on
   :math:`(A_o, C_o) = (W_o^T A W_o, C W_o)`, the rest is supplied by the automaton.
3. **Which modes can residuals not tell apart?** Modes with the same ``(A, B, C)``: q1 and q3 (docs/design.md §4.2). The
   automaton breaks the tie.
4. **In which units are inequalities stated?** Each signal over a nominal magnitude (docs/design.md §4.4).

Everything here is a pure function of arrays (numpy/scipy only, no solver); results are frozen dataclasses with a
``to_dict()`` of plain YAML-able types. Every tolerance is a named keyword argument with a documented default and is
recorded in the result.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from hybridcert.certificates.bounds import (
    MatrixInputError,
    as_matrix,
    is_state_space,
    require_time,
    state_space_matrices,
)
from hybridcert.models.automaton import EDGES, MODE_SPECS, MODES, Mode, contact_side
from hybridcert.models.coordinates import COORDINATES, INPUT_NAMES, OUTPUT_NAMES
from hybridcert.models.parameters import PowertrainParams

__all__ = [
    "DEFAULT_EIG_GROUP_TOL",
    "DEFAULT_PAIR_TOL",
    "DEFAULT_RANK_TOL",
    "DEFAULT_STABILITY_TOL",
    "DEFAULT_WEIGHT_TOL",
    "SCALING_CONVENTION",
    "CoordinateSignals",
    "IndistinguishablePair",
    "KalmanDecomposition",
    "ModeStructure",
    "NominalMagnitude",
    "PBHEigenvalue",
    "PBHReport",
    "Scaling",
    "StateWeight",
    "StructuralAnalysis",
    "StructureInputError",
    "analyse",
    "indistinguishable_mode_pairs",
    "kalman_observable_decomposition",
    "nominal_scaling",
    "pbh_observability",
]

DEFAULT_RANK_TOL = 1.0e-9
"""Relative rank tolerance: a singular value counts as zero if it is at most this times the scale
:math:`\\|[A; C]\\|_2` (PBH matrices and the observability staircase alike)."""

DEFAULT_EIG_GROUP_TOL = 1.0e-6
"""Eigenvalues closer than this times :math:`\\|[A; C]\\|_2` are one repeated eigenvalue. Rounding splits a Jordan
block of size m by about :math:`\\epsilon^{1/m} \\|A\\|` (1.5e-8 for m = 2, 6e-6 for m = 3): the default groups
blocks of size 2 reliably; raise it for larger blocks."""

DEFAULT_WEIGHT_TOL = 1.0e-6
"""A state is listed on an unobservable eigenspace if its weight (diagonal of the orthogonal projector onto that
eigenspace) exceeds this."""

DEFAULT_STABILITY_TOL = 1.0e-9
"""An eigenvalue is stable if :math:`\\operatorname{Re}\\lambda < -\\text{tol} \\cdot \\|[A; C]\\|_2`: an eigenvalue
at 0 computed as +/-1e-17 is not stable."""

DEFAULT_PAIR_TOL = 1.0e-9
"""Two modes coincide if each of A, B, C differs by at most this relative Frobenius distance."""

SCALING_CONVENTION = (
    "x = S_x x~, u = S_u u~, d = S_d d~, y = S_y y~ with diagonal S (each signal over its nominal magnitude): "
    "A~ = S_x^-1 A S_x, B~ = S_x^-1 B S_u, F~ = S_x^-1 F S_d, C~ = S_y^-1 C S_x"
)


class StructureInputError(MatrixInputError):
    """A matrix or name list that cannot be analysed (wrong shape, not finite); the message names it.

    A :class:`certificates.bounds.MatrixInputError` (and so a ``ValueError``): the matrices are checked by the same
    validator, :func:`certificates.bounds.as_matrix`, as those of the bounds and the LMIs.
    """


# ----------------------------------------------------------------------------------------------------------------------
# validation and small helpers


def _as_matrix(name: str, M: Any, *, rows: int | None = None, cols: int | None = None) -> np.ndarray:
    return as_matrix(M, name, rows=rows, cols=cols, error=StructureInputError)


def _validate_pair(A: Any, C: Any, *rest: Any, continuous: str | None = None
                   ) -> tuple[np.ndarray, np.ndarray, tuple[Any, ...]]:
    """``(A, C, rest)`` from ``f(A, C, *rest)`` or ``f(sys, *rest)`` (a ``control.StateSpace``; continuous-time
    when ``continuous`` names the function that judges stability in continuous time)."""
    A, C, rest, dt = state_space_matrices(A, C, *rest, error=StructureInputError)
    if continuous is not None:
        require_time(dt, "continuous", continuous, error=StructureInputError)
    return A, C, rest


def _validate_tol(name: str, value: float) -> float:
    value = float(value)
    if not (np.isfinite(value) and value > 0.0):
        raise StructureInputError(f"{name}: must be a positive finite number (got {value!r})")
    return value


def _scale(A: np.ndarray, C: np.ndarray) -> float:
    """:math:`\\|[A; C]\\|_2`, the magnitude every relative tolerance refers to (1 for the zero pair)."""
    s = float(np.linalg.norm(np.vstack([A, C]), 2))
    return s if s > 0.0 else 1.0


def _complex_dict(z: complex) -> dict[str, float]:
    return {"re": float(np.real(z)), "im": float(np.imag(z))}


def _format_eigenvalue(z: complex) -> str:
    re, im = float(np.real(z)), float(np.imag(z))
    re_text = "0" if re == 0.0 else f"{re:.4g}"
    if im == 0.0:
        return re_text
    return f"{re_text}{'+' if im > 0 else '-'}{abs(im):.4g}j"


def _group_eigenvalues(eigs: np.ndarray, atol: float, rounding: float) -> list[tuple[complex, int]]:
    """Single-linkage clusters of eigenvalues closer than ``atol``: (mean, multiplicity), most critical first.

    The mean of a cluster is accurate to rounding even when its members are split by a Jordan block (their sum is a
    partial trace). A cluster mean within ``atol`` of the real axis is real (its conjugate would lie in the same
    cluster); a real part below ``rounding`` (the backward error of the eigenvalue solver) is 0.
    """
    n = eigs.size
    parent = list(range(n))

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for i in range(n):
        for j in range(i + 1, n):
            if abs(eigs[i] - eigs[j]) <= atol:
                parent[find(i)] = find(j)
    clusters: dict[int, list[complex]] = {}
    for i in range(n):
        clusters.setdefault(find(i), []).append(complex(eigs[i]))
    groups = []
    for members in clusters.values():
        mean = complex(np.mean(members))
        if abs(mean.imag) <= atol:
            mean = complex(mean.real, 0.0)
        if abs(mean.real) <= rounding:
            mean = complex(0.0, mean.imag)
        groups.append((mean, len(members)))
    groups.sort(key=lambda g: (-g[0].real, -g[0].imag))
    return groups


def _nearest_group(z: complex, centres: Sequence[complex]) -> int:
    return int(np.argmin([abs(z - c) for c in centres]))


# ----------------------------------------------------------------------------------------------------------------------
# Kalman observable decomposition


@dataclass(frozen=True)
class KalmanDecomposition:
    """Orthogonal observable decomposition of ``(A, C)``.

    With :math:`W = [W_o \\; W_u]` orthogonal and :math:`x = W_o z_o + W_u z_u`,

    .. math::

        W^T A W = \\begin{bmatrix} A_o & 0 \\\\ A_{uo} & A_u \\end{bmatrix}, \\qquad C W = [C_o \\; 0],

    so :math:`\\dot z_o = A_o z_o` (plus inputs) is observable from :math:`y = C_o z_o` and :math:`z_u` never reaches
    the output. The zero blocks are computed and returned as residuals rather than assumed.

    Attributes
    ----------
    W_o, W_u
        Orthonormal bases (columns) of the observable subspace :math:`\\operatorname{range}\\mathcal{O}^T` and of the
        unobservable subspace :math:`\\ker\\mathcal{O}`; ``W_u`` has zero columns when ``(A, C)`` is observable.
    A_o, C_o
        The observable subsystem :math:`W_o^T A W_o`, :math:`C W_o`.
    A_u, A_uo
        :math:`W_u^T A W_u` (its eigenvalues are the unobservable ones) and the coupling :math:`W_u^T A W_o`.
    rank
        Dimension of the observable subspace, the rank of the observability matrix.
    invariance_residual
        :math:`\\|W_o^T A W_u\\|_2 / \\|[A; C]\\|_2`: zero iff the unobservable subspace is A-invariant.
    kernel_residual
        :math:`\\|C W_u\\|_2 / \\|[A; C]\\|_2`: zero iff the unobservable subspace lies in :math:`\\ker C`.
    orthogonality_residual
        :math:`\\|W^T W - I\\|_2`.
    tol
        The relative rank tolerance used.
    """

    W_o: np.ndarray
    W_u: np.ndarray
    A_o: np.ndarray
    C_o: np.ndarray
    A_u: np.ndarray
    A_uo: np.ndarray
    rank: int
    invariance_residual: float
    kernel_residual: float
    orthogonality_residual: float
    tol: float

    @property
    def n_x(self) -> int:
        return self.W_o.shape[0]

    @property
    def n_unobservable(self) -> int:
        return self.W_u.shape[1]

    def to_dict(self) -> dict[str, Any]:
        """Sizes and residuals as plain types (the bases are not included)."""
        return {
            "n_x": self.n_x, "n_observable": self.rank, "n_unobservable": self.n_unobservable,
            "invariance_residual": self.invariance_residual, "kernel_residual": self.kernel_residual,
            "orthogonality_residual": self.orthogonality_residual, "tol": self.tol,
        }


def kalman_observable_decomposition(A: Any, C: Any = None, *, tol: float = DEFAULT_RANK_TOL) -> KalmanDecomposition:
    """Orthogonal Kalman decomposition of ``(A, C)`` into observable and unobservable parts.

    The observable subspace :math:`\\operatorname{range}\\mathcal{O}^T`, with
    :math:`\\mathcal{O} = [C; CA; \\dots; CA^{n-1}]`, is the Krylov space of :math:`(A^T, C^T)`. It is computed by
    the orthogonal staircase algorithm (one SVD per step, each rank decision on a block of bounded size) instead of
    the SVD of :math:`\\mathcal{O}` itself, whose blocks grow like :math:`\\|A\\|^{k}` and whose rank is numerically
    meaningless for the stiff, mixed-unit powertrain matrices.

    Parameters
    ----------
    A : (n, n) array_like or control.StateSpace
        State matrix, or a system (continuous or discrete time) whose A and C are used: ``f(sys)``.
    C : (p, n) array_like
        Output matrix (omitted with a system).
    tol : float, default :data:`DEFAULT_RANK_TOL` (1e-9)
        A singular value of a staircase block counts as zero if it is at most ``tol * ||[A; C]||_2``.

    Returns
    -------
    KalmanDecomposition
        Bases, blocks, rank and the residuals of the invariance and kernel conditions.

    Raises
    ------
    StructureInputError
        If ``A`` is not square or ``C`` has the wrong number of columns, or an entry is not finite (the message
        names the matrix).
    """
    A, C, _ = _validate_pair(A, C)
    tol = _validate_tol("tol", tol)
    n = A.shape[0]
    scale = _scale(A, C)
    threshold = tol * scale
    F = A.T
    Q = np.eye(n)
    r = 0
    block = C.T  # the "input" of the current staircase step, expressed in the trailing columns of Q
    while r < n:
        U, s, _ = np.linalg.svd(block, full_matrices=True)
        rk = int(np.sum(s > threshold))
        if rk == 0:
            break
        Q[:, r:] = Q[:, r:] @ U
        r += rk
        if r == n:
            break
        T = Q.T @ F @ Q
        block = T[r:, :r]  # coupling of everything found so far into the rest (the older columns are ~0)
    W_o, W_u = Q[:, :r].copy(), Q[:, r:].copy()
    A_o = W_o.T @ A @ W_o
    C_o = C @ W_o
    A_u = W_u.T @ A @ W_u
    A_uo = W_u.T @ A @ W_o
    inv = float(np.linalg.norm(W_o.T @ A @ W_u, 2)) / scale if W_u.size and W_o.size else 0.0
    ker = float(np.linalg.norm(C @ W_u, 2)) / scale if W_u.size and C.size else 0.0
    orth = float(np.linalg.norm(Q.T @ Q - np.eye(n), 2))
    return KalmanDecomposition(
        W_o=W_o, W_u=W_u, A_o=A_o, C_o=C_o, A_u=A_u, A_uo=A_uo, rank=r,
        invariance_residual=inv, kernel_residual=ker, orthogonality_residual=orth, tol=tol,
    )


# ----------------------------------------------------------------------------------------------------------------------
# PBH test


@dataclass(frozen=True)
class StateWeight:
    """A state's share of an unobservable eigenspace: :math:`\\|\\Pi e_j\\|^2` with :math:`\\Pi` the orthogonal
    projector onto the eigenspace (1: the state's axis lies in it; the weights sum to its dimension)."""

    name: str
    weight: float


@dataclass(frozen=True)
class PBHEigenvalue:
    """The PBH test at one distinct eigenvalue (a cluster of numerically repeated ones).

    Attributes
    ----------
    eigenvalue
        The cluster mean.
    algebraic_multiplicity
        Number of eigenvalues of A in the cluster.
    pbh_nullity
        :math:`n - \\operatorname{rank}[\\lambda I - A; C]`: the dimension of the unobservable eigenspace (the
        unobservable eigenvectors). 0: the eigenvalue is observable.
    unobservable_multiplicity
        Number of eigenvalues of :math:`A_u` (Kalman decomposition) in the cluster: the algebraic multiplicity of the
        eigenvalue in the unobservable subsystem, larger than ``pbh_nullity`` for a Jordan chain.
    stable
        :math:`\\operatorname{Re}\\lambda < -\\text{stability\\_tol}\\,\\|[A; C]\\|_2`.
    sigma_observable
        Smallest singular value of :math:`[\\lambda I - A; C]` counted as nonzero, over :math:`\\|[A; C]\\|_2`: the
        distance to unobservability of the observable directions (``inf`` if there are none).
    sigma_null
        Largest singular value counted as zero, over :math:`\\|[A; C]\\|_2` (0 if there are none).
    states
        The states the unobservable eigenvectors live on, with weights, in state order; empty if observable.
    basis
        Orthonormal basis (columns) of the unobservable eigenspace, real for a real eigenvalue.
    """

    eigenvalue: complex
    algebraic_multiplicity: int
    pbh_nullity: int
    unobservable_multiplicity: int
    stable: bool
    sigma_observable: float
    sigma_null: float
    states: tuple[StateWeight, ...]
    basis: np.ndarray

    @property
    def observable(self) -> bool:
        return self.pbh_nullity == 0

    @property
    def state_names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.states)

    def describe(self) -> str:
        """E.g. ``0 (x2): theta_d_rad 1, theta_b_rad 1``; a Jordan chain adds its number of eigenvectors."""
        m, k = self.unobservable_multiplicity, self.pbh_nullity
        if m != k:
            mult = f" (x{m}, {k} eigenvector{'s' if k != 1 else ''})"
        else:
            mult = f" (x{m})" if m > 1 else ""
        on = ", ".join(f"{s.name} {s.weight:.3g}" for s in self.states)
        return f"{_format_eigenvalue(self.eigenvalue)}{mult}: {on}"

    def to_dict(self) -> dict[str, Any]:
        return {
            "eigenvalue": _complex_dict(self.eigenvalue),
            "algebraic_multiplicity": self.algebraic_multiplicity,
            "pbh_nullity": self.pbh_nullity,
            "unobservable_multiplicity": self.unobservable_multiplicity,
            "observable": self.observable,
            "stable": self.stable,
            "sigma_observable": float(self.sigma_observable),
            "sigma_null": float(self.sigma_null),
            "states": {s.name: float(s.weight) for s in self.states},
        }


@dataclass(frozen=True)
class PBHReport:
    """PBH observability and detectability of ``(A, C)``.

    Attributes
    ----------
    state_names
        Names of the state coordinates (weights refer to them).
    eigenvalues
        The PBH test at every distinct eigenvalue of A, most critical (largest real part) first.
    observability_rank
        Rank of the observability matrix (dimension of the observable subspace, from the Kalman decomposition).
    observable
        Every eigenvalue passes the PBH test.
    detectable
        Every unobservable eigenvalue is stable.
    consistent
        The PBH test and the Kalman decomposition agree: an eigenvalue has an unobservable eigenvector iff it is an
        eigenvalue of :math:`A_u`, and ``observability_rank`` is ``n`` iff ``observable``. ``False`` means the
        tolerances are too tight or too loose for this matrix pair.
    tolerances
        ``rank_tol``, ``eig_group_tol``, ``weight_tol``, ``stability_tol`` as used, and the scale
        :math:`\\|[A; C]\\|_2` they are relative to.
    """

    state_names: tuple[str, ...]
    eigenvalues: tuple[PBHEigenvalue, ...]
    observability_rank: int
    observable: bool
    detectable: bool
    consistent: bool
    tolerances: tuple[tuple[str, float], ...]

    @property
    def n_x(self) -> int:
        return len(self.state_names)

    @property
    def unobservable(self) -> tuple[PBHEigenvalue, ...]:
        """The eigenvalues that fail the PBH test."""
        return tuple(e for e in self.eigenvalues if not e.observable)

    @property
    def unobservable_states(self) -> tuple[str, ...]:
        """Every state that some unobservable eigenvector lives on, in state order."""
        on = {s.name for e in self.unobservable for s in e.states}
        return tuple(name for name in self.state_names if name in on)

    def to_dict(self) -> dict[str, Any]:
        return {
            "n_x": self.n_x,
            "state_names": list(self.state_names),
            "observability_rank": self.observability_rank,
            "observable": self.observable,
            "detectable": self.detectable,
            "consistent": self.consistent,
            "eigenvalues": [e.to_dict() for e in self.eigenvalues],
            "unobservable": [e.to_dict() for e in self.unobservable],
            "tolerances": {k: float(v) for k, v in self.tolerances},
        }


def pbh_observability(
    A: Any,
    C: Any = None,
    state_names: Sequence[str] | None = None,
    *,
    tol: float = DEFAULT_RANK_TOL,
    eig_group_tol: float = DEFAULT_EIG_GROUP_TOL,
    weight_tol: float = DEFAULT_WEIGHT_TOL,
    stability_tol: float = DEFAULT_STABILITY_TOL,
) -> PBHReport:
    """Popov-Belevitch-Hautus observability and detectability test, per distinct eigenvalue.

    For each distinct eigenvalue :math:`\\lambda` of A (numerically repeated ones grouped, the group represented by
    its mean), the singular values of

    .. math::

        M(\\lambda) = \\begin{bmatrix} \\lambda I - A \\\\ C \\end{bmatrix}

    are compared with ``tol * ||[A; C]||_2``; the right singular vectors of the ones counted as zero span the
    unobservable eigenspace :math:`\\ker M(\\lambda)` (of any dimension: the two integrators of a contact mode give a
    2-dimensional one at 0). Each state's weight is the diagonal entry of the orthogonal projector onto that space,
    independent of the basis chosen in it.

    Called as ``pbh_observability(A, C)`` or, python-control style, ``pbh_observability(sys)`` with a
    continuous-time ``control.StateSpace`` (stability is judged in continuous time, :math:`\\operatorname{Re}\\lambda
    < 0`; for a discrete-time system pass ``sys.A, sys.C`` to test observability alone).

    Parameters
    ----------
    A : (n, n) array_like or control.StateSpace
        State matrix [1/s], or the system (its ``A`` and ``C``; the arguments after it move up by one place).
    C : (p, n) array_like
        Output matrix (omitted with a system).
    state_names : sequence of str, optional
        Names of the n states (with a system: its ``state_labels``; else ``x0, x1, ...``).
    tol : float, default :data:`DEFAULT_RANK_TOL` (1e-9)
        Relative rank tolerance of the PBH matrices and of the observability staircase.
    eig_group_tol : float, default :data:`DEFAULT_EIG_GROUP_TOL` (1e-6)
        Eigenvalues closer than ``eig_group_tol * ||[A; C]||_2`` are one repeated eigenvalue.
    weight_tol : float, default :data:`DEFAULT_WEIGHT_TOL` (1e-6)
        States with a smaller weight on an unobservable eigenspace are not listed.
    stability_tol : float, default :data:`DEFAULT_STABILITY_TOL` (1e-9)
        Stable means :math:`\\operatorname{Re}\\lambda < -\\text{stability\\_tol}\\,\\|[A; C]\\|_2`.

    Returns
    -------
    PBHReport
        Per-eigenvalue tests, observability-matrix rank, observable/detectable flags and the tolerances used.

    Raises
    ------
    StructureInputError
        If a matrix has the wrong shape or non-finite entries (the message names it), ``state_names`` has the wrong
        length, a tolerance is not positive, or the system is discrete-time.
    """
    labels = tuple(A.state_labels) if is_state_space(A) else None
    A, C, (state_names,) = _validate_pair(A, C, state_names, continuous="pbh_observability")
    if state_names is None:
        state_names = labels
    n = A.shape[0]
    if state_names is None:
        names = tuple(f"x{j}" for j in range(n))
    else:
        names = tuple(str(s) for s in state_names)
        if len(names) != n:
            raise StructureInputError(f"state_names: expected {n} names for A of shape {A.shape}, got {len(names)}")
    tol = _validate_tol("tol", tol)
    eig_group_tol = _validate_tol("eig_group_tol", eig_group_tol)
    weight_tol = _validate_tol("weight_tol", weight_tol)
    stability_tol = _validate_tol("stability_tol", stability_tol)
    scale = _scale(A, C)

    groups = _group_eigenvalues(np.linalg.eigvals(A), eig_group_tol * scale, n * np.finfo(float).eps * scale)
    centres = [g[0] for g in groups]
    kd = kalman_observable_decomposition(A, C, tol=tol)
    unobs: list[list[complex]] = [[] for _ in groups]
    if kd.A_u.size:
        for z in np.linalg.eigvals(kd.A_u):
            unobs[_nearest_group(complex(z), centres)].append(complex(z))
    unobs_count = [len(u) for u in unobs]

    reports = []
    for (lam, mult), n_unobs, members in zip(groups, unobs_count, unobs, strict=True):
        # the PBH test at the unobservable eigenvalues themselves when the Kalman decomposition found some in the
        # cluster: a cluster can join an unobservable eigenvalue with a nearby observable one (0 and -7e-4 on the
        # SUV's traverse), and at their mean [lam I - A; C] has full rank to the tolerance
        at = complex(np.mean(members)) if members else lam
        at = complex(at.real, 0.0) if abs(at.imag) <= eig_group_tol * scale else at
        at = complex(0.0, at.imag) if abs(at.real) <= n * np.finfo(float).eps * scale else at  # as the clusters
        if at.imag == 0.0:
            M = np.vstack([at.real * np.eye(n) - A, C])
        else:
            M = np.vstack([at * np.eye(n) - A, C.astype(complex)])
        _, s, Vh = np.linalg.svd(M, full_matrices=True)
        rank = int(np.sum(s > tol * scale))
        N = Vh[rank:].conj().T  # (n, nullity), orthonormal
        weights = np.sum(np.abs(N) ** 2, axis=1) if N.size else np.zeros(n)
        states = tuple(StateWeight(names[j], float(weights[j])) for j in range(n) if weights[j] > weight_tol)
        reports.append(PBHEigenvalue(
            eigenvalue=at,  # the cluster's mean, or its unobservable eigenvalues' (where the test ran)
            algebraic_multiplicity=mult,
            pbh_nullity=n - rank,
            unobservable_multiplicity=n_unobs,
            stable=bool(at.real < -stability_tol * scale),
            sigma_observable=float(s[rank - 1] / scale) if rank > 0 else float("inf"),
            sigma_null=float(s[rank] / scale) if rank < s.size else 0.0,
            states=states,
            basis=N,
        ))
    observable = all(r.observable for r in reports)
    detectable = all(r.stable for r in reports if not r.observable)
    consistent = all((r.pbh_nullity > 0) == (r.unobservable_multiplicity > 0) for r in reports) and (
        (kd.rank == n) == observable
    )
    return PBHReport(
        state_names=names, eigenvalues=tuple(reports), observability_rank=kd.rank, observable=observable,
        detectable=detectable, consistent=consistent,
        tolerances=(("rank_tol", tol), ("eig_group_tol", eig_group_tol), ("weight_tol", weight_tol),
                    ("stability_tol", stability_tol), ("scale", scale)),
    )


# ----------------------------------------------------------------------------------------------------------------------
# indistinguishable modes


class _ModeModelLike(Protocol):
    mode: Mode
    coordinates: str
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    F: np.ndarray


@dataclass(frozen=True)
class IndistinguishablePair:
    """Two modes whose ``(A, B, C)`` coincide: the residuals of their models are the same signal.

    Attributes
    ----------
    modes
        The two mode labels, in automaton order.
    coordinates
        The coordinate set of the compared models.
    relative_difference
        Largest of :math:`\\|X_a - X_b\\|_F / \\max(\\|X_a\\|_F, \\|X_b\\|_F)` over X = A, B, C.
    same_F
        Whether the disturbance matrices coincide too (to the same tolerance).
    tie_break
        How the automaton tells the two apart, in words.
    tol
        The relative tolerance used.
    """

    modes: tuple[str, str]
    coordinates: str
    relative_difference: float
    same_F: bool
    tie_break: str
    tol: float

    def to_dict(self) -> dict[str, Any]:
        return {
            "modes": list(self.modes), "coordinates": self.coordinates,
            "relative_difference": float(self.relative_difference), "same_F": self.same_F,
            "tie_break": self.tie_break, "tol": float(self.tol),
        }


def _relative_difference(X: np.ndarray, Y: np.ndarray) -> float:
    if X.shape != Y.shape:
        return float("inf")
    den = max(float(np.linalg.norm(X)), float(np.linalg.norm(Y)))
    return float(np.linalg.norm(X - Y)) / den if den > 0.0 else 0.0


def _edge_between(a: Mode, b: Mode) -> bool:
    return any({e.source, e.target} == {a, b} for e in EDGES)


def _tie_break_text(a: Mode, b: Mode, tol: float) -> str:
    """How the automaton (models.automaton) separates two modes that residuals cannot."""
    edges = "; ".join(e.describe() for e in EDGES)
    head = (
        f"{a.label} and {b.label} have the same (A, B, C) to rtol {tol:g}: their residuals are one signal and no "
        f"residual test can tell them apart."
    )
    side_a, side_b = contact_side(a), contact_side(b)
    if side_a * side_b == -1:
        neg, pos = (a, b) if side_a < 0 else (b, a)
        into = {e.target: e for e in EDGES if e.source == Mode.TRAVERSE and contact_side(e.target) != 0}
        direct = "an edge joins them" if _edge_between(a, b) else f"no edge joins {neg.label} and {pos.label}"
        return (
            f"{head} The automaton breaks the tie: (1) allowed edges only ({direct}: a switch between them passes "
            f"through {Mode.TRAVERSE.label}); (2) on leaving {Mode.TRAVERSE.label} the contact entered is the side the "
            f"traverse is heading to: theta_b, integrated from the side it left (-alpha or +alpha) with the measured "
            f"speed difference omega_m/i - omega_w, fires '{into[pos].guard.describe()}' ({pos.label}) or "
            f"'{into[neg].guard.describe()}' ({neg.label}); (3) in contact, the sign of the estimated T_hs must agree "
            f"with the invariant ({neg.label}: {MODE_SPECS[neg].invariant}; {pos.label}: {MODE_SPECS[pos].invariant})."
            f" Edges: {edges}."
        )
    link = "an edge joins them" if _edge_between(a, b) else "no edge joins them"
    return (
        f"{head} The automaton separates them only through its edges ({link}) and invariants ({a.label}: "
        f"{MODE_SPECS[a].invariant}; {b.label}: {MODE_SPECS[b].invariant}). Edges: {edges}."
    )


def indistinguishable_mode_pairs(
    models: Mapping[Mode, _ModeModelLike], *, tol: float = DEFAULT_PAIR_TOL
) -> tuple[IndistinguishablePair, ...]:
    """Pairs of modes whose ``(A, B, C)`` coincide, each with how the automaton breaks the tie.

    Parameters
    ----------
    models : mapping of Mode to ModeModel
        One coordinate set's mode models, as returned by :func:`models.mode_models.mode_models` (anything with
        ``mode``, ``coordinates``, ``A``, ``B``, ``C``, ``F`` will do).
    tol : float, default :data:`DEFAULT_PAIR_TOL` (1e-9)
        Two modes coincide if each of A, B, C differs by at most this relative Frobenius distance.

    Returns
    -------
    tuple of IndistinguishablePair
        In automaton order; for the default plant ``(negative_contact, positive_contact)`` in either coordinate set.

    Raises
    ------
    StructureInputError
        If the models mix coordinate sets or ``tol`` is not positive.
    """
    tol = _validate_tol("tol", tol)
    coords = {m.coordinates for m in models.values()}
    if len(coords) > 1:
        raise StructureInputError(f"models: mixed coordinate sets {sorted(coords)}; compare one set at a time")
    ordered = [mode for mode in MODES if mode in models] + [mode for mode in models if mode not in MODES]
    pairs = []
    for i, a in enumerate(ordered):
        for b in ordered[i + 1:]:
            ma, mb = models[a], models[b]
            diff = max(_relative_difference(np.asarray(getattr(ma, k)), np.asarray(getattr(mb, k))) for k in "ABC")
            if diff <= tol:
                pairs.append(IndistinguishablePair(
                    modes=(a.label, b.label), coordinates=ma.coordinates, relative_difference=diff,
                    same_F=_relative_difference(np.asarray(ma.F), np.asarray(mb.F)) <= tol,
                    tie_break=_tie_break_text(a, b, tol), tol=tol,
                ))
    return tuple(pairs)


# ----------------------------------------------------------------------------------------------------------------------
# scaling


@dataclass(frozen=True)
class NominalMagnitude:
    """The nominal magnitude of one signal (the unit of its scaled coordinate), with why."""

    name: str
    value: float
    justification: str


@dataclass(frozen=True)
class CoordinateSignals:
    """The signal names of one coordinate set, in model order."""

    coordinates: str
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    disturbance_names: tuple[str, ...]
    output_names: tuple[str, ...]


_SIGNALS = (
    CoordinateSignals(
        "paper", ("T_m_N_m", "omega_m_rad_s", "omega_w_rad_s", "theta_d_rad", "theta_b_rad", "T_hs_N_m"),
        INPUT_NAMES, ("T_load_N_m",), OUTPUT_NAMES,
    ),
    CoordinateSignals(
        "observer", ("T_m_N_m", "omega_m_rad_s", "omega_w_rad_s", "T_hs_N_m", "T_load_N_m"),
        INPUT_NAMES, ("T_load_rate_N_m_per_s",), OUTPUT_NAMES,
    ),
)


@dataclass(frozen=True)
class Scaling:
    """Diagonal scaling: each signal over its nominal magnitude (docs/design.md §4.4).

    Convention (:data:`SCALING_CONVENTION`): physical = S * scaled, i.e. :math:`x = S_x \\tilde x`,
    :math:`u = S_u \\tilde u`, :math:`d = S_d \\tilde d`, :math:`y = S_y \\tilde y`, so

    .. math::

        \\tilde A = S_x^{-1} A S_x, \\quad \\tilde B = S_x^{-1} B S_u, \\quad \\tilde F = S_x^{-1} F S_d, \\quad
        \\tilde C = S_y^{-1} C S_x.

    Eigenvalues, ranks and observability are unchanged; norms of scaled vectors are dimensionless.

    Attributes
    ----------
    magnitudes
        One nominal magnitude per signal name (names as in :mod:`models.mode_models`).
    signals
        The signal names of each coordinate set.
    """

    magnitudes: tuple[NominalMagnitude, ...]
    signals: tuple[CoordinateSignals, ...]

    def nominal(self, name: str) -> float:
        """Nominal magnitude of signal ``name``."""
        for m in self.magnitudes:
            if m.name == name:
                return m.value
        known = ", ".join(m.name for m in self.magnitudes)
        raise StructureInputError(f"scaling: no nominal magnitude for signal '{name}' (known: {known})")

    def diagonal(self, names: Sequence[str]) -> np.ndarray:
        """The diagonal scaling matrix of the signals ``names``."""
        return np.diag([self.nominal(name) for name in names])

    def signal_names(self, coordinates: str) -> CoordinateSignals:
        """The signal names of ``coordinates`` (``paper`` or ``observer``)."""
        for s in self.signals:
            if s.coordinates == coordinates:
                return s
        known = ", ".join(s.coordinates for s in self.signals)
        raise StructureInputError(f"scaling: unknown coordinates '{coordinates}' (known: {known})")

    def matrices(self, coordinates: str) -> tuple[np.ndarray, np.ndarray]:
        """``(S_x, S_y)``, diagonal, for the states and outputs of ``coordinates``."""
        s = self.signal_names(coordinates)
        return self.diagonal(s.state_names), self.diagonal(s.output_names)

    def input_matrices(self, coordinates: str) -> tuple[np.ndarray, np.ndarray]:
        """``(S_u, S_d)``, diagonal, for the inputs and disturbances of ``coordinates``."""
        s = self.signal_names(coordinates)
        return self.diagonal(s.input_names), self.diagonal(s.disturbance_names)

    def scale_model(
        self, coordinates: str, A: Any, B: Any, C: Any, F: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The scaled ``(A~, B~, C~, F~)`` of a model in ``coordinates`` (see the class docstring)."""
        s = self.signal_names(coordinates)
        sx = np.array([self.nominal(k) for k in s.state_names])
        su = np.array([self.nominal(k) for k in s.input_names])
        sd = np.array([self.nominal(k) for k in s.disturbance_names])
        sy = np.array([self.nominal(k) for k in s.output_names])
        n, m, q, p = sx.size, su.size, sd.size, sy.size
        A = _as_matrix("A", A, rows=n, cols=n)
        B = _as_matrix("B", B, rows=n, cols=m)
        C = _as_matrix("C", C, rows=p, cols=n)
        F = _as_matrix("F", F, rows=n, cols=q)
        return (
            A * sx[None, :] / sx[:, None],
            B * su[None, :] / sx[:, None],
            C * sx[None, :] / sy[:, None],
            F * sd[None, :] / sx[:, None],
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "convention": SCALING_CONVENTION,
            "nominal": {m.name: {"value": float(m.value), "justification": m.justification} for m in self.magnitudes},
            "coordinates": {
                s.coordinates: {
                    "states": list(s.state_names), "inputs": list(s.input_names),
                    "disturbances": list(s.disturbance_names), "outputs": list(s.output_names),
                }
                for s in self.signals
            },
        }


def nominal_scaling(
    params: PowertrainParams,
    *,
    nominal_motor_speed_rad_s: float | None = None,
    backlash_multiple: float = 1.0,
    load_rate_time_s: float = 1.0,
) -> Scaling:
    """Nominal magnitudes of every state, input, disturbance and output of both coordinate sets.

    ====================  ==============================================================================
    signal                nominal magnitude
    ====================  ==============================================================================
    T_m, T_m_ref          :math:`T_{max}` (motor.max_torque_N_m)
    omega_m               base speed :math:`P_{peak}/T_{max}` (corner of the torque-speed curve), or given
    omega_w               :math:`\\omega_{m,nom} / i`
    T_hs                  :math:`\\eta\\, i\\, T_{max} / n_{hs}`: one half-shaft's share of full motor torque
    T_load, T_hb          same as T_hs (wheel-side torques)
    theta_d, theta_b      :math:`m\\alpha + T_{hs,nom}/k`: lash (times ``backlash_multiple``) plus nominal twist
    T_load_rate           :math:`T_{load,nom} / t_{load}`: full load change in ``load_rate_time_s``
    ====================  ==============================================================================

    Parameters
    ----------
    params
        Resolved powertrain parameters.
    nominal_motor_speed_rad_s : float, optional
        Nominal motor speed; default the base speed ``peak_power_W / max_torque_N_m``.
    backlash_multiple : float, default 1.0
        Multiple of the backlash half gap in the angle scale (theta_b ranges over +/- alpha).
    load_rate_time_s : float, default 1.0
        Time in which the load torque may change by its nominal magnitude (observer-coordinate disturbance).

    Returns
    -------
    Scaling
        Every magnitude positive, each with a one-line justification.

    Raises
    ------
    StructureInputError
        If a keyword argument is not positive (``backlash_multiple`` may be 0).
    """
    m, dl, w = params.motor, params.driveline, params.wheel
    T_max = float(m.max_torque_N_m)
    if nominal_motor_speed_rad_s is None:
        om = float(m.peak_power_W) / T_max
        om_why = (f"motor base speed P_peak/T_max = {m.peak_power_W:g} W / {T_max:g} N m (corner of the torque-speed "
                  f"curve)")
    else:
        om = _validate_tol("nominal_motor_speed_rad_s", nominal_motor_speed_rad_s)
        om_why = "stated nominal motor speed"
    if not (np.isfinite(backlash_multiple) and backlash_multiple >= 0.0):
        raise StructureInputError(
            f"backlash_multiple: must be a non-negative finite number (got {backlash_multiple!r})"
        )
    load_rate_time_s = _validate_tol("load_rate_time_s", load_rate_time_s)
    i, eta, n_hs = float(dl.gear_ratio), float(dl.efficiency), int(dl.half_shaft_count)
    ow = om / i
    v_kmh = ow * float(w.radius_m) * 3.6
    T_hs = eta * i * T_max / n_hs
    alpha, k = float(dl.backlash_half_gap_rad), float(dl.half_shaft_stiffness_N_m_per_rad)
    twist = T_hs / k
    theta = backlash_multiple * alpha + twist
    theta_why = (f"{backlash_multiple:g} x backlash half gap {alpha:g} rad + twist at nominal shaft torque "
                 f"T_hs,nom/k = {twist:.4g} rad")
    magnitudes = (
        NominalMagnitude("T_m_N_m", T_max, f"maximum motor torque T_max = {T_max:g} N m"),
        NominalMagnitude("T_m_ref_N_m", T_max, "maximum motor torque T_max (the reference's range)"),
        NominalMagnitude("omega_m_rad_s", om, om_why),
        NominalMagnitude("omega_w_rad_s", ow, f"omega_m,nom / i (i = {i:g}; {v_kmh:.1f} km/h at the tyre radius)"),
        NominalMagnitude("theta_d_rad", theta, theta_why),
        NominalMagnitude("theta_b_rad", theta, f"same as theta_d, so that the twist theta_d - theta_b has one unit "
                                               f"({theta_why})"),
        NominalMagnitude("T_hs_N_m", T_hs, f"one half-shaft's share of full motor torque eta i T_max / n = "
                                           f"{eta:g} x {i:g} x {T_max:g} / {n_hs}"),
        NominalMagnitude("T_load_N_m", T_hs, "same scale as T_hs (wheel-side torque per driven wheel)"),
        NominalMagnitude("T_hb_N_m", T_hs, "same scale as T_hs (wheel-side torque per driven wheel)"),
        NominalMagnitude("T_load_rate_N_m_per_s", T_hs / load_rate_time_s,
                         f"T_load,nom per {load_rate_time_s:g} s (slowly varying load)"),
    )
    return Scaling(magnitudes=magnitudes, signals=_SIGNALS)


# ----------------------------------------------------------------------------------------------------------------------
# the whole analysis


@dataclass(frozen=True)
class ModeStructure:
    """The structural analysis of one mode in one coordinate set."""

    mode: str
    coordinates: str
    pbh: PBHReport
    kalman: KalmanDecomposition

    def to_dict(self) -> dict[str, Any]:
        return {"mode": self.mode, "coordinates": self.coordinates, "pbh": self.pbh.to_dict(),
                "kalman": self.kalman.to_dict()}


@dataclass(frozen=True)
class StructuralAnalysis:
    """Per coordinate set and mode: PBH report and Kalman decomposition; the indistinguishable pairs; the scaling.

    Attributes
    ----------
    modes
        One entry per (coordinates, mode), coordinates in :data:`models.mode_models.COORDINATES` order, modes in
        automaton order.
    indistinguishable
        The pairs found in every coordinate set.
    scaling
        The nominal scaling.
    scaled
        Whether the tests ran on the scaled matrices (weights then refer to scaled states).
    tolerances
        Every tolerance used, by name.
    """

    modes: tuple[ModeStructure, ...]
    indistinguishable: tuple[IndistinguishablePair, ...]
    scaling: Scaling
    scaled: bool
    tolerances: tuple[tuple[str, float], ...]

    def mode(self, coordinates: str, label: str) -> ModeStructure:
        """The entry of mode ``label`` (e.g. ``traverse``) in ``coordinates``."""
        for m in self.modes:
            if m.coordinates == coordinates and m.mode == label:
                return m
        raise StructureInputError(f"no structural analysis for mode '{label}' in coordinates '{coordinates}'")

    def to_dict(self) -> dict[str, Any]:
        """Plain lists, dicts, floats, ints, bools and strings (complex numbers as ``{re, im}``), YAML-able."""
        coords: dict[str, Any] = {}
        for m in self.modes:
            coords.setdefault(m.coordinates, {})[m.mode] = {"pbh": m.pbh.to_dict(), "kalman": m.kalman.to_dict()}
        pairs: dict[str, Any] = {c: [] for c in coords}
        for p in self.indistinguishable:
            pairs.setdefault(p.coordinates, []).append(p.to_dict())
        return {
            "scaled": self.scaled,
            "tolerances": {k: float(v) for k, v in self.tolerances},
            "coordinates": coords,
            "indistinguishable_pairs": pairs,
            "scaling": self.scaling.to_dict(),
        }

    def summary_rows(self) -> list[dict[str, str]]:
        """Rows for a terminal table; keys: mode, coordinates, rank, observable, detectable, unobservable."""
        rows = []
        for m in self.modes:
            unobs = "; ".join(e.describe() for e in m.pbh.unobservable) or "-"
            rows.append({
                "mode": m.mode,
                "coordinates": m.coordinates,
                "rank": f"{m.pbh.observability_rank}/{m.pbh.n_x}",
                "observable": "yes" if m.pbh.observable else "no",
                "detectable": "yes" if m.pbh.detectable else "no",
                "unobservable": unobs,
            })
        return rows


def analyse(
    params: PowertrainParams,
    *,
    tol: float = DEFAULT_RANK_TOL,
    eig_group_tol: float = DEFAULT_EIG_GROUP_TOL,
    weight_tol: float = DEFAULT_WEIGHT_TOL,
    stability_tol: float = DEFAULT_STABILITY_TOL,
    pair_tol: float = DEFAULT_PAIR_TOL,
    scaled: bool = True,
    coordinates: Sequence[str] = COORDINATES,
    tyre_speed_m_s: float | None = None,
) -> StructuralAnalysis:
    """Structural analysis of every mode of ``params`` in every coordinate set.

    Parameters
    ----------
    params
        Resolved powertrain parameters.
    tol, eig_group_tol, weight_tol, stability_tol
        Passed to :func:`pbh_observability` and :func:`kalman_observable_decomposition` (defaults 1e-9, 1e-6, 1e-6,
        1e-9).
    pair_tol : float, default :data:`DEFAULT_PAIR_TOL` (1e-9)
        Passed to :func:`indistinguishable_mode_pairs`.
    scaled : bool, default True
        Run the tests on the scaled matrices :math:`S_x^{-1} A S_x`, :math:`S_y^{-1} C S_x` (:func:`nominal_scaling`):
        same eigenvalues and ranks, better-conditioned rank decisions, dimensionless weights. The pairs are always
        compared in physical units.
    coordinates : sequence of str, default ``("paper", "observer")``
        Coordinate sets to analyse.
    tyre_speed_m_s : float, optional
        The observer coordinates' tyre load model, linearised at this speed (None: the constant-load model), as
        in :func:`models.mode_models.mode_models`.

    Returns
    -------
    StructuralAnalysis
    """
    from hybridcert.models.mode_models import mode_models  # the CasADi side, only when models are built

    scaling = nominal_scaling(params)
    entries = []
    pairs: list[IndistinguishablePair] = []
    for coords in coordinates:
        models = mode_models(params, coords, tyre_speed_m_s=tyre_speed_m_s if coords == "observer" else None)
        for mode in MODES:
            mm = models[mode]
            names = scaling.signal_names(coords)
            if mm.state_names != names.state_names or mm.output_names != names.output_names:
                raise StructureInputError(
                    f"{coords} coordinates: model signals {mm.state_names} / {mm.output_names} do not match the "
                    f"scaling's {names.state_names} / {names.output_names}"
                )
            if scaled:
                A, _, C, _ = scaling.scale_model(coords, mm.A, mm.B, mm.C, mm.F)
            else:
                A, C = mm.A, mm.C
            pbh = pbh_observability(A, C, mm.state_names, tol=tol, eig_group_tol=eig_group_tol,
                                    weight_tol=weight_tol, stability_tol=stability_tol)
            kd = kalman_observable_decomposition(A, C, tol=tol)
            entries.append(ModeStructure(mode=mode.label, coordinates=coords, pbh=pbh, kalman=kd))
        pairs.extend(indistinguishable_mode_pairs(models, tol=pair_tol))
    return StructuralAnalysis(
        modes=tuple(entries), indistinguishable=tuple(pairs), scaling=scaling, scaled=bool(scaled),
        tolerances=(("rank_tol", tol), ("eig_group_tol", eig_group_tol), ("weight_tol", weight_tol),
                    ("stability_tol", stability_tol), ("pair_tol", pair_tol)),
    )

