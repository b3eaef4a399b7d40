"""Two copies of the runtime observer on one log: the per-sample contraction of their difference, noise or not.

A decay record states that one step of a linear recursion contracts every vector in the record's P-norm:
``||M e||_P <= r ||e||_P`` (a deviation generator's ``A - L C``, a continuous-state estimator's steady loop). The
estimation error of the observer that runs obeys ``e+ = M e + w``: sensor noise, the unknown load rate and the
model's mismatch all enter ``w``, so the error itself cannot show the contraction once it is at its noise floor.
The difference of two copies of the same observer, run on the same measurements from estimates a small ``delta``
apart, has no ``w``: the noise, the inputs and the load rate are the same in both and cancel. So wherever both
copies run the same linear update (the same mode, the same gain, no switch), the step of the difference is the
step of the recursion the record certifies, exactly, with whatever the runtime really runs (its packed gains, the
models of the identified motor inertia, its mode decisions).

:func:`twin_steps` runs the copies sample by sample through :meth:`HybridStateObserver.step` and records, per
sample and per recursion, the difference's vector before and after the step and whether the step is one the
records speak of (:class:`TwinSteps`). The differences are kept small (``scale`` times the size of the estimate)
so that both copies take the same decisions, and are started again (a fresh random ``delta``) when they have
decayed to ``floor`` times that size, so that rounding never dominates; when the copies' decisions differ, the
second copy is replaced by a copy of the first and a new ``delta`` (a step after a restart starts from the new
difference, so it counts). An estimator's step at an identified switch of either copy (its reset and back-dated
re-run), or whose gain is a fractional tyre-load blend (the blend depends on the estimate, so the difference's step
is then not the record's linear map), is marked not comparable; the generators' steps are all comparable.

numpy only.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

ESTIMATORS = ("estimate", "nominal_estimate")
GENERATORS = ("contact_generator", "traverse_generator")
RECURSIONS = ESTIMATORS + GENERATORS
"""The states followed (the names of :meth:`HybridStateObserver.recursion_states`)."""

SCALE = 1e-5
"""The difference started, relative to ``1 +`` the size of the state (scaled units): small enough that both
copies take the same decisions (a difference is linear at any size; only the decisions see it)."""

FLOOR = 1e-8
"""A difference decayed below this, relative to ``1 +`` the size of the state, is started again: above it, the
rounding of the two copies (``~1e-16`` of the state, through a few dozen operations) moves a step's ratio by less
than ``1e-6``."""

ROUNDING_ALLOWANCE = 1e-5
"""What rounding may add to a measured step ratio (relative to it, and absolute): ten times what the copies'
rounding can move a ratio by with differences above :data:`FLOOR`."""


@dataclass(frozen=True)
class TwinSteps:
    """The differences of two copies of one observer, per sample ``k`` (the step from after sample ``k - 1``'s
    update to after sample ``k``'s).

    Attributes
    ----------
    before, after : dict of str to (N, n) array
        Per recursion (:data:`RECURSIONS`), the difference (second copy minus first, scaled coordinates) entering
        step ``k`` and leaving it.
    comparable : dict of str to (N,) bool array
        Per recursion, whether step ``k`` is the recursion's own linear step in both copies: for the generators
        every step but the first sample's; for the estimators no identified switch in either copy, and the same
        update in both: the same mode and gain, and a tyre-load blend of exactly 0 or 1.
    mode : (N,) object array
        The mode of step ``k``'s estimator update (the first copy's; where comparable, the second's too).
    entry : (N,) bool array
        Whether that update ran the entry schedule's gain.
    blend : (N,) array
        Its tyre-load blend ``lambda`` (0 with the entry schedule).
    restarts, divergences : int
        How often a difference was started again after decaying, and how often the copies' decisions differed (the
        second copy was then replaced).
    """

    before: dict[str, np.ndarray]
    after: dict[str, np.ndarray]
    comparable: dict[str, np.ndarray]
    mode: np.ndarray
    entry: np.ndarray
    blend: np.ndarray
    restarts: int
    divergences: int

    def ratios(self, name: str, P: np.ndarray, select: np.ndarray, basis: np.ndarray | None = None) -> np.ndarray:
        """The steps' ratios ``||W^T d_after||_P / ||W^T d_before||_P`` of recursion ``name`` at the comparable
        samples in ``select`` (``W`` = ``basis``, default the identity: the record's coordinates)."""
        use = self.comparable[name] & np.asarray(select, dtype=bool)
        b, a = self.before[name][use], self.after[name][use]
        if basis is not None:
            b, a = b @ basis, a @ basis
        nb = np.sqrt(np.maximum(np.einsum("ij,jk,ik->i", b, P, b), 0.0))
        na = np.sqrt(np.maximum(np.einsum("ij,jk,ik->i", a, P, a), 0.0))
        ok = nb > 0
        return na[ok] / nb[ok]


def _size(v: np.ndarray) -> float:
    return 1.0 + float(np.sqrt(v.dot(v)))


def _delta(rng: np.random.Generator, base: np.ndarray, basis: np.ndarray | None) -> np.ndarray:
    """A random difference of norm ``SCALE (1 + ||base||)``, in the span of ``basis`` when given."""
    if basis is None:
        v = rng.standard_normal(base.size)
    else:
        v = basis @ rng.standard_normal(basis.shape[1])
    n = float(np.sqrt(v.dot(v)))
    return v * (SCALE * _size(base) / n) if n > 0 else v


def twin_steps(observer: Any, columns: Mapping[str, Sequence[float]], *, seed: int = 0,
               bases: Mapping[str, np.ndarray] | None = None) -> TwinSteps:
    """Run ``observer`` (a fresh :class:`~hybridcert.observer.runtime.HybridStateObserver`) and a copy of it over
    ``columns`` and follow their difference.

    Parameters
    ----------
    observer
        The first copy, not yet run (the second is made from it after the first sample).
    columns
        ``T_m_ref_N_m``, ``T_m_N_m``, ``omega_m_rad_s``, ``omega_w_rad_s``, ``p_FW_Pa`` per sample (missing samples
        held at the last valid value, as :meth:`~HybridStateObserver.run` holds them).
    seed
        Seed of the random directions of the differences.
    bases
        Per mode label, the estimator's observable basis ``W`` (scaled coordinates): an estimator's difference is
        started in the span of the basis of the mode it is in, where the records measure it.

    Returns
    -------
    TwinSteps
    """
    from hybridcert.observer.runtime import hold_last_valid

    names = ("T_m_ref_N_m", "T_m_N_m", "omega_m_rad_s", "omega_w_rad_s", "p_FW_Pa")
    data = np.column_stack([np.asarray(columns[n], dtype=float) for n in names])
    if not np.all(np.isfinite(data)):
        data = hold_last_valid(data)
    n = data.shape[0]
    rng = np.random.default_rng(seed)
    first = observer
    sizes = {name: v.size for name, v in first.recursion_states().items()}
    before = {name: np.zeros((n, m)) for name, m in sizes.items()}
    after = {name: np.zeros((n, m)) for name, m in sizes.items()}
    comparable = {name: np.zeros(n, dtype=bool) for name in sizes}
    mode = np.empty(n, dtype=object)
    entry = np.zeros(n, dtype=bool)
    blend = np.zeros(n)
    restarts = divergences = 0
    rows = data.tolist()
    second = None
    views = first.recursion_states()
    # without the motor inertia identified, the nominal estimate is the estimate itself (one state, two names)
    shared = bool(np.shares_memory(views["nominal_estimate"], views["estimate"]))
    for k, row in enumerate(rows):
        if second is None:
            first.step(*row)
            second = _copy(first)
            _restart(first, second, rng, bases, RECURSIONS, shared)
            mode[k], entry[k], blend[k] = first.last_update
            continue
        sa, sb = first.recursion_states(), second.recursion_states()
        for name in RECURSIONS:
            before[name][k] = sb[name] - sa[name]
        switches = (len(first.switch_events), len(second.switch_events))
        first.step(*row)
        second.step(*row)
        ua, ub = first.last_update, second.last_update
        mode[k], entry[k], blend[k] = ua
        sa, sb = first.recursion_states(), second.recursion_states()
        for name in RECURSIONS:
            after[name][k] = sb[name] - sa[name]
        same = ua[:2] == ub[:2] and first.switch_events == second.switch_events
        switched = switches != (len(first.switch_events), len(second.switch_events))
        for name in GENERATORS:
            comparable[name][k] = True
        steady_step = same and not switched and ua[2] == ub[2] and ua[2] in (0.0, 1.0)
        for name in ESTIMATORS:
            comparable[name][k] = steady_step
        if not same:
            divergences += 1
            second = _copy(first)
            _restart(first, second, rng, bases, RECURSIONS, shared)
            continue
        due = [name for name in RECURSIONS
               if math.sqrt(float(after[name][k].dot(after[name][k]))) < FLOOR * _size(sa[name])
               or (name in ESTIMATORS and switched)]
        if due:
            restarts += 1
            _restart(first, second, rng, bases, due, shared)
    return TwinSteps(before=before, after=after, comparable=comparable, mode=mode, entry=entry, blend=blend,
                     restarts=restarts, divergences=divergences)


def _copy(observer: Any) -> Any:
    """A copy of ``observer`` sharing its packed (read-only) arrays."""
    memo = {id(observer.packed): observer.packed}
    return copy.deepcopy(observer, memo)


def _restart(first: Any, second: Any, rng: np.random.Generator, bases: Mapping[str, np.ndarray] | None,
             names: Sequence[str], shared: bool) -> None:
    """Set the second copy's states ``names`` to the first's plus a fresh random difference."""
    sa, sb = first.recursion_states(), second.recursion_states()
    basis = None if bases is None else bases.get(str(first.mode))
    for name in names:
        if shared and name == "nominal_estimate":
            continue  # the same state as the estimate
        sb[name][:] = sa[name] + _delta(rng, sa[name], basis if name in ESTIMATORS else None)
