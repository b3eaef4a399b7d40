"""Pure functions over sampled arrays that measure what an observer run did (numpy only).

They are the measuring instruments of :mod:`.verify`: sequences of modes, the identification of each
true transition, windows after a transition, error norms, convergence times and decay-rate fits. Every function
takes plain arrays (sample times, mode labels, errors) and returns plain numbers or frozen dataclasses, so each can
be checked by hand on a few samples.

Conventions
-----------
``t_s`` are the observer's sample times (increasing). The estimate at sample ``k`` is made from measurements up to
``k``. A true transition at ``t`` is first visible at the first sample with ``t_s[k] >= t``
(:func:`first_sample_at`). Mode labels are strings (``positive_contact``, ``traverse``, ``negative_contact``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

CONTACT_SIDES = {"negative_contact": "positive_contact", "positive_contact": "negative_contact"}
"""Each contact mode and the other side of the lash."""


def collapse(labels: Sequence[str] | np.ndarray) -> list[str]:
    """The sequence of modes with consecutive repeats removed.

    Parameters
    ----------
    labels
        Mode label per sample.

    Returns
    -------
    list of str
        ``["positive_contact", "traverse", "negative_contact"]`` for a tip-out, for example.
    """
    out: list[str] = []
    for label in labels:
        if not out or out[-1] != label:
            out.append(str(label))
    return out


def first_sample_at(t_s: np.ndarray, time_s: float) -> int:
    """Index of the first sample at or after ``time_s`` (``len(t_s)`` if there is none)."""
    return int(np.searchsorted(t_s, time_s, side="left"))


def stay_start(labels: np.ndarray, k: int) -> int:
    """First index of the run of equal labels that contains sample ``k``."""
    start = k
    while start > 0 and labels[start - 1] == labels[k]:
        start -= 1
    return start


@dataclass(frozen=True)
class Identification:
    """How the estimated mode followed one true transition.

    Attributes
    ----------
    true_time_s
        When the plant switched.
    target
        The mode it switched into.
    identified_at_s
        Time of the estimated switch into ``target`` that is in effect at the first sample of the true stay where
        the estimate equals ``target``; ``None`` if the estimate never equals ``target`` during the true stay.
    delay_s
        ``identified_at_s - true_time_s``: negative when the estimate switched before the plant did.
    carried_over
        The estimate was already in ``target`` since before the previous true transition (it never left it while the
        plant was elsewhere); ``identified_at_s`` is then the first sample of the stay and the delay under one sample.
    wrong_side_samples
        Samples of the true stay (contact modes) at which the estimate named the other contact side.
    stay_end_s
        When the true stay ended (the next true transition, or the end of the run).
    """

    true_time_s: float
    target: str
    identified_at_s: float | None
    delay_s: float | None
    carried_over: bool
    wrong_side_samples: int
    stay_end_s: float

    @property
    def identified(self) -> bool:
        return self.delay_s is not None

    @property
    def early(self) -> bool:
        return self.delay_s is not None and self.delay_s < 0


def identify_transitions(t_s: np.ndarray, mode_hat: np.ndarray, switch_times_s: Sequence[float],
                         switch_targets: Sequence[str], end_s: float | None = None) -> list[Identification]:
    """The identification of every true transition by the estimated mode sequence.

    For the transition into ``q`` at ``t_j`` (true stay ``[t_j, t_{j+1})``): ``k*`` is the first sample of the stay at
    which ``mode_hat == q`` (for contact modes the side must be right). The identification time is the start of the
    estimated stay of ``q`` that contains ``k*``: after ``t_j`` when the estimate switched late, before it when the
    estimate switched early, provided that estimated stay began after the previous true transition; otherwise the
    estimate had been in ``q`` all along (``carried_over``) and the identification time is the stay's first sample.

    Parameters
    ----------
    t_s
        Sample times.
    mode_hat
        Estimated mode label per sample.
    switch_times_s, switch_targets
        The true transitions, in order.
    end_s
        End of the last true stay (default: after the last sample).

    Returns
    -------
    list of Identification
        One per true transition.
    """
    t_s = np.asarray(t_s, dtype=float)
    labels = np.asarray(mode_hat, dtype=object)
    if end_s is not None:
        last = float(end_s)
    else:
        last = float(t_s[-1]) + 1.0 if t_s.size else math.inf
    out: list[Identification] = []
    for j, (t_j, q) in enumerate(zip(switch_times_s, switch_targets, strict=True)):
        t_next = switch_times_s[j + 1] if j + 1 < len(switch_times_s) else last
        t_prev = switch_times_s[j - 1] if j > 0 else None
        k0, k_end = first_sample_at(t_s, t_j), first_sample_at(t_s, t_next)
        stay = labels[k0:k_end]
        other = CONTACT_SIDES.get(q)
        wrong_side = int(np.sum(stay == other)) if other is not None else 0
        hits = np.flatnonzero(stay == q)
        if hits.size == 0:
            out.append(Identification(float(t_j), q, None, None, False, wrong_side, float(t_next)))
            continue
        k_star = k0 + int(hits[0])
        k_s = stay_start(labels, k_star)
        k_prev = first_sample_at(t_s, t_prev) if t_prev is not None else 0
        carried = k_s <= k_prev
        t_id = float(t_s[k0]) if carried else float(t_s[k_s])
        out.append(Identification(float(t_j), q, t_id, t_id - float(t_j), bool(carried), wrong_side, float(t_next)))
    return out


def samples_after(t_s: np.ndarray, start_s: float, delay_s: float, end_s: float, sample_time_s: float) -> np.ndarray:
    """Indices of the samples from ``ceil(delay_s / Ts)`` samples after the first sample at ``start_s`` up to (not
    including) the first sample at ``end_s``: the samples at which a claim made "``delay_s`` after entry" applies to
    the discrete-time update."""
    k0 = first_sample_at(t_s, start_s)
    steps = math.ceil(delay_s / sample_time_s - 1e-9)
    k_end = first_sample_at(t_s, end_s)
    return np.arange(min(k0 + steps, k_end), k_end)


def percentile_and_max(values: np.ndarray, q: float = 95.0) -> tuple[float | None, float | None]:
    """(q-th percentile, maximum) of ``values``; ``(None, None)`` when empty."""
    values = np.asarray(values, dtype=float)
    if values.size == 0:
        return None, None
    return float(np.percentile(values, q)), float(np.max(values))


def excluded_mask(t_s: np.ndarray, startup_s: float, transition_times_s: Sequence[float],
                  settle_s: float) -> np.ndarray:
    """True on samples inside ``[0, startup_s)`` or inside ``[t_j, t_j + settle_s)`` of a transition."""
    t_s = np.asarray(t_s, dtype=float)
    mask = t_s < startup_s
    for t_j in transition_times_s:
        mask |= (t_s >= t_j) & (t_s < t_j + settle_s)
    return mask


def convergence_time(t_s: np.ndarray, error: np.ndarray, start_s: float, end_s: float,
                     threshold: float) -> float | None:
    """Time after ``start_s`` until ``|error|`` stays below ``threshold`` for the rest of ``[start_s, end_s)``.

    Returns ``0.0`` if it is below at every sample of the window, ``None`` if it is still at or above the threshold
    at the window's last sample (it never settled), else ``t_s[k + 1] - start_s`` with ``k`` the last sample at or
    above the threshold.
    """
    t_s = np.asarray(t_s, dtype=float)
    k0, k_end = first_sample_at(t_s, start_s), first_sample_at(t_s, end_s)
    above = np.flatnonzero(np.abs(np.asarray(error, dtype=float)[k0:k_end]) >= threshold)
    if above.size == 0:
        return 0.0
    k_last = k0 + int(above[-1])
    if k_last >= k_end - 1:
        return None
    return float(t_s[k_last + 1] - start_s)


@dataclass(frozen=True)
class DecayFit:
    """A fit ``log ||e|| ~ a - rate * t`` from the error's peak after a transition until it fell by ``fall_factor``.

    ``rate_per_s`` is ``None`` when fewer than ``min_samples`` samples are available; ``fell`` tells whether the
    error did fall by ``fall_factor`` within the window (if not, the fit runs to the window's end).
    """

    rate_per_s: float | None
    peak: float
    peak_time_s: float
    fall_time_s: float | None
    fell: bool
    samples: int


def fit_decay_rate(t_s: np.ndarray, norm: np.ndarray, start_s: float, end_s: float, fall_factor: float = math.e**2,
                   min_samples: int = 3) -> DecayFit | None:
    """Least-squares decay rate of ``norm`` after its peak in ``[start_s, end_s)``.

    The fit window runs from the peak to the first sample at which ``norm <= peak / fall_factor`` (or to the end of
    the window): the part of the error that decays, not the noise floor it settles to.

    Returns
    -------
    DecayFit or None
        ``None`` for an empty window.
    """
    t_s = np.asarray(t_s, dtype=float)
    norm = np.asarray(norm, dtype=float)
    k0, k_end = first_sample_at(t_s, start_s), first_sample_at(t_s, end_s)
    if k_end <= k0:
        return None
    k_p = k0 + int(np.argmax(norm[k0:k_end]))
    peak = float(norm[k_p])
    below = np.flatnonzero(norm[k_p:k_end] <= peak / fall_factor)
    fell = below.size > 0
    k_e = k_p + int(below[0]) if fell else k_end - 1
    seg = slice(k_p, k_e + 1)
    samples = k_e + 1 - k_p
    fall_time = float(t_s[k_e] - t_s[k_p]) if fell else None
    if samples < min_samples or peak <= 0:
        return DecayFit(None, peak, float(t_s[k_p]), fall_time, fell, samples)
    logs = np.log(np.maximum(norm[seg], peak * 1e-12))
    slope = np.polyfit(t_s[seg] - t_s[k_p], logs, 1)[0]
    return DecayFit(float(-slope), peak, float(t_s[k_p]), fall_time, fell, samples)


def longest_run(mask: np.ndarray) -> int:
    """Length of the longest run of True in ``mask``."""
    best = current = 0
    for value in np.asarray(mask, dtype=bool):
        current = current + 1 if value else 0
        best = max(best, current)
    return best


@dataclass(frozen=True)
class ContractionFit:
    """A least-squares fit ``log ||e_k|| ~ a + k log(r)`` over one stay's decaying stretch.

    Attributes
    ----------
    start_s, end_s
        The stay.
    floor
        The stay's noise floor: given (e.g. the ultimate bound the measured noise and load rate can sustain), or
        the median of ``||e||`` over the second half of the stay.
    threshold
        ``floor_factor * floor``: only samples above it are fitted.
    peak, peak_time_s
        The largest ``||e||`` in the first half of the stay (from ``first_index`` on), where the fit starts.
    samples
        Consecutive samples from the peak above ``threshold`` (the fit window).
    contraction_per_sample
        ``exp(slope)`` of the fit (``None`` when ``samples < min_samples``: the stay is too short to measure one).
    rate_per_s
        ``-slope / T_s``.
    """

    start_s: float
    end_s: float
    floor: float
    threshold: float
    peak: float
    peak_time_s: float
    samples: int
    contraction_per_sample: float | None
    rate_per_s: float | None

    @property
    def long_enough(self) -> bool:
        return self.contraction_per_sample is not None


def fit_contraction(t_s: np.ndarray, norm: np.ndarray, start_s: float, end_s: float, sample_time_s: float, *,
                    floor_factor: float = 10.0, min_samples: int = 4, first_index: int | None = None,
                    floor: float | None = None) -> ContractionFit | None:
    """The per-sample contraction of ``norm`` over the stay ``[start_s, end_s)``, fitted where it is measurable.

    The noise floor is ``floor`` (default: the median of ``norm`` over the stay's second half); the fit runs from
    the peak of ``norm``
    in the stay's first half (not before ``first_index``) over the consecutive samples above ``floor_factor``
    times that floor. Under ``||e_(k+1)|| <= r ||e_k|| + w`` every fitted step is then at most
    ``r + w / ||e_k||``: the forcing at the floor adds at most ``(1 - r) / floor_factor`` to it.

    Parameters
    ----------
    t_s, norm
        Sample times and the error norm per sample.
    start_s, end_s
        The stay.
    sample_time_s
        ``T_s``.
    floor_factor
        Samples at or below ``floor_factor`` times the floor are not fitted.
    min_samples
        Fewest fitted samples (``min_samples - 1`` steps) for a fit.
    first_index
        The first sample the fit may start at (e.g. the first sample at which the mode was identified).
    floor
        The stay's noise floor (default: measured as above).

    Returns
    -------
    ContractionFit or None
        ``None`` when the stay holds fewer than two samples.
    """
    t_s = np.asarray(t_s, dtype=float)
    norm = np.asarray(norm, dtype=float)
    k0, k_end = first_sample_at(t_s, start_s), first_sample_at(t_s, end_s)
    n = k_end - k0
    if n < 2:
        return None
    half = k0 + n // 2
    floor = float(np.median(norm[half:k_end])) if floor is None else float(floor)
    threshold = floor_factor * floor
    k_begin = k0 if first_index is None else max(k0, int(first_index))
    if k_begin >= half:
        return ContractionFit(float(start_s), float(end_s), floor, threshold, math.nan, math.nan, 0, None, None)
    k_p = k_begin + int(np.argmax(norm[k_begin:half]))
    below = np.flatnonzero(norm[k_p:k_end] <= threshold)
    k_e = k_p + int(below[0]) if below.size else k_end
    samples = k_e - k_p
    peak = float(norm[k_p])
    if samples < max(2, min_samples) or peak <= 0:
        return ContractionFit(float(start_s), float(end_s), floor, threshold, peak, float(t_s[k_p]), samples, None,
                              None)
    slope = float(np.polyfit(np.arange(samples, dtype=float), np.log(norm[k_p:k_e]), 1)[0])
    return ContractionFit(float(start_s), float(end_s), floor, threshold, peak, float(t_s[k_p]), samples,
                          math.exp(slope), -slope / sample_time_s)


def motor_inertia_metrics(J_hat_kg_m2: np.ndarray, nominal_kg_m2: float, plant_kg_m2: float) -> dict[str, Any]:
    """The motor inertia the observer identified, against the simulated plant's.

    Parameters
    ----------
    J_hat_kg_m2 : array
        The estimate per sample (the runtime's ``J_m_hat_kg_m2``: it changes only at the end of a traverse).
    nominal_kg_m2, plant_kg_m2 : float
        The gain file's inertia (where the estimate starts) and the plant's.

    Returns
    -------
    dict
        ``plant_kg_m2``, ``nominal_error_fraction`` (the file's against the plant's), ``updates`` (how often the
        estimate moved), ``after_first_update_kg_m2`` and its ``..._error_fraction`` (after the first traverse
        that changed it), ``final_kg_m2`` and ``final_error_fraction``; errors as ``J^ / J - 1``.
    """
    J = np.asarray(J_hat_kg_m2, dtype=float)
    changes = np.flatnonzero(np.diff(J) != 0.0) + 1 if J.size > 1 else np.empty(0, dtype=int)
    first = float(J[changes[0]]) if changes.size else None
    final = float(J[-1]) if J.size else None

    def err(v: float | None) -> float | None:
        return None if v is None else v / plant_kg_m2 - 1.0

    return {"plant_kg_m2": float(plant_kg_m2), "nominal_kg_m2": float(nominal_kg_m2),
            "nominal_error_fraction": err(float(nominal_kg_m2)), "updates": int(changes.size),
            "after_first_update_kg_m2": first, "after_first_update_error_fraction": err(first),
            "final_kg_m2": final, "final_error_fraction": err(final)}
