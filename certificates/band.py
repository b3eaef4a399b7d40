"""The certified T_hs error band: a per-sample bound on ``|T_hs - T_hs^|`` in N m, given the time since the last
identified switch, for the observer that runs (discrete family; numpy only).

The bound is componentwise and worst case over bounded disturbances (docs/certificates.md, "The T_hs error band").
The estimation error of the runtime estimator, ``e = x - x^`` in the scaled coordinates, obeys per sample

.. math::

    e_{k+1} = F_k e_k - G_k v_k + f\\,(d_k - d_0) + \\big[(A_j - A_i) x_k + (B_j - B_i) u_k\\big]

with ``F_k = A - G_k C`` the closed loop the runtime uses (the entry schedule ``G_entry[age]``, then a blend
``(1 - lambda) G + lambda G_loaded`` with ``lambda`` in [0, 1] chosen by the runtime on every sample), the sensor
noise ``|v_c| <= n_c`` per channel (``noise_sigmas`` standard deviations plus half a quantum), the load-rate
residual ``|d - d0| <= d_bar`` and, only while the observer runs mode i and the plant is in mode j, the mismatch:
entering contact (at most the detection delay) with ``x, u`` in the envelope boxes; leaving it (for any time, until
the loss is identified) in the form :func:`loss_window_bounds` gives it, bounded by the contact law's torque at the
plant's motion. Every entry of ``e_k`` is then a sum of terms
``c^T Pi X w`` over products ``Pi`` of closed loops; each is multi-affine in the blends, so its largest magnitude
over every blend sequence is attained at a sequence of vertices (``lambda`` 0 or 1). For up to ``head`` samples of
lag the vertex sequences are enumerated exactly; beyond, the product is bounded in the real modal coordinates of
the mean steady closed loop, ``|T^-1 Pi T| <= Psi_l``, with ``Psi`` the elementwise largest product of up to
``block`` samples and ``Psi_(l + block) <= Psi_l Psi_block``, whose spectral radius must be below 1 (the tail of
the infinite sums is then a geometric series of matrices).

Per mode this gives, for every age ``tau`` after the observer's entry, a bound ``|e(tau)| <= T(tau) b0 + h(tau)``
with ``b0`` the box of the error at the entry. The boxes at the entries are the least fixed point of one cycle:
the stay (of at least ``D - Delta`` after the observer's switch: a loss of contact identified late must leave the
traverse that much), the wrong-mode window (leaving contact, of any length: the contact stay goes on, forced by
the contact law's torque ``|s| <= loss_window_torque_N_m``; entering it, at most ``Delta`` with the plant's T_hs
jump at the impact), and the runtime's reset at the observer's switch (``T_hs^ := 0`` into the traverse; into
contact ``T_hs^ := c (omega_m^ / i - omega_w^)`` after the impact's evidence, or no reset after the timeout). The
start is an entry into contact with the error box of the start-up (the measured states' noise, the envelope's T_hs
and T_load).

The margin. The iteration ``B := max(cycle(B), B)`` settles to about 1e-13; the settled boxes are then inflated by a
margin, and the certificate is the check ``cycle(B) <= B`` on the inflated boxes, in floating point (a box entry
with no forcing of its own is a fixed point of a homogeneous map, which only a margin on the others makes strict).
The margin is first uniform: 1e-9 of each entry and of the largest entry of all boxes. One cycle multiplies it by
the cycle's box gain (the cycle without forcing of an all-ones box, infinity norm): 0.448 on the default file, but
3.58 on the undamped single-shaft van (its short stay exits before the transient has decayed, into a window whose
mismatch reaches the next traverse entry's T_load), where the grown margin exceeds that entry's own and the check
fails although the cycle contracts over two cycles. Only then is the margin shaped: the same 1e-9 of the largest
entry times ``v = (I - M)^-1 1 = 1 + M 1 + M^2 1 + ...`` (between 1 and 11.2 on the van), with ``M >= 0`` the
cycle's linear bound on the 15 stacked box entries (the entrywise largest of its branches' matrices, so that
``cycle(B + d) <= cycle(B) + M d`` for ``d >= 0``; its spectral radius must be below 1). As ``M v = v - 1``, one
cycle returns a margin ``eps v`` (``eps`` that 1e-9 of the largest entry) as at most ``eps (v - 1)``: ``eps`` below
itself in every entry, room for the settled boxes' residue. The check is the same and still decides. A file whose
uniform margin passes (the default) keeps its band bit for bit, and which margin is used depends on the gain file
alone, so that ``check`` rebuilds the boxes synthesis stored.

What the runtime outputs, per sample (``T_hs_band_N_m``):

- in contact, ``band[mode][age]`` (the last entry for every later age); from a sample at which the plant may be in
  the gap (``side T_hs^`` within the band plus ``loss_step_N_m``, the most T_hs is at the last sample in contact),
  and for as long as ``side T_hs^`` stays within the band plus ``loss_margin_N_m`` (what the plant in the gap, not
  identified, allows), at least ``|T_hs^|``: the plant's T_hs is then 0;
- in the traverse, at least the window's bound ``traverse_window_N_m`` (the plant may be at a flank, not yet
  identified, or never have left it).

Any sequence of identified modes. The runtime holds each identified mode for ``switch_possible_after_samples``
(D - Delta) after each switch, so every observer stay lasts at least that long, as the cycle counts. Within a stay
the plant may be in either mode at any sample: the windows' forcings are summed over every lag, which bounds a
forcing on any set of samples, and the band above covers the T_hs the plant has then. So the band assumes nothing of
the identification (its delay, an early or a wrong switch, the plant's dwell), only that the windows' torques stay
within their bounds on every sample with a wrong estimated mode (``verify`` measures them there).

With a parameter box (``parameter_box``), the same cycle with the parameter error's forcing on every sample
(:mod:`~hybridcert.certificates.parameter_forcing`) gives the band over the box (``robust``), which the runtime then
outputs in place of the nominal tables (same loss margin and latch).

``T_hs_std_N_m`` is the standard deviation of the T_hs error of the filter's own error covariance (its process
and sensor noise), propagated through the entry schedule from the entry covariance and the resets, steady after;
with the tyre-load schedule it is blended like the gain. It is a calibrated statistic, not a bound.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np

from hybridcert.certificates import bounds, closed_form, parameter_box
from hybridcert.certificates.parameter_forcing import channel_forcing, channel_items, forcing_data

HEAD_SAMPLES = 12
"""Lags enumerated exactly over every blend sequence (2^12 vertex sequences; 14 tightens the steady band by 7 %
at 3 times the cost)."""
BLOCK_SAMPLES = 16
"""Length of the block whose elementwise worst product bounds longer products in modal coordinates."""
TABLE_SAMPLES_MAX = 400
"""The longest band table per mode [samples]: after it, its last entry holds for every later age."""
WINDOW_LAGS = TABLE_SAMPLES_MAX
"""Lags of a window's response summed one by one; the rest by the block bound's geometric tail."""
TABLE_SETTLED_RTOL = 1e-3
"""A table ends once its transient is below this fraction of its steady value."""
FIXED_POINT_ITERATIONS = 200
FIXED_POINT_INFLATION = 1e-9
"""The entry boxes are inflated by this fraction (of themselves and of their largest entry, uniform or shaped:
module docstring, "The margin") before the invariance check ``cycle(B) <= B``."""
BAND_RTOL = 1e-9
"""``check`` compares a stored band with the rebuilt one to this relative tolerance (rounding of the sums)."""

CONTACT_LABELS = ("negative_contact", "positive_contact")
TRAVERSE = "traverse"

Boxes = dict[str, np.ndarray]
"""Per mode, the box of the scaled error ``|e| <= b`` (componentwise) at the observer's entry into it."""


class BandError(ValueError):
    """The band cannot be certified (a block bound does not contract, or the cycle has no invariant box)."""


# ---------------------------------------------------------------------------------------------------------------
# products over blend sequences


def real_modal_basis(F: np.ndarray) -> np.ndarray:
    """A real basis in which ``F`` is block diagonal (real and imaginary parts of its eigenvectors), columns of
    unit length; the identity when ``F`` is defective (ill-conditioned eigenvectors)."""
    w, V = np.linalg.eig(F)
    n = F.shape[0]
    cols: list[np.ndarray] = []
    used: set[int] = set()
    for k in np.argsort(-np.abs(w), kind="stable"):
        k = int(k)
        if k in used:
            continue
        used.add(k)
        if abs(w[k].imag) > 1e-12 * max(1.0, abs(w[k])):
            partner = min((j for j in range(n) if j not in used), key=lambda j: abs(w[j] - np.conj(w[k])))
            used.add(partner)
            cols += [V[:, k].real, V[:, k].imag]
        else:
            cols.append(V[:, k].real)
    T = np.column_stack(cols)
    T = T / np.linalg.norm(T, axis=0)
    if np.linalg.cond(T) > 1e8:
        return np.eye(n)
    return T


def _enumerate(vertices: list[np.ndarray], X: np.ndarray, steps: int) -> Iterator[np.ndarray]:
    """``{Pi X}`` for 0..steps samples: every product of that many vertex closed loops applied to ``X``.

    Parameters
    ----------
    vertices : list of (n, n) numpy.ndarray
        The closed loops.
    X : (n, c) numpy.ndarray
        What the products act on.
    steps : int
        The longest product.

    Yields
    ------
    numpy.ndarray
        Per lag ``L = 0..steps`` the array ``(S, c, n)`` of the ``S = len(vertices)^L`` products, transposed:
        ``stack[s] = (Pi_s X)^T``. A step is then one matrix product ``stack @ V^T`` per vertex on every sequence at
        once (:func:`_times_transposed`).
    """
    cur = np.array(np.asarray(X, dtype=float).T)[None]
    yield cur
    for _ in range(steps):
        S = cur.shape[0]
        nxt = np.empty((len(vertices) * S, *cur.shape[1:]))
        for a, V in enumerate(vertices):
            _times_transposed(cur, V, nxt[a * S:(a + 1) * S])
        cur = nxt
        yield cur


PRODUCT_ROWS = 8192
"""Rows per matrix product in :func:`_times_transposed`: a product ``(8192, n) @ (n, n)`` runs on one BLAS thread
(OpenBLAS splits one above ``m n k = 262 144``; with the cores busy with other work the threads cost more than they
save, 2 to 3 times the time of the whole band on two shared cores)."""


def _times_transposed(stack: np.ndarray, V: np.ndarray, out: np.ndarray) -> np.ndarray:
    """``out[s] = stack[s] @ V^T`` for a stack ``(S, c, n)`` (``(V Pi_s X)^T``), by blocks of
    :data:`PRODUCT_ROWS` rows of the flattened ``(S c, n)``: each row of the product is that of the whole one."""
    n = stack.shape[-1]
    rows = stack.reshape(-1, n)
    dest = out.reshape(-1, n)
    Vt = V.T
    for a in range(0, rows.shape[0], PRODUCT_ROWS):
        np.matmul(rows[a:a + PRODUCT_ROWS], Vt, out=dest[a:a + PRODUCT_ROWS])
    return out


def _largest_abs(stack: np.ndarray) -> np.ndarray:
    """The entrywise largest ``|Pi X|`` over the sequences of a stack of :func:`_enumerate`, as ``(n, c)``."""
    return np.maximum(stack.max(axis=0), -stack.min(axis=0)).T


class _Weighting:
    """The weighted sums ``|Pi X| w`` of several injections ``(Xs, w)`` laid side by side in the columns of ``X``.

    A variant is one ``X`` of an injection's ``Xs`` (the injection at one blend vertex): its bound is
    ``sum_k |Pi X[:, k]| w[k]`` over its own columns, in their order; an injection's bound is the largest over its
    variants (which are adjacent).
    """

    def __init__(self, items: list[tuple[list[np.ndarray], np.ndarray]], n: int):
        blocks: list[np.ndarray] = []
        scale: list[np.ndarray] = []
        owners: list[int] = []
        for j, (Xs, w) in enumerate(items):
            for X in Xs:
                X = np.asarray(X, dtype=float)
                blocks.append(X)
                scale.append(np.broadcast_to(np.asarray(w, dtype=float), (X.shape[1],)))
                owners.append(j)
        self.n, self.n_items = n, len(items)
        self.X = np.hstack(blocks) if blocks else np.zeros((n, 0))
        self.w = np.concatenate(scale)[:, None] if scale else np.zeros((0, 1))
        widths = [X.shape[1] for X in blocks]
        starts = np.cumsum([0, *widths[:-1]]).astype(int) if widths else np.zeros(0, dtype=int)
        # one-column variants are read off the largest weighted column; the others sum their columns first
        self.single = [v for v, w in enumerate(widths) if w == 1]
        self.single_columns = [int(starts[v]) for v in self.single]
        self.wide = [(v, int(starts[v]), w) for v, w in enumerate(widths) if w != 1]
        self.n_variants = len(widths)
        self.firsts = [v for v, j in enumerate(owners) if v == 0 or owners[v - 1] != j]
        self.with_variants = [owners[v] for v in self.firsts]

    def largest(self, stack: np.ndarray) -> np.ndarray:
        """``(items, n)``: per injection the entrywise largest weighted sum over the sequences of a stack
        ``(S, c, n)`` of :func:`_enumerate`."""
        out = np.zeros((self.n_items, self.n))
        if not self.firsts:
            return out
        w = self.w[:, 0]
        best = np.zeros((self.n_variants, self.n))
        if self.single:  # max_s |x_s| w = (max_s |x_s|) w for w >= 0, in floating point too (rounding is monotone)
            cols = self.single_columns
            top = np.maximum(stack.max(axis=0), -stack.min(axis=0))
            best[self.single] = top[cols] * w[cols, None]
        for v, start, width in self.wide:
            if width:
                total = np.abs(stack[:, start]) * w[start]
                for k in range(start + 1, start + width):
                    total += np.abs(stack[:, k]) * w[k]
                best[v] = total.max(axis=0)
        out[self.with_variants] = np.maximum(np.maximum.reduceat(best, self.firsts, axis=0), 0.0)
        return out


@dataclass(frozen=True)
class SteadyPolytope:
    """The steady closed loops of one mode (one or two vertices) and the block bounds of their products."""

    vertices: tuple[np.ndarray, ...]
    T: np.ndarray
    T_abs: np.ndarray
    T_inv: np.ndarray
    psi: tuple[np.ndarray, ...]  # Psi_l, l = 0..len-1, bounds of |T^-1 Pi_l T|
    block: int
    M_inv_sum: np.ndarray  # (I - Psi_block)^-1
    block_radius: float

    @classmethod
    def build(cls, vertices: list[np.ndarray], n_psi: int, block: int = BLOCK_SAMPLES) -> SteadyPolytope:
        mean = sum(vertices) / len(vertices)
        T = real_modal_basis(mean)
        T_inv = np.linalg.inv(T)
        Z = [T_inv @ V @ T for V in vertices]
        n = T.shape[0]
        exact = [_largest_abs(p) for p in _enumerate(Z, np.eye(n), block)]
        psi = list(exact)
        M = exact[block]
        half = exact[block // 2]
        for l_ in range(block + 1, max(n_psi, 2 * block + 1) + 1):
            cands = [psi[l_ - block] @ M, M @ psi[l_ - block], psi[l_ - 1] @ exact[1],
                     psi[l_ - block // 2] @ half]
            psi.append(np.minimum.reduce(cands))
        radius = float(max(abs(np.linalg.eigvals(M))))
        if not radius < 1.0:
            raise BandError(f"the block bound of the steady products does not contract (spectral radius "
                            f"{radius:.4g} >= 1 over {block} samples)")
        return cls(tuple(vertices), T, np.abs(T), T_inv, tuple(psi), block,
                   np.linalg.inv(np.eye(n) - M), radius)

    def lag_bounds(self, Xs: list[np.ndarray], w: np.ndarray, n_lags: int, head: int = HEAD_SAMPLES
                   ) -> tuple[np.ndarray, np.ndarray]:
        """Bounds ``R[L, i] >= sup |e_i^T Pi_L X| w`` over every product ``Pi_L`` of L steady closed loops and
        every ``X`` of ``Xs`` (the injection at its blend vertices), for L < ``n_lags``, and a bound on
        ``sum_(L >= n_lags) R[L]`` (:meth:`lag_bounds_many` of one injection)."""
        return self.lag_bounds_many([(Xs, w)], n_lags, head)[0]

    def lag_bounds_many(self, items: list[tuple[list[np.ndarray], np.ndarray]], n_lags: int,
                        head: int = HEAD_SAMPLES) -> list[tuple[np.ndarray, np.ndarray]]:
        """:meth:`lag_bounds` of several injections ``(Xs, w)`` over one enumeration of the vertex sequences.

        For lags up to ``head`` every vertex sequence is enumerated (exact: each entry of ``Pi_L X`` is
        multi-affine in the blends); beyond, ``|e_i^T Pi_L X| w <= |T| Psi_(L - head) u`` with ``u`` the
        elementwise largest ``|T^-1 Pi_head X| w``; the sum over ``L >= n_lags`` by the block bound's geometric
        series.
        """
        n = self.T.shape[0]
        single = len(self.vertices) == 1
        h = min(n_lags - 1, 4 * n_lags if single else head)
        weighting = _Weighting(items, n)
        R = np.zeros((len(items), n_lags, n))
        last = weighting.X.T[None]
        for L, stack in enumerate(_enumerate(list(self.vertices), weighting.X, h)):
            R[:, L] = weighting.largest(stack)
            last = stack
        U = weighting.largest(_times_transposed(last, self.T_inv, np.empty_like(last)))
        l1 = n_lags - h
        S = sum(self._psi(l_) for l_ in range(l1, l1 + self.block))
        tail_map = self.T_abs @ S @ self.M_inv_sum
        for L in range(h + 1, n_lags):
            R[:, L] = (self.T_abs @ (self._psi(L - h) @ U.T)).T
        tails = (tail_map @ U.T).T
        return [(R[j], tails[j]) for j in range(len(items))]

    def _psi(self, l_: int) -> np.ndarray:
        psi = self.psi
        if l_ < len(psi):
            return psi[l_]
        q, r = divmod(l_ - (len(psi) - 1), self.block)
        out = psi[-1]
        M = psi[self.block]
        for _ in range(q):
            out = out @ M
        return out @ psi[r] if r else out


# ---------------------------------------------------------------------------------------------------------------
# one mode's stay and window


@dataclass(frozen=True)
class StayBounds:
    """``|e(tau)| <= T(tau) b0 + noise(tau) + load(tau)`` for ages ``tau < N``; the last entry bounds every later
    age. ``T_sup``/``h_sup``: the elementwise largest over ages ``>= n_right`` (the exit, whenever it comes)."""

    transient: np.ndarray  # (N, n, n)
    noise: np.ndarray  # (N, n)
    load: np.ndarray  # (N, n)
    T_sup: np.ndarray  # (n, n)
    noise_sup: np.ndarray
    load_sup: np.ndarray
    param: np.ndarray  # (N, n): the plant's parameter error (0 without a box)
    param_sup: np.ndarray


@dataclass(frozen=True)
class ModeSystem:
    """One mode of the runtime estimator, in the scaled coordinates, with the bounds of its disturbances."""

    label: str
    A: np.ndarray
    C: np.ndarray
    G: np.ndarray
    G_entry: tuple[np.ndarray, ...]
    G_loaded: np.ndarray | None
    f: np.ndarray  # (n,) load-rate input per (N m/s)
    plant_A: np.ndarray
    plant_B: np.ndarray
    # the plant's parameter error inside a box, per sample: additive injections (matrices whose columns are the
    # forcing channels' sampled directions, and their amplitude bounds: parameter_forcing.channel_items); empty
    # for the nominal plant
    param_items: tuple[tuple[tuple[np.ndarray, ...], np.ndarray], ...] = ()

    @property
    def steady_vertices(self) -> list[np.ndarray]:
        out = [self.A - self.G @ self.C]
        if self.G_loaded is not None:
            out.append(self.A - self.G_loaded @ self.C)
        return out

    @property
    def steady_gains(self) -> list[np.ndarray]:
        return [self.G] + ([self.G_loaded] if self.G_loaded is not None else [])


def stay_bounds(mode: ModeSystem, poly: SteadyPolytope, n_bar: np.ndarray, d_bar: float, n_table: int,
                n_right: int) -> StayBounds:
    """The bounds of a stay in ``mode`` from the observer's entry (age 0): the entry schedule exactly, then the
    steady polytope (:meth:`SteadyPolytope.lag_bounds`)."""
    n = mode.A.shape[0]
    m = len(mode.G_entry)
    sched = [mode.A - G @ mode.C for G in mode.G_entry]
    f = mode.f[:, None]
    # Phi(tau, s) = F_(tau-1) ... F_s over the schedule, each product formed once: F_(tau-1) Phi(tau - 1, s)
    products: dict[tuple[int, int], np.ndarray] = {}

    def phi(tau: int, s: int) -> np.ndarray:
        if tau <= s:
            return np.eye(n)
        out = products.get((tau, s))
        if out is None:
            out = products[(tau, s)] = sched[tau - 1] @ phi(tau - 1, s)
        return out

    N = n_table
    trans = np.zeros((N, n, n))
    noise = np.zeros((N, n))
    load = np.zeros((N, n))
    param = np.zeros((N, n))
    for tau in range(min(m, N - 1) + 1):
        trans[tau] = np.abs(phi(tau, 0))
        for s in range(tau):
            noise[tau] += np.abs(phi(tau, s + 1) @ mode.G_entry[s]) @ n_bar
            load[tau] += np.abs(phi(tau, s + 1) @ f)[:, 0] * d_bar
            for Xs, w in mode.param_items:
                param[tau] += np.max([np.abs(phi(tau, s + 1) @ X) @ w for X in Xs], axis=0)
    n_lags = N - m
    if n_lags > 1:
        # one enumeration for every injection: the transient's columns of Phi(m, 0), the schedule's injections
        # carried to the schedule's end, and the steady injections (noise at both blend vertices, the load rate)
        P0 = phi(m, 0)
        items: list[tuple[list[np.ndarray], np.ndarray]] = [([P0[:, [j]]], np.ones(1)) for j in range(n)]
        for s in range(m):
            Ps = phi(m, s + 1)
            items += [([Ps @ mode.G_entry[s]], n_bar), ([Ps @ f], np.array([d_bar]))]
        items += [(mode.steady_gains, n_bar), ([f], np.array([d_bar]))]
        n_base = len(items)
        # the parameter error injected in the schedule, carried to its end as one box (|Pi Ps X| w <= |Pi| |Ps X|
        # w), then in the steady part
        sched_box = np.zeros(n)
        for s in range(m):
            Ps = phi(m, s + 1)
            for Xs, w in mode.param_items:
                sched_box += np.max([np.abs(Ps @ X) @ w for X in Xs], axis=0)
        param_items = ([([np.eye(n)], sched_box)] if mode.param_items else []) + [
            (list(Xs), w) for Xs, w in mode.param_items]
        items += param_items
        res = poly.lag_bounds_many(items, n_lags)
        # the transient; the last entry bounds every age >= N - 1 by the last lag and the tail sum
        for j in range(n):
            R, tail = res[j]
            trans[m:, :, j] = R
            trans[N - 1, :, j] = R[-1] + tail
        last_noise = np.zeros(n)
        last_load = np.zeros(n)
        # the schedule's injections (tau = m + L, L >= 1)
        for s in range(m):
            (Rn, tn), (Rl, tl) = res[n + 2 * s], res[n + 2 * s + 1]
            noise[m + 1:] += Rn[1:]
            last_noise += Rn[-1] + tn
            load[m + 1:] += Rl[1:]
            last_load += Rl[-1] + tl
        # the steady injections: lag L = tau - 1 - s, summed over s; every later age by the total
        (Rn, tn), (Rl, tl) = res[n_base - 2], res[n_base - 1]
        noise[m + 1:] += np.cumsum(Rn, axis=0)[: N - m - 1]
        last_noise += Rn.sum(axis=0) + tn
        load[m + 1:] += np.cumsum(Rl, axis=0)[: N - m - 1]
        last_load += Rl.sum(axis=0) + tl
        noise[N - 1] = np.maximum(noise[N - 1], last_noise)
        load[N - 1] = np.maximum(load[N - 1], last_load)
        q = len(mode.param_items)
        if q:
            R, t = res[n_base]  # the schedule's injections, from its end (tau = m + L, L >= 1)
            param[m + 1:] += R[1:]
            last_param = R[-1] + t
            for j in range(q):
                R, t = res[n_base + 1 + j]
                param[m + 1:] += np.cumsum(R, axis=0)[: N - m - 1]
                last_param += R.sum(axis=0) + t
            param[N - 1] = np.maximum(param[N - 1], last_param)
    lo = min(n_right, N - 1)
    return StayBounds(trans, noise, load, trans[lo:].max(axis=0), noise[lo:].max(axis=0), load[lo:].max(axis=0),
                      param, param[lo:].max(axis=0))


@dataclass(frozen=True)
class WindowBounds:
    """A wrong-mode window (observer in mode i, plant in j, for any time until the observer identifies j): at the
    identification ``|e_v| <= b_exit + mismatch`` for the error ``e_v`` to the plant's state with its T_hs
    replaced by what mode i's model takes it to be (the stay's exit box already holds for any length, noise and
    load rate included, and the plant's parameter error inside a box: :mod:`~hybridcert.certificates.
    parameter_forcing`, "The windows"), and ``|e - e_v| <= offset``."""

    mismatch: np.ndarray  # the response to the window's torque forcing, summed over every lag
    offset: np.ndarray  # the T_hs the error differs by (the torque bound on e_hs)


def torque_window_bounds(observer: ModeSystem, poly: SteadyPolytope, i_hs: int, torque: float,
                         forcing: tuple[np.ndarray, np.ndarray], n_lags: int) -> WindowBounds:
    """Bounds of the error a wrong-mode window adds until the observer identifies the plant's mode, for a window
    of any length (the observer's stay goes on: the stay's own bounds hold for any length).

    Leaving contact (observer in contact, plant in the gap): the plant's state with its T_hs (0) replaced by ``s``,
    the torque the contact law gives at the plant's motion (``k`` times the lash opened plus ``c`` times its opening
    speed; 0 at the loss), obeys the contact model exactly in continuous time, forced by ``-A_c e_hs s(t)``.
    Entering contact (observer in the traverse, plant in contact): the plant's state with its T_hs replaced by 0
    obeys the traverse model, forced by ``g T_hs(t)``, ``g`` the contact model's T_hs column on the other states.
    Either forcing is, over a sample, inside :func:`window_forcing`'s directions and box times ``|torque|``; the
    response is summed over every lag (finite whatever the window's length) and the error differs from ``e_v`` by
    the torque on T_hs (``offset``): the reset into the traverse removes it, the impact reset replaces T_hs^, after
    the flank timeout it stays."""
    n = observer.A.shape[0]
    directions, box = forcing
    items: list[tuple[list[np.ndarray], np.ndarray]] = [([directions[:, [j]]], np.array([torque]))
                                                         for j in range(directions.shape[1])]
    items.append(([np.diag(box)], np.full(n, torque)))
    res = poly.lag_bounds_many(items, n_lags)

    def total(k: int) -> np.ndarray:
        R, tail = res[k]
        return R.sum(axis=0) + tail

    mismatch = sum((total(k) for k in range(len(items))), np.zeros(n))
    return WindowBounds(mismatch, np.eye(n)[i_hs] * torque)


WINDOW_FORCING_PIECES = 16
"""Sub-intervals of a sample over which a window's forcing is split (its directions)."""


def window_forcing(A: np.ndarray, column: np.ndarray, sample_time_s: float, pieces: int = WINDOW_FORCING_PIECES,
                   derivative_grid: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """A window's forcing per sample, ``int_0^T g(t) s(t) dt`` with ``g(t) = e^(A (T - t)) column`` per unit
    ``|s|``: on each of ``pieces`` sub-intervals of length ``h``, ``g`` at its midpoint times ``h`` is a direction,
    and ``|g(t) - g(mid)| <= D h / 2`` entrywise, ``D`` a bound on ``|g'| = |A e^(A (T - t)) column|``, gives the
    box ``T h / 2 D``. Without ``derivative_grid``, ``D = |A| e^(|A| T) |column|`` (as ``|e^(A t)| <= e^(|A| t)``);
    with it, ``D`` is the largest ``|A e^(A u) column|`` over ``derivative_grid + 1`` points ``u`` spaced ``d`` in
    ``[0, T]``, plus ``d / 2 |A|^2 e^(|A| T) |column|`` for the points between (the same bound on ``g''``), which
    keeps the cancellations of a stiff model. Returns (directions ``(n, pieces)``, box ``(n,)``), scaled, both per
    unit (scaled) torque."""
    T = sample_time_s
    h = T / pieces
    col = np.asarray(column, dtype=float)
    half, step = bounds.expm(A * (h / 2.0)), bounds.expm(A * h)
    dirs = np.empty((A.shape[0], pieces))
    g = half @ col * h  # the last piece's midpoint, h / 2 before the sample's end
    for j in range(pieces - 1, -1, -1):
        dirs[:, j] = g
        g = step @ g
    absA = np.abs(A)
    growth = expm_nonnegative_upper(absA * T) @ np.abs(col)
    if derivative_grid is None:
        slope = absA @ growth
    else:
        d = T / derivative_grid
        grid_step = bounds.expm(A * d)
        v = col.copy()
        slope = np.abs(A @ v)
        for _ in range(derivative_grid):
            v = grid_step @ v
            slope = np.maximum(slope, np.abs(A @ v))
        slope = slope * (1.0 + 1e-12) + d / 2.0 * (absA @ absA @ growth)
    box = T * h / 2.0 * slope
    # the directions' rounding (relative 1e-12 of each, far above double precision's) goes into the box
    return dirs, box + 1e-12 * np.abs(dirs).sum(axis=1)


def loss_forcing(A_c: np.ndarray, i_hs: int, sample_time_s: float) -> tuple[np.ndarray, np.ndarray]:
    """The loss of contact's forcing per sample and unit torque: :func:`window_forcing` of the contact model with
    ``-A_c e_hs``."""
    return window_forcing(A_c, -A_c[:, i_hs], sample_time_s)


def entry_forcing(A_t: np.ndarray, A_c: np.ndarray, i_hs: int, sample_time_s: float) -> tuple[np.ndarray, np.ndarray]:
    """The late entry into contact's forcing per sample and unit torque: :func:`window_forcing` of the traverse
    model with ``g``, the contact model's T_hs column on the other states (``T_hs`` acts on them only in contact;
    the traverse model's T_hs column is 0)."""
    if np.any(A_t[:, i_hs]):
        raise ValueError("the traverse model's T_hs column is not 0")
    g = A_c[:, i_hs].copy()
    g[i_hs] = 0.0
    return window_forcing(A_t, g, sample_time_s)


def _scaling(M: np.ndarray) -> tuple[np.ndarray, int]:
    """``M / 2^s`` with infinity norm at most 1/2, and ``s``."""
    norm = float(np.max(np.abs(M).sum(axis=1))) if M.size else 0.0
    s = max(0, math.ceil(math.log2(norm)) + 1) if norm > 0.5 else 0
    return M / 2.0**s, s


TAYLOR_TERMS = 20
"""Terms of the Taylor series of the scaled exponential in :func:`expm_nonnegative_upper` (norm at most 1/2)."""


def expm_nonnegative_upper(M: np.ndarray) -> np.ndarray:
    """An entrywise upper bound on ``e^M`` for ``M >= 0``: the Taylor series of the scaled ``N = M / 2^s`` plus its
    tail ``sum_(k > K) ||N||^k / k!`` on every entry (an entry of ``N^k >= 0`` is at most ``||N||_inf^k``), then
    squared ``s`` times (monotone for nonnegative matrices)."""
    N, s = _scaling(M)
    n = M.shape[0]
    norm = float(np.max(N.sum(axis=1))) if N.size else 0.0
    out, term = np.eye(n), np.eye(n)
    for k in range(1, TAYLOR_TERMS + 1):
        term = term @ N / k
        out = out + term
    tail = norm ** (TAYLOR_TERMS + 1) / math.factorial(TAYLOR_TERMS + 1) * 2.0  # the rest of the series, doubled
    out = (out + tail) * (1.0 + 1e-12)  # rounding of the sums and of each squaring
    for _ in range(s):
        out = out @ out
    return out


# ---------------------------------------------------------------------------------------------------------------
# the whole band


TERMS = ("noise", "load_rate", "mismatch", "impact", "start", "parameter")
"""The sources of the band, additive: sensor noise, the load-rate residual, the mismatch in the wrong-mode
window, the plant's T_hs jump and the impact reset's forcing, the start-up error, and (robust band only) the plant's
parameter error inside the box."""
NOMINAL_TERMS = TERMS[:-1]
"""The nominal band's sources: the plant is the gain file's."""


@dataclass(frozen=True)
class BandInputs:
    """What the band is computed from (all from the gain file: its runtime arrays, parameters and spec)."""

    modes: dict[str, ModeSystem]
    S_x: np.ndarray  # (n,)
    i_T_hs: int
    n_bar: np.ndarray  # (p,) scaled per-channel noise bounds
    d_bar: float
    R_impact: np.ndarray
    impact_forcing: float  # scaled |T_hs - h x| at the impact reset
    start_box: np.ndarray  # scaled
    right_samples: int  # samples of a stay after its identification that the cycle counts (D - Delta)
    loss_torque: float  # scaled bound on the contact law's torque at the plant's motion until a loss is identified
    loss_forcing: dict[str, tuple[np.ndarray, np.ndarray]]  # per contact mode, :func:`loss_forcing` (scaled)
    entry_torque: float  # scaled bound on the plant's |T_hs| from an impact until it is identified
    entry_forcing: dict[str, tuple[np.ndarray, np.ndarray]]  # per contact mode, :func:`entry_forcing` (scaled)
    loss_step_N_m: float  # the most |T_hs| is at the last sample before contact is lost
    R_cov: np.ndarray  # sensor-noise covariance (scaled)
    Q_cov: dict[str, np.ndarray]  # per mode, free and loaded process noise (scaled, per sample)
    Q_cov_loaded: dict[str, np.ndarray | None]
    entry_cov: np.ndarray
    # the plant's parameter error inside the gain file's box (its coefficients' deviations and the channels'
    # amplitudes, :mod:`~hybridcert.certificates.parameter_forcing`; the injections are the modes' param_items);
    # None: no box, no robust band
    parameter_forcing: dict[str, Any] | None = None


@dataclass(frozen=True)
class ErrorBand:
    """The certified T_hs error band of the runtime observer and its calibrated standard deviation."""

    band_N_m: dict[str, tuple[float, ...]]
    std_N_m: dict[str, tuple[float, ...]]
    std_loaded_N_m: dict[str, float]
    traverse_window_N_m: float
    loss_margin_N_m: float
    switch_possible_after_samples: int
    loss_step_N_m: float
    terms_N_m: dict[str, dict[str, float]]  # term -> {"contact_steady", "contact_entry", "traverse_window"}
    entry_box: dict[str, tuple[float, ...]]  # scaled, per mode
    block_radius: dict[str, float]
    iterations: int
    robust: dict[str, Any] | None = None  # the same over the parameter box (:func:`_error_band`)

    @property
    def certified_N_m(self) -> float:
        """The largest value the band can take after the start-up's transient (every entry of every table but the
        start's; the traverse window)."""
        return max([self.traverse_window_N_m] + [max(v) for v in self.band_N_m.values()])


def _cycle(b: dict[str, np.ndarray], stays: dict[str, StayBounds], windows: dict[tuple[str, str], WindowBounds],
           inp: BandInputs, forcing: dict[str, float]) -> dict[str, np.ndarray]:
    """One cycle of the entry boxes: from the boxes at the last entries, through each stay's exit, the window and
    the reset, the boxes at the next entries; each forcing source scaled by ``forcing[term]`` (1 or 0)."""
    n = len(inp.S_x)
    e_hs = np.eye(n)[inp.i_T_hs]
    fn, fl, fm, fi = forcing["noise"], forcing["load_rate"], forcing["mismatch"], forcing["impact"]
    fp = forcing.get("parameter", 0.0)

    def exit_box(label: str) -> np.ndarray:
        s = stays[label]
        return s.T_sup @ b[label] + fn * s.noise_sup + fl * s.load_sup + fp * s.param_sup

    def through(win: WindowBounds, exit_: np.ndarray) -> np.ndarray:
        return exit_ + fm * win.mismatch

    keep = np.ones(n) - e_hs  # into the traverse: T_hs^ := 0, and T_hs = 0 in the gap
    out: dict[str, np.ndarray] = {}
    into_t = [keep * through(windows[(c, TRAVERSE)], exit_box(c)) for c in CONTACT_LABELS]
    out[TRAVERSE] = np.maximum(*into_t)
    t_exit = exit_box(TRAVERSE)
    for c in CONTACT_LABELS:
        win = windows[(TRAVERSE, c)]
        v = through(win, t_exit)
        impact = np.abs(inp.R_impact) @ v + e_hs * (fi * inp.impact_forcing)  # R_impact drops v's T_hs
        timeout = v + fi * win.offset  # no reset: the plant's T_hs is the error's T_hs beyond e_v's
        out[c] = np.maximum(impact, timeout)  # an entry after the impact's evidence, or after the timeout
    return out


def _fixed_point(stays, windows, inp: BandInputs, forcing: dict[str, float], start: np.ndarray
                 ) -> tuple[Boxes, int]:
    """The least box ``B`` above every entry after the start (``cycle^k(start)``, k >= 1) with ``cycle(B) <= B``:
    the boxes at every entry of every run that starts in contact within ``start``."""
    n = len(inp.S_x)
    b = {c: start.copy() for c in CONTACT_LABELS}
    b[TRAVERSE] = np.zeros(n)
    zero = dict.fromkeys(TERMS, 0.0)

    def cycle(boxes: Boxes) -> Boxes:
        return _cycle(boxes, stays, windows, inp, forcing)

    def linear(boxes: Boxes) -> Boxes:
        return _cycle(boxes, stays, windows, inp, zero)

    settled, iterations = settle(cycle, cycle(b))
    return invariant_boxes(cycle, linear, settled), iterations


def settle(cycle: Callable[[Boxes], Boxes], b: Boxes) -> tuple[Boxes, int]:
    """Iterate ``b := max(cycle(b), b)`` until no entry grows by more than 1e-13 of itself.

    Parameters
    ----------
    cycle : callable
        One cycle of the entry boxes (monotone).
    b : dict of str to numpy.ndarray
        The first boxes (the boxes one cycle after the start).

    Returns
    -------
    dict of str to numpy.ndarray
        The settled boxes, in the order of ``b``'s keys.
    int
        The iterations taken.

    Raises
    ------
    BandError
        The boxes did not settle in :data:`FIXED_POINT_ITERATIONS` cycles.
    """
    for iterations in range(1, FIXED_POINT_ITERATIONS + 1):
        nb = cycle(b)
        nb = {k: np.maximum(nb[k], b[k]) for k in b}
        done = all(np.all(nb[k] <= b[k] * (1 + 1e-13)) for k in b)
        b = nb
        if done:
            return b, iterations
    raise BandError(f"the entry boxes did not settle in {FIXED_POINT_ITERATIONS} cycles")


def is_invariant(cycle: Callable[[Boxes], Boxes], b: Boxes) -> bool:
    """``cycle(b) <= b`` in every entry of every box: the certificate of the entry boxes."""
    nb = cycle(b)
    return all(bool(np.all(nb[k] <= b[k])) for k in b)


def uniform_margin(b: Boxes) -> Boxes:
    """The settled boxes inflated by :data:`FIXED_POINT_INFLATION` of themselves and of their largest entry."""
    top = max(float(np.max(v)) for v in b.values())
    return {k: v * (1 + FIXED_POINT_INFLATION) + FIXED_POINT_INFLATION * top for k, v in b.items()}


def cycle_matrix(linear: Callable[[Boxes], Boxes], b: Boxes) -> np.ndarray:
    """The nonnegative linear bound ``M`` of a cycle on the boxes stacked in the order of ``b``'s keys.

    Parameters
    ----------
    linear : callable
        The cycle without its forcing: ``b -> max_r L_r b`` entrywise over its branches ``r`` (a stay's exit, the
        window, a reset or none), each ``L_r >= 0``.
    b : dict of str to numpy.ndarray
        Boxes whose keys and sizes give the stacking.

    Returns
    -------
    numpy.ndarray
        ``(m, m)``, ``m`` the number of box entries: column ``j`` is ``linear`` of the ``j``-th unit box, which is
        column ``j`` of the entrywise largest ``L_r``. So ``cycle(b + d) <= cycle(b) + M d`` for every ``d >= 0``.
    """
    keys = list(b)
    sizes = [len(b[k]) for k in keys]
    starts = np.cumsum([0, *sizes[:-1]])
    unit = np.eye(sum(sizes))

    def boxes(x: np.ndarray) -> Boxes:
        return {k: x[a:a + m] for k, a, m in zip(keys, starts, sizes, strict=True)}

    return np.column_stack([np.concatenate([out[k] for k in keys])
                            for out in (linear(boxes(col)) for col in unit)])


def margin_shape(M: np.ndarray) -> np.ndarray:
    """``v = (I - M)^-1 1 = 1 + M + M^2 + ...``: the margin direction that one cycle does not outgrow.

    ``M v = v - 1``, so a margin ``eps v`` comes back from one cycle as at most ``eps (v - 1)``, leaving ``eps`` of
    room in every entry for the settled boxes' residue. ``v >= 1``.

    Raises
    ------
    BandError
        ``M``'s spectral radius is not below 1 (the series diverges: no margin shape exists).
    """
    radius = float(max(abs(np.linalg.eigvals(M))))
    if not radius < 1.0:
        raise BandError(f"the entry boxes are not invariant under one cycle (the cycle's linear bound does not "
                        f"contract: spectral radius {radius:.4g} >= 1)")
    return np.linalg.solve(np.eye(M.shape[0]) - M, np.ones(M.shape[0]))


def shaped_margin(linear: Callable[[Boxes], Boxes], b: Boxes) -> Boxes:
    """The settled boxes inflated by :data:`FIXED_POINT_INFLATION` of themselves and of their largest entry times
    :func:`margin_shape` of the cycle's linear bound (:func:`cycle_matrix`), entry by entry."""
    v = margin_shape(cycle_matrix(linear, b))
    top = max(float(np.max(x)) for x in b.values())
    out: Boxes = {}
    a = 0
    for k, x in b.items():
        out[k] = x * (1 + FIXED_POINT_INFLATION) + FIXED_POINT_INFLATION * top * v[a:a + len(x)]
        a += len(x)
    return out


def invariant_boxes(cycle: Callable[[Boxes], Boxes], linear: Callable[[Boxes], Boxes], b: Boxes) -> Boxes:
    """The settled boxes with a margin, verified invariant: ``cycle(B) <= B`` (module docstring, "The margin").

    Parameters
    ----------
    cycle : callable
        One cycle of the entry boxes.
    linear : callable
        The same cycle without its forcing (:func:`cycle_matrix`).
    b : dict of str to numpy.ndarray
        The settled boxes (:func:`settle`).

    Returns
    -------
    dict of str to numpy.ndarray
        :func:`uniform_margin` of ``b`` if it is invariant, else :func:`shaped_margin` of ``b`` if that is.

    Raises
    ------
    BandError
        Neither is invariant under one cycle.
    """
    boxes = uniform_margin(b)
    if is_invariant(cycle, boxes):
        return boxes
    boxes = shaped_margin(linear, b)
    if is_invariant(cycle, boxes):
        return boxes
    raise BandError("the entry boxes are not invariant under one cycle")


def _same_plant(a: ModeSystem, b: ModeSystem) -> bool:
    """Two modes with the same estimator, plant model and parameter injections (their windows are the same)."""
    return (_same_estimator(a, b) and np.array_equal(a.plant_A, b.plant_A) and np.array_equal(a.plant_B, b.plant_B)
            and len(a.param_items) == len(b.param_items)
            and all(len(xa) == len(xb) and np.array_equal(wa, wb)
                    and all(np.array_equal(p, q) for p, q in zip(xa, xb, strict=True))
                    for (xa, wa), (xb, wb) in zip(a.param_items, b.param_items, strict=True)))


def _same_estimator(a: ModeSystem, b: ModeSystem) -> bool:
    def same(x: Any, y: Any) -> bool:
        return (x is None and y is None) or (x is not None and y is not None and np.array_equal(x, y))

    return (all(same(getattr(a, k), getattr(b, k)) for k in ("A", "C", "G", "G_loaded", "f"))
            and len(a.G_entry) == len(b.G_entry)
            and all(np.array_equal(x, y) for x, y in zip(a.G_entry, b.G_entry, strict=True)))


def _table_length(poly: SteadyPolytope, mode: ModeSystem) -> int:
    """Ages tabulated: the schedule and enough steady samples for the transient to settle (modal bound)."""
    m = len(mode.G_entry)
    n = mode.A.shape[0]
    x = np.ones(n)
    for L in range(1, TABLE_SAMPLES_MAX - m):
        if np.max(poly.T_abs @ (poly._psi(L) @ x)) < TABLE_SETTLED_RTOL:
            return min(TABLE_SAMPLES_MAX, m + L + 1)
    return TABLE_SAMPLES_MAX


def _tables(stays: dict[str, StayBounds], windows: dict[tuple[str, str], WindowBounds], inp: BandInputs,
            sources: tuple[str, ...], known_terms: dict[str, dict[str, float]] | None = None
            ) -> tuple[dict[str, tuple[float, ...]], float, dict[str, dict[str, float]], dict[str, np.ndarray], int]:
    """The band tables, the traverse window, the terms and the entry boxes with the given sources on; a term in
    ``known_terms`` is taken from it (each term is its source alone, whatever the others)."""
    n = len(inp.S_x)
    S_hs = inp.S_x[inp.i_T_hs]
    on = {t: (1.0 if t in sources else 0.0) for t in TERMS}
    boxes, iterations = _fixed_point(stays, windows, inp, on, inp.start_box)
    for c in CONTACT_LABELS:  # the start is an entry into contact too
        boxes[c] = np.maximum(boxes[c], inp.start_box)

    def table(label: str, b0: dict[str, np.ndarray], f: dict[str, float]) -> np.ndarray:
        s = stays[label]
        return (s.transient @ b0[label] + f["noise"] * s.noise + f["load_rate"] * s.load
                + f["parameter"] * s.param)[:, inp.i_T_hs] * S_hs

    def window(b0: dict[str, np.ndarray], f: dict[str, float]) -> float:
        st = stays[TRAVERSE]
        exit_ = st.T_sup @ b0[TRAVERSE] + f["noise"] * st.noise_sup + f["load_rate"] * st.load_sup \
            + f["parameter"] * st.param_sup
        return max(float((exit_ + f["mismatch"] * w.mismatch + f["impact"] * w.offset)[inp.i_T_hs] * S_hs)
                   for w in (windows[(TRAVERSE, c)] for c in CONTACT_LABELS))

    band = {label: tuple(float(v) for v in table(label, boxes, on)) for label in inp.modes}
    t_window = window(boxes, on)
    # the terms, by linearity: each source alone (the start's box alone is the start term)
    terms: dict[str, dict[str, float]] = {}
    for term in sources:
        if known_terms is not None and term in known_terms:
            terms[term] = known_terms[term]
            continue
        only = {t: (1.0 if t == term else 0.0) for t in TERMS}
        start = inp.start_box if term == "start" else np.zeros(n)
        tb, _ = _fixed_point(stays, windows, inp, only, start)
        if term == "start":
            for c in CONTACT_LABELS:
                tb[c] = np.maximum(tb[c], inp.start_box)
        c_tab = table("positive_contact", tb, only)
        terms[term] = {"contact_steady": float(c_tab[-1]), "contact_entry": float(c_tab.max()),
                       "traverse_window": window(tb, only)}
    return band, t_window, terms, boxes, iterations


_CACHE: dict[str, ErrorBand] = {}
_CACHE_SIZE = 16


def _digest(inp: BandInputs) -> str:
    """SHA-256 of every number the band is computed from (its inputs are the whole of its arguments)."""
    import hashlib

    h = hashlib.sha256()

    def add(value: Any) -> None:
        if value is None:
            h.update(b"none")
        elif isinstance(value, dict):
            for k in sorted(value):
                h.update(str(k).encode())
                add(value[k])
        elif isinstance(value, tuple | list):
            h.update(f"seq{len(value)}".encode())
            for v in value:
                add(v)
        elif isinstance(value, ModeSystem):
            for f_ in ("label", "A", "C", "G", "G_entry", "G_loaded", "f", "plant_A", "plant_B", "param_items"):
                add(getattr(value, f_))
        elif isinstance(value, str):
            h.update(value.encode())
        else:
            a = np.ascontiguousarray(np.asarray(value, dtype=float))
            h.update(str(a.shape).encode())
            h.update(a.tobytes())

    for f_ in fields(inp):
        h.update(f_.name.encode())
        add(getattr(inp, f_.name))
    return h.hexdigest()


def error_band(inp: BandInputs) -> ErrorBand:
    """The band tables, their terms, the entry boxes and the std tables (see the module docstring); computed once
    per set of inputs (a pure function of them: a re-check of an unchanged band reuses it)."""
    key = _digest(inp)
    hit = _CACHE.get(key)
    if hit is None:
        hit = _error_band(inp)
        if len(_CACHE) >= _CACHE_SIZE:
            _CACHE.pop(next(iter(_CACHE)))
        _CACHE[key] = hit
    return hit


def _loss_margin(windows: dict[tuple[str, str], WindowBounds], inp: BandInputs) -> float:
    """How far ``|T_hs^|`` can be above the contact band while the plant is in the gap and the observer has not
    identified it [N m]: the T_hs component of the loss window's response plus the contact law's torque itself
    (``T_hs^ = s - e_v,hs``, :func:`torque_window_bounds`). Once a sample may have been the last in contact, the
    runtime includes ``|T_hs^|`` in the band for as long as ``side T_hs^`` stays within the band plus this."""
    S_hs = inp.S_x[inp.i_T_hs]
    return float(max((w.mismatch + w.offset)[inp.i_T_hs] for w in (windows[(c, TRAVERSE)] for c in CONTACT_LABELS))
                 * S_hs)


def _error_band(inp: BandInputs) -> ErrorBand:
    """The band tables, their terms, the entry boxes and the std tables (see the module docstring).

    Raises
    ------
    BandError
        A steady polytope's block bound does not contract, or the cycle has no invariant entry box.
    """
    polys: dict[str, SteadyPolytope] = {}
    stays: dict[str, StayBounds] = {}
    lengths = {}
    for label, mode in inp.modes.items():
        same = next((o for o in polys if _same_estimator(inp.modes[o], mode)), None)
        if same is not None:  # the two contact modes share their estimator
            polys[label], lengths[label], stays[label] = polys[same], lengths[same], stays[same]
            continue
        poly = SteadyPolytope.build(mode.steady_vertices, n_psi=TABLE_SAMPLES_MAX + 2 * BLOCK_SAMPLES)
        polys[label] = poly
        lengths[label] = _table_length(poly, mode)
        stays[label] = stay_bounds(mode, poly, inp.n_bar, inp.d_bar, lengths[label], inp.right_samples)
    windows: dict[tuple[str, str], WindowBounds] = {}
    for c in CONTACT_LABELS:
        # the two contact modes usually share their models and estimator: their windows are then the same
        twin = next((o for o in CONTACT_LABELS if o != c and (o, TRAVERSE) in windows
                     and polys[o] is polys[c] and _same_plant(inp.modes[o], inp.modes[c])), None)
        if twin is not None:
            windows[(c, TRAVERSE)] = windows[(twin, TRAVERSE)]
            windows[(TRAVERSE, c)] = windows[(TRAVERSE, twin)]
            continue
        windows[(c, TRAVERSE)] = torque_window_bounds(inp.modes[c], polys[c], inp.i_T_hs,
                                                      inp.loss_torque, inp.loss_forcing[c], WINDOW_LAGS)
        windows[(TRAVERSE, c)] = torque_window_bounds(inp.modes[TRAVERSE], polys[TRAVERSE],
                                                      inp.i_T_hs, inp.entry_torque, inp.entry_forcing[c],
                                                      WINDOW_LAGS)
    band, t_window, terms, boxes, iterations = _tables(stays, windows, inp, NOMINAL_TERMS)
    loss_margin = _loss_margin(windows, inp)
    robust = None
    if any(m.param_items for m in inp.modes.values()):
        # the same cycle with the parameter term on: the windows carry none of their own, and the loss margin (how
        # far T_hs^ can be above the band in the gap) is the nominal one
        r_band, r_window, r_terms, r_boxes, _ = _tables(stays, windows, inp, TERMS, known_terms=terms)
        robust = {"band_N_m": r_band, "traverse_window_N_m": r_window, "loss_margin_N_m": loss_margin,
                  "terms_N_m": r_terms,
                  "entry_box": {k: tuple(float(x) for x in v) for k, v in r_boxes.items()},
                  "parameter_forcing": inp.parameter_forcing}
    std, std_loaded = std_tables(inp, lengths)
    return ErrorBand(
        band_N_m=band, std_N_m=std, std_loaded_N_m=std_loaded, traverse_window_N_m=t_window,
        loss_margin_N_m=loss_margin,
        switch_possible_after_samples=inp.right_samples,
        loss_step_N_m=float(inp.loss_step_N_m), terms_N_m=terms,
        entry_box={k: tuple(float(x) for x in v) for k, v in boxes.items()},
        block_radius={k: p.block_radius for k, p in polys.items()}, iterations=iterations, robust=robust,
    )


def std_tables(inp: BandInputs, lengths: dict[str, int]) -> tuple[dict[str, tuple[float, ...]], dict[str, float]]:
    """The filter's own error covariance along a stay: from the entry covariance through the schedule, then the
    steady gain (and, separately, the loaded gain) to convergence; the T_hs standard deviation in N m per age."""
    S_hs = inp.S_x[inp.i_T_hs]
    out: dict[str, tuple[float, ...]] = {}
    loaded: dict[str, float] = {}
    for label, mode in inp.modes.items():
        twin = next((o for o in out if o != TRAVERSE and label != TRAVERSE and lengths[o] == lengths[label]
                     and _same_estimator(inp.modes[o], mode) and _same_noise(inp, o, label)), None)
        if twin is not None:  # the two contact modes usually share their estimator and noise
            out[label] = out[twin]
            if twin in loaded:
                loaded[label] = loaded[twin]
            continue
        n = mode.A.shape[0]
        Q = inp.Q_cov[label]
        P = inp.entry_cov.copy()
        if label == TRAVERSE:
            keep = np.eye(n)
            keep[inp.i_T_hs, inp.i_T_hs] = 0.0
            P = keep @ P @ keep
        F_steady = mode.A - mode.G @ mode.C
        N_steady = mode.G @ inp.R_cov @ mode.G.T
        values = []
        for age in range(lengths[label]):
            values.append(float(math.sqrt(max(P[inp.i_T_hs, inp.i_T_hs], 0.0)) * S_hs))
            if age < len(mode.G_entry):
                G = mode.G_entry[age]
                F, N = mode.A - G @ mode.C, G @ inp.R_cov @ G.T
            else:
                F, N = F_steady, N_steady
            P = F @ P @ F.T + N + Q
            P = 0.5 * (P + P.T)
        steady = _steady_cov(F_steady, mode.G, inp.R_cov, Q)
        values[-1] = float(math.sqrt(max(steady[inp.i_T_hs, inp.i_T_hs], 0.0)) * S_hs)
        out[label] = tuple(values)
        if mode.G_loaded is not None:
            Ql = inp.Q_cov_loaded[label]
            Pl = _steady_cov(mode.A - mode.G_loaded @ mode.C, mode.G_loaded, inp.R_cov, Ql if Ql is not None else Q)
            loaded[label] = float(math.sqrt(max(Pl[inp.i_T_hs, inp.i_T_hs], 0.0)) * S_hs)
    return out, loaded


def _same_noise(inp: BandInputs, a: str, b: str) -> bool:
    """Modes ``a`` and ``b`` have the same process-noise covariances (free and loaded)."""
    qa, qb = inp.Q_cov_loaded[a], inp.Q_cov_loaded[b]
    return bool(np.array_equal(inp.Q_cov[a], inp.Q_cov[b])
                and ((qa is None and qb is None) or (qa is not None and qb is not None and np.array_equal(qa, qb))))


def _steady_cov(F: np.ndarray, G: np.ndarray, R: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """The steady covariance ``X = F X F^T + G R G^T + Q``: the discrete Lyapunov equation solved in its Kronecker
    form ``(I - F (x) F) vec X = vec(G R G^T + Q)`` (numpy; ``scipy.linalg.solve_discrete_lyapunov``'s direct
    method, which it uses below 10 states)."""
    n = F.shape[0]
    rhs = G @ R @ G.T + Q
    lhs = np.eye(n * n) - np.kron(F, F)
    return np.linalg.solve(lhs, rhs.reshape(-1)).reshape(n, n)


# ---------------------------------------------------------------------------------------------------------------
# from a gain file


def channel_noise_bounds(doc: Any) -> dict[str, float]:
    """The band's noise assumption per measured channel [its unit]: ``noise_sigmas`` standard deviations plus half a
    quantum (the same per-channel terms as the Euclidean ``noise_radius``)."""
    return closed_form.channel_noise_bounds(doc.parameters.to_dict(), doc.spec.noise_sigmas)


def sensor_noise_covariance(doc: Any) -> np.ndarray:
    """The scaled sensor-noise covariance per sample of the measured outputs (variance plus ``q^2 / 12``)."""
    var = closed_form.channel_noise_variances(doc.parameters.to_dict())
    S_y = np.array([doc.scaling.outputs[n] for n in doc.output_names], dtype=float)
    return np.diag(np.array([var[n] for n in doc.output_names]) / S_y**2)


def band_inputs(doc: Any) -> BandInputs:
    """The band's inputs from a gain document: the runtime arrays, the parameters and the spec."""
    from hybridcert.certificates.check import scaled_models

    models = scaled_models(doc)
    S_x = np.array([doc.scaling.states[n] for n in doc.state_names], dtype=float)
    S_y = np.array([doc.scaling.outputs[n] for n in doc.output_names], dtype=float)
    names = doc.state_names
    i_hs, i_wm, i_ww = (names.index(k) for k in ("T_hs_N_m", "omega_m_rad_s", "omega_w_rad_s"))
    spec, env = doc.spec, doc.spec.envelope
    per_channel = channel_noise_bounds(doc)
    n_bar = np.array([per_channel[n] for n in doc.output_names]) / S_y
    R_cov = sensor_noise_covariance(doc)
    Ts = doc.sample_time_s
    kal = spec.kalman
    modes: dict[str, ModeSystem] = {}
    Q_cov: dict[str, np.ndarray] = {}
    Q_loaded: dict[str, np.ndarray | None] = {}
    for label, m in doc.modes.items():
        e, g = m.estimation_discrete, m.detection_discrete
        W = m.observable_basis
        modes[label] = ModeSystem(label, e.A, e.C, e.G, tuple(e.entry_gains), e.G_loaded, (W @ g.F)[:, 0],
                                  models[label]["discrete"]["A"], models[label]["discrete"]["B"])
        if kal is not None:
            q = np.array([kal.process_noise[n] for n in names]) / S_x**2
            proj = W @ W.T
            Q_cov[label] = proj @ np.diag(q) @ proj * Ts
            if kal.loaded is not None:
                ql = q.copy()
                ql[names.index("T_load_N_m")] = kal.loaded.T_load_process_noise / S_x[names.index("T_load_N_m")] ** 2
                Q_loaded[label] = proj @ np.diag(ql) @ proj * Ts
            else:
                Q_loaded[label] = None
        else:
            Q_cov[label] = np.zeros((len(names), len(names)))
            Q_loaded[label] = None
    entry_std = (np.array([kal.entry_std[n] for n in names]) / S_x) if kal is not None else np.zeros(len(names))
    rt = doc.runtime
    R_imp = bounds.impact_reset_map(len(names), i_hs, i_wm, i_ww,
                                    damping_N_m_s_per_rad=rt.half_shaft_damping_N_m_s_per_rad,
                                    gear_ratio=rt.gear_ratio, S_T_hs=S_x[i_hs], S_omega_m=S_x[i_wm],
                                    S_omega_w=S_x[i_ww], shaft_torque=rt.impact_shaft_torque)
    forcing = bounds.impact_forcing_magnitude(entry_torque_N_m=env["entry_window_torque_N_m"],
                                              twist_rate_rad_s=env["twist_rate_rad_s"],
                                              damping_N_m_s_per_rad=rt.half_shaft_damping_N_m_s_per_rad,
                                              S_T_hs=S_x[i_hs], shaft_torque=rt.impact_shaft_torque,
                                              T_hs_max_N_m=env["T_hs_N_m"])
    start = np.zeros(len(names))
    for k, name in enumerate(names):
        if name in doc.output_names:
            start[k] = n_bar[doc.output_names.index(name)]
    start[i_hs] = env["T_hs_N_m"] / S_x[i_hs]
    start[names.index("T_load_N_m")] = env["T_load_N_m"] / S_x[names.index("T_load_N_m")]
    # the windows: leaving contact, the contact law's torque at the plant's motion drives the contact model;
    # entering it, the plant's T_hs drives the traverse model
    loss_torque = float(env["loss_window_torque_N_m"]) / S_x[i_hs]
    forcing_loss = {c: loss_forcing(models[c]["continuous"]["A"], i_hs, Ts) for c in CONTACT_LABELS}
    entry_torque = float(env["entry_window_torque_N_m"]) / S_x[i_hs]
    A_t = models[TRAVERSE]["continuous"]["A"]
    forcing_entry = {c: entry_forcing(A_t, models[c]["continuous"]["A"], i_hs, Ts) for c in CONTACT_LABELS}
    parameter_forcing = None
    box = parameter_box.stored_box(doc)
    if box:
        pf = channel_forcing(doc.parameters.to_dict(), box, env, spec.tyre_speed_m_s, names, tuple(modes), Ts)
        modes = {label: replace(m, param_items=channel_items(pf, label, models[label]["continuous"]["A"], S_x, Ts))
                 for label, m in modes.items()}
        parameter_forcing = forcing_data(pf)
    return BandInputs(
        modes=modes, S_x=S_x, i_T_hs=i_hs, n_bar=n_bar, d_bar=float(spec.load_rate_bound_N_m_per_s),
        R_impact=R_imp, impact_forcing=float(forcing),
        start_box=start,
        right_samples=bounds.right_mode_samples(spec.min_dwell_s, spec.detection_delay_s, Ts),
        loss_torque=loss_torque, loss_forcing=forcing_loss, entry_torque=entry_torque, entry_forcing=forcing_entry,
        loss_step_N_m=float(env["T_hs_loss_rate_N_m_per_s"]) * Ts, R_cov=R_cov, Q_cov=Q_cov, Q_cov_loaded=Q_loaded,
        entry_cov=np.diag(entry_std**2), parameter_forcing=parameter_forcing,
    )


def error_band_data(doc: Any) -> Any:
    """The gain file's ``error_band`` section of a document (its other sections): :func:`error_band` of
    :func:`band_inputs`, as :class:`~hybridcert.observer.gainfile.ErrorBandData`."""
    from hybridcert.observer.gainfile import ErrorBandData

    eb = error_band(band_inputs(doc))
    return ErrorBandData(
        band_N_m=eb.band_N_m, std_N_m=eb.std_N_m, std_loaded_N_m=eb.std_loaded_N_m,
        traverse_window_N_m=eb.traverse_window_N_m, loss_margin_N_m=eb.loss_margin_N_m,
        switch_possible_after_samples=eb.switch_possible_after_samples, loss_step_N_m=eb.loss_step_N_m,
        terms_N_m=eb.terms_N_m, entry_box=eb.entry_box, robust=eb.robust,
    )
