"""The runtime's names onto the gain-file schema (:mod:`hybridcert.observer.gainfile`, docs/design.md §6).

The schema is the one reader of gain files; this module keeps what the runtime adds to it: the contact side of
each mode, the per-sample load-rate offsets ``F d0`` of the discrete-time generators and estimators, and the
names older callers import (``ObserverConfigError`` is the schema's :class:`GainFileError`).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from hybridcert.observer.gainfile import MODE_LABELS, GainDocument, GainFileError, as_gain_document, read_gain_document

__all__ = ["MODE_LABELS", "SIDE", "ObserverConfigError", "gains_from_document", "generator_drift",
           "load_observer_gains", "model_drift"]

SIDE = {"negative_contact": -1, "traverse": 0, "positive_contact": +1}
"""The flank of each mode (the sign of theta_b at contact)."""
assert tuple(SIDE) == MODE_LABELS

ObserverConfigError = GainFileError
"""The one gain-file error (the name the runtime's callers have caught so far)."""


def generator_drift(document: GainDocument, label: str) -> np.ndarray:
    """``F d0`` of mode ``label``'s discrete generator: its per-sample offset from the known mean load rate.

    Parameters
    ----------
    document : GainDocument
        The gain file.
    label : str
        A mode of :data:`MODE_LABELS`.

    Returns
    -------
    (n_o,) array
        In the generator's scaled, observable coordinates (zeros when ``d0 = 0``).
    """
    g = document.modes[label].detection_discrete
    d0 = document.runtime.load_rate_offset_N_m_per_s
    return g.F[:, 0] * d0 if d0 != 0.0 else np.zeros(g.A.shape[0])


def model_drift(document: GainDocument, label: str) -> np.ndarray:
    """``W F d0`` of mode ``label``: the per-sample offset of its estimator's model (the generator's, lifted by W).

    Parameters
    ----------
    document : GainDocument
        The gain file.
    label : str
        A mode of :data:`MODE_LABELS`.

    Returns
    -------
    (n_x,) array
        In the scaled observer coordinates.
    """
    return document.modes[label].W @ generator_drift(document, label)


def gains_from_document(document: GainDocument | Mapping[str, Any], source: str = "gain file") -> GainDocument:
    """The typed gain document (:func:`~hybridcert.observer.gainfile.as_gain_document`)."""
    return as_gain_document(document, source)


def load_observer_gains(path: str | Path) -> GainDocument:
    """A gain file read for the runtime (:func:`~hybridcert.observer.gainfile.read_gain_document`)."""
    return read_gain_document(path)
