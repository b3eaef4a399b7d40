"""The in-stay decay of the estimators over the motor inertia's interval: one P per mode in which every closed loop
the runtime may run contracts (cvxpy + Clarabel; ``check`` re-verifies it in numpy).

With the motor inertia identified (:mod:`hybridcert.certificates.motor_inertia`), a steady update runs
``A(s) - ((1 - lambda) G + lambda G_loaded) C`` with ``A(s)`` on the segment from the file's model to the estimator
model at either end of the interval. That matrix is bilinear in ``(lambda, s)``, so it is a convex combination of
the closed loops at the vertices ``{A_low, A, A_high} x {G, G_loaded}``; ``M -> ||P^(1/2) M P^(-1/2)||_2`` is
convex, so a contraction ``r`` at every vertex holds for every blend and every inertia in the interval. For each
mode this finds the least such ``r`` (bisection on the LMIs ``M_v^T P M_v <= r^2 P``, ``I <= P <= kappa I``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hybridcert.certificates.motor_inertia import MARGIN, closed_loops, vertex_contraction

CONDITION_MAX = 1e4
"""``I <= P <= CONDITION_MAX I``."""
BISECTION_STEPS = 12


class _Feasibility:
    """The LMIs ``r^2 P - M_v^T P M_v >= 0``, ``I <= P <= kappa I`` as one cvxpy problem with ``r^2`` a parameter
    (compiled once, solved per bisection step)."""

    def __init__(self, Ms: list[np.ndarray]):
        import cvxpy as cp

        n = Ms[0].shape[0]
        self._cp = cp
        self.P = cp.Variable((n, n), symmetric=True)
        self.r2 = cp.Parameter(nonneg=True)
        cons = [self.P >> np.eye(n), self.P << CONDITION_MAX * np.eye(n)]
        cons += [self.r2 * self.P - M.T @ self.P @ M >> 0 for M in Ms]
        self.problem = cp.Problem(cp.Minimize(0), cons)

    def __call__(self, r: float) -> np.ndarray | None:
        self.r2.value = r * r
        try:
            self.problem.solve(solver="CLARABEL")
        except self._cp.error.SolverError:
            return None
        if self.problem.status != "optimal":
            return None
        value = np.asarray(self.P.value, dtype=float)
        return 0.5 * (value + value.T)


def inertia_decay(doc: Any, section: dict[str, Any]) -> dict[str, dict[str, Any]] | None:
    """Per mode ``{"P": ..., "contraction": r}``, or None when some mode has no contracting P over the interval
    (then the section claims no decay)."""
    out: dict[str, dict[str, Any]] = {}
    done: list[tuple[list[np.ndarray], dict[str, Any]]] = []
    for label, mode in doc.modes.items():
        Ms = closed_loops(mode, section["A_low"][label], section["A_high"][label])
        same = next((v for k, v in done if len(k) == len(Ms)
                     and all(np.array_equal(a, b) for a, b in zip(k, Ms, strict=True))), None)
        if same is not None:  # the contact modes share their estimator
            out[label] = same
            continue
        lo = max(float(np.max(np.abs(np.linalg.eigvals(M)))) for M in Ms)
        hi = 1.0
        best = None
        feasible = _Feasibility(Ms)
        for _ in range(BISECTION_STEPS):
            mid = 0.5 * (lo + hi)
            P = feasible(mid)
            if P is None:
                lo = mid
            else:
                hi, best = mid, P
        if best is None:
            return None
        r = vertex_contraction(best, Ms) + MARGIN
        if not r < 1.0:
            return None
        entry = {"P": best.tolist(), "contraction": r}
        out[label] = entry
        done.append((Ms, entry))
    return out
